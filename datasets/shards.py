"""The labelled-frame dataset: Parquet shards, their manifest, and readers (docs/design.md §6).

A dataset directory::

    DATASET/data/shard-<log>.parquet   one shard per source log, one row per labelled frame
    DATASET/manifest.json              written last: per file rows, bytes, sha256, walks, maps
    DATASET/README.md                  the dataset card (Hugging Face ``configs`` front matter)
    DATASET/label.json                 the label stage's report

A row holds the frame as the agent saw it (rgb, depth, estimated pose), its
back-projected label and weight, and the ground-truth mask (for measuring only).
Images are raw little-endian bytes, row-major, so any Parquet reader
(pyarrow, polars, DuckDB, Hugging Face ``datasets``) reads the files as they
are; :func:`decode_table` turns them back into numpy arrays. The Arrow schema
metadata carries the schema version, the image size, the intrinsics ``K`` and
the label configuration; the file's key-value metadata carries the shard's
pixel counts, so summaries never decode images.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .encoding import NAVIGABLE, NON_NAVIGABLE, UNKNOWN, depth_from_mm, depth_to_mm
from .errors import ShardError
from .manifest import (
    DATA_DIR,
    SCHEMA_VERSION,
    DatasetInfo,
    ShardFile,
    open_dataset,
    split_maps,
)

__all__ = [
    "COLUMNS", "DATA_DIR", "SCHEMA_VERSION", "DatasetInfo", "ShardFile", "ShardWriter",
    "decode_table", "iter_row_groups", "label_quality", "open_dataset", "read_counts", "shard_name",
    "shard_schema", "split_maps",
]

CARD_NAME = "README.md"
ROW_GROUP_ROWS = 256  # frames per Parquet row group: the unit a loader worker reads
COMPRESSION = "zstd"
COMPRESSION_LEVEL = 1  # level 3 writes ~4% smaller shards at twice the cost
# Depth carries 2% sensor noise in its low bits: zstd saves only ~16% of its bytes at
# ~6x the cost of storing it plain, and the label stage's speed target is tight.
UNCOMPRESSED_COLUMNS = ("depth",)
COUNTS_KEY = "l2m.counts"  # file key-value metadata: the shard's rows, walks and pixel counts

COLUMNS: tuple[tuple[str, pa.DataType, str], ...] = (
    ("walk_id", pa.string(), "walk id, e.g. m0007-w0003"),
    ("map_seed", pa.int32(), "map seed"),
    ("step", pa.int32(), "frame index within the walk (0 = reset)"),
    ("log_time_ns", pa.int64(), "MCAP log time of the frame [ns]"),
    ("rgb", pa.binary(), "H*W*3 uint8, row-major HWC"),
    ("depth", pa.binary(), "H*W uint16 little-endian horizontal range [mm], 0 = no reading"),
    ("label", pa.binary(), "H*W uint8: 0 unknown, 1 navigable, 2 non-navigable"),
    ("weight", pa.binary(), "H*W float32 little-endian loss weight [1/m], 0 where unknown"),
    ("pose", pa.list_(pa.float64(), 3), "estimated (odometry) pose x [m], y [m], theta [rad]"),
    ("source_log", pa.string(), "the MCAP log the frame came from"),
    ("gt_navigability", pa.binary(), "H*W uint8 ground truth, 1 navigable, 0 not; for measuring only"),
)
COLUMN_NAMES = tuple(name for name, _, _ in COLUMNS)
_SCALAR_COLUMNS = ["walk_id", "map_seed", "step", "log_time_ns", "source_log"]


def shard_name(log_name: str) -> str:
    """The shard of a source log, relative to the dataset root: ``data/shard-<log stem>.parquet``."""
    return f"{DATA_DIR}/shard-{Path(log_name).stem}.parquet"


def shard_schema(width: int, height: int, K: Sequence[float], label_config: dict) -> pa.Schema:
    """The Arrow schema of every shard, with the version, image size, intrinsics and label config."""
    metadata = {
        "l2m.schema_version": SCHEMA_VERSION,
        "l2m.width": str(int(width)),
        "l2m.height": str(int(height)),
        "l2m.K": json.dumps([float(k) for k in np.asarray(K, dtype=np.float64).ravel()]),
        "l2m.label_config": json.dumps(label_config, sort_keys=True),
    }
    return pa.schema([pa.field(name, dtype) for name, dtype, _ in COLUMNS], metadata=metadata)


def _binary(rows: np.ndarray) -> pa.BinaryArray:
    """(N, ...) array -> a BinaryArray of N values, each one row's bytes (no per-row Python objects)."""
    rows = np.ascontiguousarray(rows)
    n = len(rows)
    size = rows[0].nbytes if n else 0
    offsets = (np.arange(n + 1, dtype=np.int64) * size).astype(np.int32)
    return pa.BinaryArray.from_buffers(pa.binary(), n, [None, pa.py_buffer(offsets), pa.py_buffer(rows.reshape(-1).view(np.uint8))])


