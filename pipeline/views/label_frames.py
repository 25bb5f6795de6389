"""Pictures of labelled frames, like the paper's Figure 3: RGB | labels over RGB | ground truth over RGB.

Labels: navigable green, non-navigable red, unknown untouched. The ground-truth
panel uses the same colours for the truly navigable and non-navigable pixels,
to show what the labels got right, and how much they leave unknown. A shard
labelled from a robot's log (import-ros2) has none: its panel says so.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
from l2m.datasets.encoding import NAVIGABLE, NON_NAVIGABLE
from l2m.datasets.shards import decode_table, open_dataset, read_counts

from .legend import BACKGROUND_BGR, FONT, FONT_SCALE, TEXT_BGR, framed, swatches

SCALE = 4  # upscaling of each panel (nearest neighbour: labels stay crisp)
ALPHA = 0.55  # opacity of the label colours
GREEN = np.array([40, 200, 40], np.float32)  # RGB
RED = np.array([230, 30, 30], np.float32)
SAMPLED_ROW_GROUPS = 32  # row groups scanned for frames worth showing
PER_WALK = 2  # at most this many frames of one walk
LEGEND = ((tuple(int(c) for c in GREEN[::-1]), "navigable"), (tuple(int(c) for c in RED[::-1]), "non-navigable"),
          ((0, 0, 0), "untinted: unknown (no label)"))  # BGR


def overlay(rgb: np.ndarray, navigable: np.ndarray, non_navigable: np.ndarray) -> np.ndarray:
    """RGB (H, W, 3) uint8 with navigable pixels tinted green and non-navigable red; the rest untouched."""
    out = rgb.astype(np.float32)
    out[navigable] = (1 - ALPHA) * out[navigable] + ALPHA * GREEN
    out[non_navigable] = (1 - ALPHA) * out[non_navigable] + ALPHA * RED
    return out.round().astype(np.uint8)


def label_panel(rgb: np.ndarray, label: np.ndarray, gt: np.ndarray | None, caption: str) -> np.ndarray:
    """One frame's picture (BGR): RGB | labels over RGB | ground truth over RGB (None: a panel saying there is
    none), with a caption above and the legend below."""
    h, w = rgb.shape[:2]
    panels = [rgb, overlay(rgb, label == NAVIGABLE, label == NON_NAVIGABLE)] + ([] if gt is None else [overlay(rgb, gt, ~gt)])
    row = [cv2.resize(p, (w * SCALE, h * SCALE), interpolation=cv2.INTER_NEAREST) for p in panels]
    if gt is None:
        row.append(np.full((h * SCALE, w * SCALE, 3), BACKGROUND_BGR[::-1], np.uint8))
        for k, line in enumerate(("no ground truth", "(a robot's log)")):
            cv2.putText(row[2], line, (8, h * SCALE // 2 + 16 * k), FONT, FONT_SCALE, TEXT_BGR[::-1], 1, cv2.LINE_AA)
    gap = np.full((h * SCALE, 4, 3), 255, np.uint8)
    body = cv2.cvtColor(np.hstack([row[0], gap, row[1], gap, row[2]]), cv2.COLOR_RGB2BGR)
    return framed(body, caption, [swatches(LEGEND, body.shape[1])])


def _pick(dataset) -> list[tuple]:
    """(score, kind, shard, group, row, walk, step) candidates from row groups spread evenly over the dataset."""
    units = [(f, g) for f in dataset.files for g in range(f.row_groups)]
    stride = max(1, len(units) // SAMPLED_ROW_GROUPS)
    found = []
    for shard, group in units[::stride]:
        table = pq.ParquetFile(dataset.shard_path(shard)).read_row_group(group, columns=["walk_id", "step", "label"])
        frames = decode_table(table, dataset.width, dataset.height)
        flat = frames["label"].reshape(len(frames["step"]), -1)
        nav, non = (flat == NAVIGABLE).sum(axis=1), (flat == NON_NAVIGABLE).sum(axis=1)
        for row, (walk, step) in enumerate(zip(frames["walk_id"], frames["step"])):
            found.append((int(nav[row]), int(non[row]), shard, group, row, walk, int(step)))
    return found


def render_label_frames(dataset_dir: str | Path, out_dir: str | Path, n: int = 8) -> list[Path]:
    """Write PNGs of ``n`` labelled frames of a dataset (half showing both kinds of label, half the most
    navigable ground, at most two per walk) and a sheet of them all; returns the paths."""
    dataset = open_dataset(dataset_dir)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    candidates = _pick(dataset)
    chosen, per_walk = [], {}
    pixels = dataset.width * dataset.height
    # Half the frames show both kinds of label (the most of the rarer one), half the most
    # navigable ground; frames filled by a wall the agent bumped into say little.
    scores = (lambda c: min(c[0], c[1]), lambda c: c[0])
    for score, quota in zip(scores, (n // 2, n - n // 2)):
        ranked = sorted((c for c in candidates if score(c) > 0 and c[0] + c[1] < 0.6 * pixels), key=lambda c: (-score(c), c[5], c[6]))
        taken = 0
        for c in ranked:
            if taken == quota:
                break
            if c in chosen or per_walk.get(c[5], 0) >= PER_WALK:
                continue
            chosen.append(c)
            per_walk[c[5]] = per_walk.get(c[5], 0) + 1
            taken += 1
    paths, pictures = [], []
    for k, (_, _, shard, group, row, walk, step) in enumerate(chosen):
        table = pq.ParquetFile(dataset.shard_path(shard)).read_row_group(group, columns=["rgb", "label", "gt_navigability"])
        frame = decode_table(table.slice(row, 1), dataset.width, dataset.height)
        truth = read_counts(dataset.shard_path(shard))["extra"].get("ground_truth", True)  # False: labelled from a robot's log
        gt, names = (frame["gt_navigability"][0], "ground truth") if truth else (None, "no ground truth")
        picture = label_panel(frame["rgb"][0], frame["label"][0], gt, f"{walk} step {step}: rgb | labels | {names}")
        path = out / f"labels-{k:02d}-{walk}-s{step:03d}.png"
        cv2.imwrite(str(path), picture)
        paths.append(path)
        pictures.append(picture)
    if pictures:
        sheet = out / "labels-sheet.png"
        cv2.imwrite(str(sheet), np.vstack(pictures))
        paths.append(sheet)
    return paths
