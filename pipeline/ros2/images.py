"""``sensor_msgs`` images to arrays: colour to RGB uint8, depth to metres along the optical axis, resized.

Colour: ``Image`` ``rgb8``, ``bgr8``, ``mono8`` or ``CompressedImage`` (jpeg,
png). Depth: ``Image`` ``16UC1`` [mm] or ``32FC1`` [m], along the optical axis
(ROS depth cameras' Z), 0 and NaN = no reading. Resizing: colour by area
averaging (``cv2.INTER_AREA``, see :func:`resize_colour`), depth by the nearest source pixel to each
target pixel centre (``cv2.INTER_NEAREST_EXACT``), so a depth pixel is always a
measured surface, never a blend of a foreground and a background one.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from .bag import Ros2Error

COLOUR_ENCODINGS = ("rgb8", "bgr8", "mono8")
DEPTH_ENCODINGS = {"16UC1": 0.001, "32FC1": 1.0}  # metres per stored unit
COMPRESSED_FORMATS = ("jpeg", "jpg", "png")


def _pixels(msg: Any, dtype: str, channels: int, where: str) -> np.ndarray:
    """A raw ``Image``'s pixels as an (H, W[, C]) array, honouring ``step`` (row padding) and ``is_bigendian``."""
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    row = msg.width * channels * dt.itemsize
    data = np.asarray(msg.data, dtype=np.uint8)
    if msg.step < row or len(data) < msg.step * msg.height:
        raise Ros2Error(f"{where}: {msg.encoding} image {msg.width}x{msg.height} with step {msg.step} holds {len(data)} bytes")
    rows = data[: msg.step * msg.height].reshape(msg.height, msg.step)[:, :row]
    shape = (msg.height, msg.width, channels) if channels > 1 else (msg.height, msg.width)
    return np.ascontiguousarray(rows).view(dt).reshape(shape)


def colour_image(msg: Any, msgtype: str, where: str) -> np.ndarray:
    """An ``Image`` or ``CompressedImage`` -> (H, W, 3) RGB uint8."""
    if msgtype.endswith("CompressedImage"):
        fmt = msg.format.lower()
        if not any(f in fmt for f in COMPRESSED_FORMATS):
            raise Ros2Error(f"{where}: unsupported compressed format {msg.format!r} (jpeg or png)")
        bgr = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise Ros2Error(f"{where}: a {msg.format} image that does not decode")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    if msg.encoding == "rgb8":
        return _pixels(msg, "u1", 3, where)
    if msg.encoding == "bgr8":
        return cv2.cvtColor(_pixels(msg, "u1", 3, where), cv2.COLOR_BGR2RGB)
    if msg.encoding == "mono8":
        return cv2.cvtColor(_pixels(msg, "u1", 1, where), cv2.COLOR_GRAY2RGB)
    raise Ros2Error(f"{where}: unsupported encoding {msg.encoding!r} (colour: {', '.join(COLOUR_ENCODINGS)}, jpeg or png)")


def depth_image(msg: Any, where: str) -> np.ndarray:
    """A depth ``Image`` -> (H, W) in its stored units (uint16 mm or float32 m); see :func:`depth_metres`."""
    if msg.encoding == "16UC1":
        return _pixels(msg, "u2", 1, where)
    if msg.encoding == "32FC1":
        return _pixels(msg, "f4", 1, where)
    raise Ros2Error(f"{where}: unsupported depth encoding {msg.encoding!r} ({' or '.join(DEPTH_ENCODINGS)})")


def depth_metres(depth: np.ndarray, encoding: str) -> np.ndarray:
    """Stored depth -> float32 metres along the optical axis; NaN, inf and <= 0 become 0 (no reading)."""
    metres = np.multiply(depth, np.float32(DEPTH_ENCODINGS[encoding]), dtype=np.float32)
    if depth.dtype.kind != "u":  # millimetres in uint16 are finite and >= 0 already
        metres[~(metres > 0) | ~np.isfinite(metres)] = 0.0
    return metres


def resize_colour(rgb: np.ndarray, width: int, height: int) -> np.ndarray:
    """Area averaging; halved first while at least twice the target size (OpenCV's integer-factor path is 2.5x
    faster than its general one: 0.46 vs 1.14 ms for 640x480 -> 96x72 on one core)."""
    while rgb.shape[1] >= 2 * width and rgb.shape[0] >= 2 * height and rgb.shape[1] % 2 == 0 and rgb.shape[0] % 2 == 0:
        rgb = cv2.resize(rgb, (rgb.shape[1] // 2, rgb.shape[0] // 2), interpolation=cv2.INTER_AREA)
    if rgb.shape[:2] == (height, width):
        return rgb
    return cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA)


def resize_depth(depth: np.ndarray, width: int, height: int) -> np.ndarray:
    if depth.shape[:2] == (height, width):
        return depth
    return cv2.resize(depth, (width, height), interpolation=cv2.INTER_NEAREST_EXACT)


class Undistorter:
    """Undistorts full-size images with their ``CameraInfo`` (plumb_bob or rational_polynomial), keeping the same K:
    one remap table, bilinear for colour, nearest for depth (no blended surfaces)."""

    def __init__(self, K_ros: np.ndarray, D: np.ndarray, width: int, height: int) -> None:
        self._maps = cv2.initUndistortRectifyMap(K_ros, D, None, K_ros, (width, height), cv2.CV_32FC1)

    def colour(self, rgb: np.ndarray) -> np.ndarray:
        return cv2.remap(rgb, *self._maps, interpolation=cv2.INTER_LINEAR)

    def depth(self, depth: np.ndarray) -> np.ndarray:
        return cv2.remap(depth, *self._maps, interpolation=cv2.INTER_NEAREST)
