"""What crosses the model boundary: label values, depth in millimetres, the RGB-D input (docs/design.md §6, §7).

One rule each, used by every writer and reader of model inputs: the shards and
the MCAP ``/camera/depth`` encoder (depth -> mm), the torch dataset (training),
and the evaluated agents and the segmentation check (inference). So a frame the
agents see is, bit for bit, the tensor a training frame of the same
observation gives.

Depth rule: metres -> millimetres rounded half up, saturating at 65535 mm
(65.535 m); 0, negative and non-finite values are 0 = "no reading". Metres
come back as ``float32(mm) * float32(1 / 1000)``; quantising those again
returns the same millimetres, so a depth read from a shard or a log passes
through :func:`rgbd_input` unchanged.

``models`` may not import ``datasets``: it keeps its own copies of the label
values (``models/loss.py``) and of :data:`RGBD_CHANNELS` (``models.IN_CHANNELS``),
and ``tests/test_encoding.py`` checks they equal these.
"""

from __future__ import annotations

import numpy as np

UNKNOWN, NAVIGABLE, NON_NAVIGABLE = 0, 1, 2  # uint8 label values; the loss ignores UNKNOWN
LABEL_NAMES: dict[int, str] = {UNKNOWN: "unknown", NAVIGABLE: "navigable", NON_NAVIGABLE: "non-navigable"}

DEPTH_MM_PER_M = 1000.0  # depth is stored as uint16 millimetres, 0 = no reading
DEPTH_MM_MAX = 65535  # the largest storable depth [mm]: 65.535 m
RGBD_CHANNELS = 4  # r, g, b, depth: the network input

_MM_PER_M = np.float32(DEPTH_MM_PER_M)
_M_PER_MM = np.float32(1.0 / DEPTH_MM_PER_M)
_PER_255 = np.float32(1.0 / 255.0)


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """Depth [m], any shape -> uint16 little-endian [mm]: rounded half up, saturating at 65535,
    0 for non-finite or non-positive values (no reading)."""
    with np.errstate(over="ignore"):  # a huge finite depth overflows to inf here and saturates below
        mm = np.multiply(depth_m, _MM_PER_M, dtype=np.float32)
    mm[~np.isfinite(depth_m)] = 0.0  # NaN and +-inf: no reading (a huge finite depth saturates below)
    mm += np.float32(0.5)  # round half up by the truncation below
    np.maximum(mm, np.float32(0.0), out=mm)
    np.minimum(mm, np.float32(DEPTH_MM_MAX), out=mm)
    return mm.astype("<u2")


def depth_from_mm(depth_mm: np.ndarray) -> np.ndarray:
    """uint16 depth [mm] -> float32 [m] (0 stays 0 = no reading)."""
    return np.multiply(depth_mm, _M_PER_MM, dtype=np.float32)


def rgbd_input(rgb: np.ndarray, depth_m: np.ndarray, *, channels_first: bool = False) -> np.ndarray:
    """The network input of one frame, float32: r, g, b in [0, 1] and depth [m] quantised by :func:`depth_to_mm`.

    rgb: (H, W, 3) uint8; depth_m: (H, W) horizontal range [m], as sensed or as
    read back from a shard or a log (quantising again changes nothing).
    Returns (H, W, 4), or (4, H, W) with ``channels_first`` (the torch layout).
    """
    rgb = np.asarray(rgb)
    depth_m = np.asarray(depth_m)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8 or depth_m.shape != rgb.shape[:2]:
        raise ValueError(f"expected rgb (H, W, 3) uint8 and depth (H, W), got {rgb.shape} {rgb.dtype} and {depth_m.shape}")
    out = np.empty((RGBD_CHANNELS, *depth_m.shape), dtype=np.float32)
    out[:3] = rgb.transpose(2, 0, 1)
    out[:3] *= _PER_255
    out[3] = depth_from_mm(depth_to_mm(depth_m))
    # One computation for both layouts, so they agree bit for bit; channels-last is a copy of it.
    return out if channels_first else np.ascontiguousarray(out.transpose(1, 2, 0))
