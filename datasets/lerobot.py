"""A walk dataset in LeRobot's dataset layout, codebase version v2.1 (``export-lerobot``).

One episode per walk, one Parquet file per episode, images stored in the Parquet
files as PNG ``Image`` features (no videos)::

    README.md                  the Hub's card: license, task, tags, data_files
    meta/info.json             codebase_version, fps, totals, the path template, the features
    meta/episodes.jsonl        {"episode_index", "tasks", "length"} per episode
    meta/tasks.jsonl           {"task_index", "task"}
    meta/episodes_stats.jsonl  {"episode_index", "stats": {feature: {min, max, mean, std, count}}}
    data/chunk-000/episode_000000.parquet ...

Each row is one frame of a walk: ``observation.images.rgb`` (RGB PNG),
``observation.images.depth`` (16-bit greyscale PNG, the contract's range in mm,
0 = no reading), ``observation.state`` (the odometry pose x [m], y [m], theta
[rad]), ``action`` (0 forward, 1 left, 2 right: the action taken at that frame),
``timestamp`` (frame_index / fps [s]), ``frame_index``, ``episode_index``,
``index`` (over the whole dataset) and ``task_index``. A walk's last frame has no
action and is left out. Image statistics are per channel over the values scaled
to [0, 1] (8-bit by 255, the 16-bit depth by 65535), shaped (C, 1, 1), as LeRobot
keeps them.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .dataset_card import hf_dtype
from .encoding import depth_to_mm
from .files import atomic_path
from .hub_copy import IMAGE_TYPE, png
from .topics import STEP_NS
from .walk_log import Walk

CODEBASE_VERSION = "v2.1"
FPS = round(1e9 / STEP_NS)  # frames a second of a walk log (one frame per 0.1 s step)
CHUNK_SIZE = 1000  # episodes per data/chunk-NNN folder
INFO_PATH = "meta/info.json"
EPISODES_PATH = "meta/episodes.jsonl"
TASKS_PATH = "meta/tasks.jsonl"
EPISODES_STATS_PATH = "meta/episodes_stats.jsonl"
DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
CARD_PATH = "README.md"
CARD = """---
license: mit
task_categories:
- robotics
tags:
- LeRobot
configs:
- config_name: default
  data_files: data/*/*.parquet
---

Walks of the learning-to-move simulator (Qi et al., "Learning to Move with Affordance Maps", ICLR 2020)
in LeRobot's dataset layout, codebase {version}: {episodes} episodes, {frames} frames at {fps} fps.
Task: {task}. Actions: 0 forward, 1 left, 2 right (the sim's steps: 0.25 m and 15 degrees by default).
See meta/info.json for the features.
"""
RGB, DEPTH, STATE = "observation.images.rgb", "observation.images.depth", "observation.state"
IMAGES = {RGB: 255.0, DEPTH: 65535.0}  # image feature -> its full scale, for the statistics
SCALARS = {"action": pa.int64(), "timestamp": pa.float32(), "frame_index": pa.int64(), "episode_index": pa.int64(), "index": pa.int64(), "task_index": pa.int64()}


def features(width: int, height: int) -> dict[str, dict]:
    """``info.json``'s features: dtype, shape and names of every column."""
    image = {"dtype": "image", "names": ["height", "width", "channel"]}
    out = {
        RGB: image | {"shape": [height, width, 3]},
        DEPTH: image | {"shape": [height, width, 1]},
        STATE: {"dtype": "float32", "shape": [3], "names": ["x", "y", "theta"]},
        "action": {"dtype": "int64", "shape": [1], "names": ["0 forward, 1 left, 2 right"]},
    }
    return out | {name: {"dtype": hf_dtype(dtype), "shape": [1], "names": None} for name, dtype in SCALARS.items() if name != "action"}


def arrow_schema() -> pa.Schema:
    """The episode files' schema, with the Hugging Face features (images as ``Image``) in its ``huggingface`` metadata."""
    fields = [pa.field(RGB, IMAGE_TYPE), pa.field(DEPTH, IMAGE_TYPE), pa.field(STATE, pa.list_(pa.float32(), 3))]
    fields += [pa.field(name, dtype) for name, dtype in SCALARS.items()]
    hf = {RGB: {"_type": "Image"}, DEPTH: {"_type": "Image"}, STATE: {"_type": "List", "feature": {"_type": "Value", "dtype": "float32"}, "length": 3}}
    hf |= {name: {"_type": "Value", "dtype": hf_dtype(dtype)} for name, dtype in SCALARS.items()}
    return pa.schema(fields, metadata={b"huggingface": json.dumps({"info": {"features": hf}}).encode()})


@dataclass(frozen=True)
class Episode:
    """What the metadata records of one written episode."""

    index: int
    length: int
    stats: dict[str, dict[str, list]]


def _stats(values: np.ndarray, scale: float | None = None) -> dict[str, list]:
    """min, max, mean, std and count of (N, ...) ``values``: per channel (C, 1, 1) over (N, H, W, C) images scaled by
    ``scale``, else per component."""
    if scale is not None:
        v = values.astype(np.float64) / scale
        axes, shape = (0, 1, 2), (-1, 1, 1)
    else:
        v, axes, shape = values.astype(np.float64).reshape(len(values), -1), (0,), (-1,)
    return {
        "min": v.min(axis=axes).reshape(shape).tolist(), "max": v.max(axis=axes).reshape(shape).tolist(),
        "mean": v.mean(axis=axes).reshape(shape).tolist(), "std": v.std(axis=axes).reshape(shape).tolist(), "count": [len(values)],
    }  # fmt: skip


def write_episode(root: Path, walk: Walk, episode_index: int, first_index: int, task_index: int = 0) -> Episode:
    """Write ``walk`` as episode ``episode_index`` (its frames numbered from ``first_index`` over the dataset), atomically."""
    frames = [f for f in walk.frames if f.action is not None]
    n = len(frames)
    rgb = np.stack([f.rgb for f in frames])  # (N, H, W, 3) uint8
    depth = np.stack([depth_to_mm(f.depth) for f in frames])  # (N, H, W) uint16 [mm]
    columns = {
        RGB: [png(a) for a in rgb], DEPTH: [png(a) for a in depth],
        STATE: np.array([f.pose for f in frames], np.float32), "action": np.array([f.action for f in frames], np.int64),
        "frame_index": np.array([f.step for f in frames], np.int64),
    }  # fmt: skip
    columns["timestamp"] = (columns["frame_index"] / FPS).astype(np.float32)
    columns |= {"episode_index": np.full(n, episode_index, np.int64), "index": np.arange(first_index, first_index + n, dtype=np.int64)}
    columns["task_index"] = np.full(n, task_index, np.int64)
    schema = arrow_schema()
    arrays = []
    for field in schema:
        value = columns[field.name]
        if field.type == IMAGE_TYPE:
            arrays.append(pa.array([{"bytes": b, "path": None} for b in value], type=IMAGE_TYPE))
        elif pa.types.is_fixed_size_list(field.type):
            arrays.append(pa.FixedSizeListArray.from_arrays(pa.array(value.reshape(-1)), 3))
        else:
            arrays.append(pa.array(value, type=field.type))
    path = root / DATA_PATH.format(episode_chunk=episode_index // CHUNK_SIZE, episode_index=episode_index)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        pq.write_table(pa.Table.from_arrays(arrays, schema=schema), tmp)
    stats = {RGB: _stats(rgb, IMAGES[RGB]), DEPTH: _stats(depth[..., None], IMAGES[DEPTH])}
    stats |= {name: _stats(columns[name]) for name in (STATE, *SCALARS)}
    return Episode(episode_index, n, stats)


def write_meta(root: Path, episodes: Iterable[Episode], task: str, width: int, height: int) -> dict:
    """Write ``meta/`` for the written ``episodes``; returns ``info.json``'s content."""
    episodes = list(episodes)
    total = len(episodes)
    info = {
        "codebase_version": CODEBASE_VERSION, "robot_type": "l2m-sim", "fps": FPS,
        "total_episodes": total, "total_frames": sum(e.length for e in episodes), "total_tasks": 1, "total_videos": 0,
        "total_chunks": (total + CHUNK_SIZE - 1) // CHUNK_SIZE, "chunks_size": CHUNK_SIZE, "splits": {"train": f"0:{total}"},
        "data_path": DATA_PATH, "video_path": None, "features": features(width, height),
    }  # fmt: skip
    files = {
        CARD_PATH: CARD.format(version=CODEBASE_VERSION, episodes=total, frames=info["total_frames"], fps=FPS, task=task),
        TASKS_PATH: json.dumps({"task_index": 0, "task": task}) + "\n",
        EPISODES_PATH: "".join(json.dumps({"episode_index": e.index, "tasks": [task], "length": e.length}) + "\n" for e in episodes),
        EPISODES_STATS_PATH: "".join(json.dumps({"episode_index": e.index, "stats": e.stats}) + "\n" for e in episodes),
        INFO_PATH: json.dumps(info, indent=4) + "\n",
    }
    (root / "meta").mkdir(parents=True, exist_ok=True)
    for name, text in files.items():  # info.json last
        with atomic_path(root / name) as tmp:
            tmp.write_text(text)
    return info