class ShardWriter:
    """Write one shard: frames in, row groups of :data:`ROW_GROUP_ROWS` out.

    Use as a context manager, or call :meth:`finish` (safe to call twice). The
    caller writes to a temporary path and renames it when ``finish`` returned
    (``l2m.datasets.files.atomic_path``). Rows are buffered only up to one row
    group, so memory does not grow with the shard.
    """

    def __init__(self, path: str | Path, *, width: int, height: int, K: Sequence[float], label_config: dict) -> None:
        self.path = Path(path)
        self.width, self.height = int(width), int(height)
        self.schema = shard_schema(width, height, K, label_config)
        # Per-column codecs are keyed by Parquet leaf path: the pose list's values are "pose.list.element".
        leaves = [f"{name}.list.element" if pa.types.is_list(dtype) or pa.types.is_fixed_size_list(dtype) else name for name, dtype, _ in COLUMNS]
        compressed = [leaf for leaf in leaves if leaf not in UNCOMPRESSED_COLUMNS]
        self._writer = pq.ParquetWriter(
            self.path,
            self.schema,
            compression={leaf: COMPRESSION if leaf in compressed else "none" for leaf in leaves},
            compression_level={leaf: COMPRESSION_LEVEL for leaf in compressed},
            use_dictionary=["walk_id", "source_log"],
            write_statistics=_SCALAR_COLUMNS,  # min/max of the blobs would cost time and help no query
        )
        self._pending: list[pa.RecordBatch] = []
        self._pending_rows = 0
        self.rows = 0
        self.walks: list[str] = []
        self.map_seeds: set[int] = set()
        self.label_pixels = np.zeros(3, dtype=np.int64)  # per label value
        self.label_gt_navigable = np.zeros(3, dtype=np.int64)  # per label value, pixels that are truly navigable
        self.labelled_frames = 0  # frames with at least one labelled pixel
        self._closed = False

    def __enter__(self) -> ShardWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.finish()
        else:
            self.close()

    def close(self) -> None:
        """Close the file without the footer counts (after an error; the caller discards the file)."""
        if not self._closed:
            self._closed = True
            self._writer.close()

    def write_walk(
        self,
        *,
        walk_id: str,
        map_seed: int,
        steps: np.ndarray,
        log_time_ns: np.ndarray,
        rgb: np.ndarray,
        depth_m: np.ndarray,
        label: np.ndarray,
        weight: np.ndarray,
        pose: np.ndarray,
        source_log: str,
        gt_navigability: np.ndarray,
    ) -> None:
        """Append one walk's F frames: rgb (F, H, W, 3) uint8, depth_m (F, H, W) [m], label (F, H, W) uint8,
        weight (F, H, W) float32, pose (F, 3), gt_navigability (F, H, W) bool."""
        f, h, w = label.shape
        if (h, w) != (self.height, self.width):
            raise ShardError(f"{self.path}: frames are {w}x{h}, the shard is {self.width}x{self.height}")
        gt = np.ascontiguousarray(gt_navigability, dtype=bool)
        pixels, truly_navigable = [label.size, 0, 0], [np.count_nonzero(gt), 0, 0]
        for value in (NAVIGABLE, NON_NAVIGABLE):
            is_value = label == value
            pixels[value] = np.count_nonzero(is_value)
            truly_navigable[value] = np.count_nonzero(is_value & gt)
        pixels[UNKNOWN] -= pixels[NAVIGABLE] + pixels[NON_NAVIGABLE]
        truly_navigable[UNKNOWN] -= truly_navigable[NAVIGABLE] + truly_navigable[NON_NAVIGABLE]
        self.label_pixels += pixels
        self.label_gt_navigable += truly_navigable
        self.labelled_frames += int(np.count_nonzero(label.reshape(f, -1).any(axis=1)))
        columns = [
            pa.array([walk_id] * f, pa.string()),
            pa.array(np.full(f, map_seed, dtype=np.int32)),
            pa.array(np.asarray(steps, dtype=np.int32)),
            pa.array(np.asarray(log_time_ns, dtype=np.int64)),
            _binary(np.asarray(rgb, dtype=np.uint8)),
            _binary(depth_to_mm(depth_m)),
            _binary(np.asarray(label, dtype=np.uint8)),
            _binary(np.asarray(weight, dtype="<f4")),
            pa.FixedSizeListArray.from_arrays(pa.array(np.asarray(pose, dtype=np.float64).reshape(-1)), 3),
            pa.array([source_log] * f, pa.string()),
            _binary(gt.view(np.uint8)),
        ]
        self._pending.append(pa.RecordBatch.from_arrays(columns, schema=self.schema))
        self._pending_rows += f
        self.rows += f
        self.walks.append(walk_id)
        self.map_seeds.add(int(map_seed))
        while self._pending_rows >= ROW_GROUP_ROWS:
            self._flush(ROW_GROUP_ROWS)

    def _flush(self, rows: int) -> None:
        table = pa.Table.from_batches(self._pending, schema=self.schema)
        self._writer.write_table(table.slice(0, rows), row_group_size=rows)
        rest = table.slice(rows)  # zero-copy: the remainder stays in its batches
        self._pending = rest.to_batches()
        self._pending_rows = rest.num_rows

    def counts(self) -> dict:
        """The shard's rows, walks, maps and pixel counts (what :data:`COUNTS_KEY` records)."""
        return {
            "rows": self.rows,
            "walks": list(self.walks),
            "map_seeds": sorted(self.map_seeds),
            "label_pixels": self.label_pixels.tolist(),
            "label_gt_navigable_pixels": self.label_gt_navigable.tolist(),
            "labelled_frames": self.labelled_frames,
        }

    def finish(self, extra: dict | None = None) -> None:
        """Write the last row group and the footer (with the counts, and ``extra`` under ``l2m.extra``)."""
        if self._closed:
            return
        if self._pending_rows:
            self._flush(self._pending_rows)
        metadata = {COUNTS_KEY: json.dumps(self.counts(), sort_keys=True)}
        if extra is not None:
            metadata["l2m.extra"] = json.dumps(extra, sort_keys=True)
        self._writer.add_key_value_metadata(metadata)
        self._closed = True
        self._writer.close()


