"""The dataset card: ``DATASET/README.md``, with the Hugging Face Hub's front matter.

The front matter holds the license, size and task categories, the features and
a ``configs`` entry mapping the shards to a ``train`` and a ``validation`` split
(by map, as :func:`l2m.datasets.manifest.split_maps` splits them; one glob over
``data/*.parquet`` would mix them), so ``datasets.load_dataset(DATASET)``, or
``load_dataset`` of a Hub repository the directory was pushed to, reads it as
it is. The body says what a row is, how the labels were made, what they are
worth against ground truth, how to read them (a ``python`` block that runs as is
from the dataset's folder; a test runs it) and how to cite the method. It holds
no timings and no paths outside the dataset: the same shards give the same bytes.

The same card describes the Hub viewer's copy (:mod:`l2m.datasets.hub_copy`),
whose images are PNG ``Image`` features instead of raw bytes.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import pyarrow as pa

from .encoding import LABEL_NAMES
from .files import atomic_path
from .manifest import ShardFile, split_maps
from .shards import CARD_NAME, COLUMNS, ROW_GROUP_ROWS, SCHEMA_VERSION

PAPER = "Qi, Mullapudi, Gupta, Ramanan. Learning to Move with Affordance Maps. ICLR 2020"
LICENSE = "mit"  # the project's (pyproject.toml, LICENSE); the Hub's license identifier
BIBTEX = """@inproceedings{qi2020learning,
  title     = {Learning to Move with Affordance Maps},
  author    = {Qi, William and Mullapudi, Ravi Teja and Gupta, Saurabh and Ramanan, Deva},
  booktitle = {International Conference on Learning Representations (ICLR)},
  year      = {2020},
  url       = {https://arxiv.org/abs/2001.02364}
}"""
# The Hub's size_categories: (upper bound on rows, label)
SIZE_CATEGORIES = ((1_000, "n<1K"), (10_000, "1K<n<10K"), (100_000, "10K<n<100K"), (1_000_000, "100K<n<1M"), (10_000_000, "1M<n<10M"))
TAGS = ("robotics", "affordance", "self-supervised", "navigation", "rgb-d")


def _yaml_list(items: Sequence[str], indent: int) -> list[str]:
    return [" " * indent + f"- {item}" for item in items]


def size_category(rows: int) -> str:
    return next((label for bound, label in SIZE_CATEGORIES if rows < bound), "n>10M")


def hf_dtype(dtype: pa.DataType) -> str:
    """The Hugging Face ``Value`` name of an Arrow type (Arrow says "double" where the Hub says "float64")."""
    return {"double": "float64", "float": "float32", "halffloat": "float16"}.get(str(dtype), str(dtype))


def _features(images: Sequence[str]) -> list[str]:
    """The ``dataset_info.features`` YAML of the shard columns; the columns ``images`` as Hub ``image`` features."""
    lines = ["  features:"]
    for name, dtype, _ in COLUMNS:
        if name in images:
            lines += [f"  - name: {name}", "    dtype: image"]
        elif pa.types.is_fixed_size_list(dtype) or pa.types.is_list(dtype):
            lines += [f"  - name: {name}", f"    list: {hf_dtype(dtype.value_type)}"] + ([f"    length: {dtype.list_size}"] if pa.types.is_fixed_size_list(dtype) else [])
        else:
            lines += [f"  - name: {name}", f"    dtype: {hf_dtype(dtype)}"]
    return lines


def card_text(files: Sequence[ShardFile], report: dict, *, width: int, height: int, images: Sequence[str] = ()) -> str:
    """The card's text for shards ``files`` and the label ``report`` (its counts, config and quality).

    ``images``: the columns stored as PNG ``Image`` features (the Hub viewer's copy); raw bytes otherwise.
    """
    train_maps, val_maps = split_maps(sorted({m for f in files for m in f.map_seeds}))
    splits = []
    for split, maps in (("train", train_maps), ("validation", val_maps)):
        chosen = sorted((f for f in files if set(f.map_seeds) & set(maps)), key=lambda f: f.path)
        if chosen:
            splits.append((split, chosen))
    front = ["---", f"license: {LICENSE}", "pretty_name: Self-supervised navigability labels from walk logs"]
    front += ["size_categories:", f"- {size_category(report['frames'])}", "task_categories:", "- image-segmentation", "- robotics"]
    front += ["tags:"] + _yaml_list(TAGS, 0)
    front += ["dataset_info:"] + _features(images)
    front += ["configs:", "- config_name: default", "  data_files:"]
    for split, chosen in splits:
        front += [f"  - split: {split}", "    path:"] + _yaml_list([f.path for f in chosen], 4)
    front += ["---", ""]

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
- {len(files)} Parquet shards (zstd; the noisy depth column stored plain; row groups of {ROW_GROUP_ROWS} frames), one per source MCAP log; {_shard_note(images)}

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
""" + "\n".join(f"| `{name}` | {'image (PNG)' if name in images else dtype} | {meaning} |" for name, dtype, meaning in COLUMNS) + """

""" + _reading(width, height, images, splits[0][0]) + f"""
## License

MIT, the license of the code that made it (learning-to-move).

## Citation

The method is the paper's:

```bibtex
{BIBTEX}
```
"""
    return "\n".join(front) + body


def _shard_note(images: Sequence[str]) -> str:
    if images:
        return "this is the Hub viewer's copy (`label --format hub`), images as PNG; the training copy beside it holds raw bytes and a `manifest.json`"
    return "`manifest.json` lists each file's rows, bytes and sha256"


def _reading(width: int, height: int, images: Sequence[str], split: str) -> str:
    """The card's "Reading it" section: a block that runs as is from the dataset's folder, then other readers."""
    if images:
        decode = f"""rgb = np.asarray(row["rgb"])  # ({height}, {width}, 3) uint8, a PNG
depth_m = np.asarray(row["depth"]) / 1000.0  # a 16-bit PNG of millimetres, 0 = no reading
label = np.asarray(row["label"])  # a palette PNG whose pixel values are the labels"""
        stored = "Images are PNG `Image` features (the Hub's viewer shows them): `rgb` RGB, `depth` 16-bit millimetres, `label` and `gt_navigability` palette PNGs whose pixel values are the label values (the palette only colours them). `weight` stays raw little-endian float32 bytes."
    else:
        decode = f"""rgb = np.frombuffer(row["rgb"], np.uint8).reshape({height}, {width}, 3)
depth_m = np.frombuffer(row["depth"], "<u2").reshape({height}, {width}) / 1000.0
label = np.frombuffer(row["label"], np.uint8).reshape({height}, {width})"""
        stored = "Images are raw little-endian bytes, row-major."
    return f"""{stored} Schema version {SCHEMA_VERSION}.

## Reading it

From this folder (pushed to the Hub, `load_dataset("USER/REPO")` reads the same):

```python
from pathlib import Path

import numpy as np
from datasets import load_dataset

dataset = load_dataset(str(Path.cwd()))  # the splits of the configs above
row = dataset["{split}"][0]
{decode}
print(dataset)
print("rgb", rgb.shape, "depth [m]", float(depth_m.max()), "label counts", np.bincount(label.ravel(), minlength=3))
```

polars: `pl.read_parquet("data/*.parquet")`; DuckDB: `SELECT map_seed, count(*) FROM 'data/*.parquet' GROUP BY 1`;
pyarrow: `pq.read_table("data")`.
"""


def _seeds(seeds: Sequence[int]) -> str:
    return ", ".join(str(s) for s in seeds) if seeds else "none"


def write_card(root: str | Path, files: Sequence[ShardFile], report: dict, *, width: int, height: int, images: Sequence[str] = ()) -> Path:
    """Write ``root/README.md`` atomically."""
    path = Path(root) / CARD_NAME
    with atomic_path(path) as tmp:
        tmp.write_text(card_text(files, report, width=width, height=height, images=images))
    return path
