"""The dataset card: ``DATASET/README.md``, with Hugging Face ``configs`` front matter.

The front matter maps the shards to a ``train`` and a ``validation`` split (by
map, as :func:`l2m.datasets.manifest.split_maps` splits them), so
``datasets.load_dataset("parquet", data_dir=DATASET)`` or a Hub upload reads the
directory as it is. The body says what a row is, how the labels were made, and
what they are worth against ground truth. It holds no timings: the same shards
give the same bytes.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from .encoding import LABEL_NAMES
from .files import atomic_path
from .manifest import ShardFile, split_maps
from .shards import CARD_NAME, COLUMNS, ROW_GROUP_ROWS, SCHEMA_VERSION

PAPER = "Qi, Mullapudi, Gupta, Ramanan. Learning to Move with Affordance Maps. ICLR 2020"


def _yaml_list(items: Sequence[str], indent: int) -> list[str]:
    return [" " * indent + f"- {item}" for item in items]


def card_text(files: Sequence[ShardFile], report: dict, *, width: int, height: int) -> str:
    """The card's text for shards ``files`` and the label ``report`` (its counts, config and quality)."""
    train_maps, val_maps = split_maps(sorted({m for f in files for m in f.map_seeds}))
    splits = [("train", train_maps), ("validation", val_maps)]
    front = ["---", "configs:", "- config_name: default", "  data_files:"]
    for split, maps in splits:
        paths = sorted(f.path for f in files if set(f.map_seeds) & set(maps))
        if paths:
            front += [f"  - split: {split}", "    path:"] + _yaml_list(paths, 4)
    front += ["task_categories:", "- image-segmentation", "tags:"] + _yaml_list(["robotics", "affordance", "self-supervised", "navigation", "rgb-d"], 0)
    front += ["pretty_name: Self-supervised navigability labels from walk logs", "---", ""]

    def pct(x: float | None) -> str:
        return "n/a" if x is None else f"{100.0 * x:.1f}%"

    config = report["config"]
    q = {k: report.get(k) for k in ("precision_navigable", "precision_non_navigable", "recall_navigable", "recall_non_navigable")}
    body = f"""# Self-supervised navigability labels

RGB-D frames of an agent's first-person camera, each with a partial per-pixel
label of where it can move, made without any annotator by back-projecting what
happened on the agent's walks into the frames it saw before (the method of
{PAPER}). One row = one frame; {width}x{height} pixels.

- {report["frames"]} frames ({report["frames_with_labels"]} with at least one labelled pixel), {report["walks"]} walks, {len(report["map_seeds"])} maps
- splits by map (never by frame): train maps {_seeds(train_maps)}; validation maps {_seeds(val_maps)}
- {len(files)} Parquet shards (zstd; the noisy depth column stored plain; row groups of {ROW_GROUP_ROWS} frames), one per source MCAP log; `manifest.json` lists each file's rows, bytes and sha256

## Label map

| value | meaning | share of all pixels |
|---|---|---|
| 0 | {LABEL_NAMES[0]}: no evidence either way (the loss ignores it) | {pct(report["fraction_unknown"])} |
| 1 | {LABEL_NAMES[1]} | {pct(report["fraction_navigable"])} |
| 2 | {LABEL_NAMES[2]} | {pct(report["fraction_non_navigable"])} |

## How the labels were made

Each walk starts at a random pose, picks a goal on the floor in its first view
and drives straight at it (turn, then forward), until it arrives, times out or
is stuck. Everything the labeller reads is what the agent itself had: depth,
camera intrinsics, its *estimated* (noisy odometry) poses and its damage and
bump feedback. Ground truth was not used to make a single label.

- every pose the agent traversed without damage is a navigable point of radius {config["navigable_radius"]} m (its footprint);
- a step that cost health is a non-navigable point at the pose where it happened, of radius
  {config["damage_radius_per_hp"]} m per health point lost (at most {config["max_damage_radius"]} m): lava (20 a step) paints a disc five times a monster's (4);
- a bump (a forward that barely moved) is a non-navigable point {config["bump_distance"]} m ahead of the agent along its heading, radius {config["bump_radius"]} m.

Every pixel of every frame of the walk is lifted to 3D with the intrinsics `K`
(in the Parquet schema metadata), its depth and the frame's estimated pose. It
is non-navigable if it lies within a non-navigable point's radius at any height
below {config["body_height"]} m, navigable if it is on the floor (|z| <= {config["floor_tolerance"]} m) within a
navigable point's radius; a floor pixel covered by both goes to the nearer of the two points
(ties: non-navigable). Depth is the visible surface, so occluded places are never labelled.
`weight` is 1 / max(d, {config["min_weight_distance"]} m), d the floor-plane distance to the point that labelled the pixel.
The full configuration is in the schema metadata (`l2m.label_config`).

## Label quality against ground truth

Measured on these very frames against the simulator's per-pixel ground truth
(the `gt_navigability` column, for measuring only; recall counts only labelled pixels):

| | navigable | non-navigable |
|---|---|---|
| precision | {pct(q["precision_navigable"])} | {pct(q["precision_non_navigable"])} |
| recall within the labelled region | {pct(q["recall_navigable"])} | {pct(q["recall_non_navigable"])} |

## Columns

| column | type | meaning |
|---|---|---|
""" + "\n".join(f"| `{name}` | {dtype} | {meaning} |" for name, dtype, meaning in COLUMNS) + f"""

Images are raw little-endian bytes, row-major. Schema version {SCHEMA_VERSION}.

## Reading it

```python
import numpy as np, pyarrow.parquet as pq
row = pq.read_table("data", columns=["rgb", "depth", "label"]).slice(0, 1).to_pylist()[0]
rgb = np.frombuffer(row["rgb"], np.uint8).reshape({height}, {width}, 3)
depth_m = np.frombuffer(row["depth"], "<u2").reshape({height}, {width}) / 1000.0
label = np.frombuffer(row["label"], np.uint8).reshape({height}, {width})
```

polars: `pl.read_parquet("data/*.parquet")`; DuckDB: `SELECT map_seed, count(*) FROM 'data/*.parquet' GROUP BY 1`;
Hugging Face: `datasets.load_dataset("parquet", data_dir=".")` or `load_dataset(".")` (the configs above).
"""
    return "\n".join(front) + body


def _seeds(seeds: Sequence[int]) -> str:
    return ", ".join(str(s) for s in seeds) if seeds else "none"


def write_card(root: str | Path, files: Sequence[ShardFile], report: dict, *, width: int, height: int) -> Path:
    """Write ``root/README.md`` atomically."""
    path = Path(root) / CARD_NAME
    with atomic_path(path) as tmp:
        tmp.write_text(card_text(files, report, width=width, height=height))
    return path