def read_counts(path: str | Path) -> dict:
    """What a shard's footer says, without reading its rows.

    The :data:`COUNTS_KEY` counts (rows, walks, map_seeds, label_pixels,
    label_gt_navigable_pixels, labelled_frames), plus schema_version, width,
    height, K (9 floats), label_config, row_groups and ``extra`` (what the
    writer's ``finish`` recorded).
    """
    try:
        meta = pq.read_metadata(path)
        schema_meta = meta.schema.to_arrow_schema().metadata or {}
    except (OSError, pa.ArrowException) as exc:
        raise ShardError(f"{path}: not a readable Parquet shard ({exc})") from None
    kv = meta.metadata or {}
    if COUNTS_KEY.encode() not in kv:
        raise ShardError(f"{path}: no {COUNTS_KEY} metadata (not a finished shard of this project)")
    try:
        counts = json.loads(kv[COUNTS_KEY.encode()])
        counts.update(
            extra=json.loads(kv.get(b"l2m.extra", b"{}")),
            schema_version=schema_meta.get(b"l2m.schema_version", b"").decode(),
            width=int(schema_meta[b"l2m.width"]),
            height=int(schema_meta[b"l2m.height"]),
            K=json.loads(schema_meta[b"l2m.K"]),
            label_config=json.loads(schema_meta.get(b"l2m.label_config", b"{}")),
            row_groups=meta.num_row_groups,
        )
    except (KeyError, ValueError) as exc:
        raise ShardError(f"{path}: malformed l2m metadata ({exc})") from None
    return counts


def label_quality(label_pixels: Sequence[int], label_gt_navigable: Sequence[int]) -> dict[str, float | None]:
    """Label quality against ground truth from pixel counts (None where a class has no pixels).

    precision_X: of the pixels labelled X, the fraction whose ground truth is X.
    recall_X: of the labelled pixels whose ground truth is X, the fraction labelled X
    (recall *within the labelled region*: unknown pixels are not counted as misses).
    """
    _, nav, non = (int(v) for v in label_pixels)
    _, nav_ok, non_wrong = (int(v) for v in label_gt_navigable)  # labelled X and truly navigable
    non_ok, nav_wrong = non - non_wrong, nav - nav_ok

    def ratio(a: int, b: int) -> float | None:
        return round(a / b, 6) if b else None

    return {
        "precision_navigable": ratio(nav_ok, nav),
        "precision_non_navigable": ratio(non_ok, non),
        "recall_navigable": ratio(nav_ok, nav_ok + non_wrong),
        "recall_non_navigable": ratio(non_ok, non_ok + nav_wrong),
    }


def decode_table(table: pa.Table, width: int, height: int) -> dict[str, np.ndarray | list]:
    """Rows of a shard -> numpy, batched over the N rows of ``table`` (any subset of the columns).

    rgb (N, H, W, 3) uint8; depth (N, H, W) float32 [m]; label (N, H, W) uint8;
    weight (N, H, W) float32; gt_navigability (N, H, W) bool; pose (N, 3) float64;
    scalars as numpy arrays, strings as lists. Image arrays view the table's buffers.
    """
    shapes = {"rgb": (height, width, 3), "depth": (height, width), "label": (height, width), "weight": (height, width), "gt_navigability": (height, width)}
    dtypes = {"rgb": np.uint8, "depth": np.dtype("<u2"), "label": np.uint8, "weight": np.dtype("<f4"), "gt_navigability": np.uint8}
    out: dict[str, np.ndarray | list] = {}
    n = table.num_rows
    for name in table.column_names:
        column = table.column(name).combine_chunks()
        if name in shapes:
            size = int(np.prod(shapes[name])) * np.dtype(dtypes[name]).itemsize
            offsets = np.frombuffer(column.buffers()[1], dtype=np.int32, count=n + 1, offset=column.offset * 4)
            if n and not np.all(np.diff(offsets) == size):
                raise ShardError(f"column {name}: a value is not {size} bytes (another image size?)")
            data = np.frombuffer(column.buffers()[2], dtype=np.uint8, count=n * size, offset=int(offsets[0]) if n else 0)
            array = data.view(dtypes[name]).reshape((n, *shapes[name]))
            if name == "depth":
                array = depth_from_mm(array)
            elif name == "gt_navigability":
                array = array.astype(bool)
            out[name] = array
        elif name == "pose":
            out[name] = column.flatten().to_numpy().reshape(n, 3)
        elif pa.types.is_string(column.type) or pa.types.is_dictionary(column.type):
            out[name] = column.to_pylist()
        else:
            out[name] = column.to_numpy()
    return out


def iter_row_groups(path: str | Path, width: int, height: int, columns: Sequence[str] | None = None) -> Iterator[dict]:
    """Decoded row groups of one shard, one at a time (see :func:`decode_table`)."""
    shard = pq.ParquetFile(path)
    for group in range(shard.num_row_groups):
        yield decode_table(shard.read_row_group(group, columns=list(columns) if columns else None), width, height)
