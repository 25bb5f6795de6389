"""The one pinhole camera model, shared by the renderer, the labeler and the mapper.

Frames (all right-handed, metres, radians):

- ``world``: x, y on the floor, z up. The agent's pose is (x, y, theta), theta
  measured from +x towards +y.
- ``camera`` (optical, as ROS and Foxglove use it): x right, y down, z forward.
  The camera sits at height ``height`` above the agent's centre, level, looking
  along theta.

Depth is the *horizontal* Euclidean distance from the camera to the visible
point (2.5D, as in Doom): ``range = sqrt(X**2 + Z**2)`` in camera coordinates.
It is not the z-buffer value ``Z``; :meth:`PinholeCamera.lift` and
:meth:`PinholeCamera.project` convert between the two, so every stage uses the
same definition. The A2L reference code used a linear pixel-to-angle map with a
different FOV in each stage; this module exists so that cannot happen here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from l2m.errors import ConfigError


@dataclass(frozen=True)
class PinholeCamera:
    """A level pinhole camera with square pixels and no distortion.

    width, height: image size [px]
    hfov_deg: horizontal field of view [deg]
    mount_height: camera height above the floor [m]
    """

    width: int = 96
    height: int = 72
    hfov_deg: float = 60.0
    mount_height: float = 0.5
    fx: float = field(init=False)
    fy: float = field(init=False)
    cx: float = field(init=False)
    cy: float = field(init=False)

    def __post_init__(self) -> None:
        if self.width < 8 or self.height < 8:
            raise ConfigError(f"camera image must be at least 8x8 px, got {self.width}x{self.height}")
        if not 10.0 <= self.hfov_deg <= 170.0:
            raise ConfigError(f"hfov_deg must be in [10, 170], got {self.hfov_deg}")
        fx = (self.width / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)
        object.__setattr__(self, "fx", fx)
        object.__setattr__(self, "fy", fx)  # square pixels
        # Pixel centres sit at integer + 0.5; the principal point is the image centre.
        object.__setattr__(self, "cx", self.width / 2.0)
        object.__setattr__(self, "cy", self.height / 2.0)

    @classmethod
    def from_resolution(cls, resolution: str, **kwargs: float) -> "PinholeCamera":
        """Build from a ``"WxH"`` string such as ``"96x72"``."""
        try:
            w, h = (int(p) for p in resolution.lower().split("x"))
        except ValueError:
            raise ConfigError(f"resolution must look like 96x72, got {resolution!r}") from None
        return cls(width=w, height=h, **kwargs)

    @property
    def resolution(self) -> str:
        return f"{self.width}x{self.height}"

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix (row-major)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def P(self) -> np.ndarray:
        """3x4 projection matrix [K | 0]; Foxglove projects with P."""
        return np.hstack([self.K, np.zeros((3, 1))])

    @property
    def scanline_row(self) -> int:
        """The centre depth scanline: the row through the horizon (odd heights) or just above it
        (even heights). Its rays never slope down, so it sees only what is taller than the camera."""
        return (self.height - 1) // 2

    @property
    def vfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan(self.cy / self.fy))

    def column_tangents(self) -> np.ndarray:
        """(W,) tan of each pixel column's ray angle to the optical axis, right positive."""
        return ((np.arange(self.width) + 0.5 - self.cx) / self.fx).astype(np.float32)

    def row_tangents(self) -> np.ndarray:
        """(H,) tan of each pixel row's ray angle below the optical axis, down positive."""
        return ((np.arange(self.height) + 0.5 - self.cy) / self.fy).astype(np.float32)

    def lift(self, u: np.ndarray, v: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Pixels (u, v) [px] with horizontal range ``depth`` [m] -> camera-frame points (..., 3).

        ``u``, ``v`` are continuous pixel coordinates (pixel centres at +0.5).
        """
        tx = (np.asarray(u, dtype=np.float64) - self.cx) / self.fx
        ty = (np.asarray(v, dtype=np.float64) - self.cy) / self.fy
        z = np.asarray(depth, dtype=np.float64) / np.sqrt(1.0 + tx * tx)
        return np.stack([tx * z, ty * z, z], axis=-1)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Camera-frame points (..., 3) -> (u, v, depth). Points behind the camera give NaN."""
        p = np.asarray(points, dtype=np.float64)
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            zs = np.where(z > 1e-9, z, np.nan)
            u = self.fx * x / zs + self.cx
            v = self.fy * y / zs + self.cy
        return u, v, np.hypot(x, np.where(z > 1e-9, z, np.nan))

    def lift_image(self, depth: np.ndarray) -> np.ndarray:
        """A whole (H, W) depth image -> (H, W, 3) camera-frame points at the pixel centres."""
        if depth.shape != (self.height, self.width):
            raise ValueError(f"depth image is {depth.shape[1]}x{depth.shape[0]}, camera is {self.resolution}")
        v, u = np.mgrid[0 : self.height, 0 : self.width]
        return self.lift(u + 0.5, v + 0.5, depth)


def camera_to_world(points_cam: np.ndarray, pose: tuple[float, float, float], mount_height: float) -> np.ndarray:
    """Camera-frame points (..., 3) seen from agent pose (x, y, theta) -> world points (..., 3)."""
    x0, y0, th = pose
    c, s = math.cos(th), math.sin(th)
    X, Y, Z = points_cam[..., 0], points_cam[..., 1], points_cam[..., 2]
    # optical z -> (c, s, 0); optical x (right) -> (s, -c, 0); optical y (down) -> (0, 0, -1)
    wx = x0 + Z * c + X * s
    wy = y0 + Z * s - X * c
    wz = mount_height - Y
    return np.stack([wx, wy, wz], axis=-1)


def world_to_camera(points_world: np.ndarray, pose: tuple[float, float, float], mount_height: float) -> np.ndarray:
    """World points (..., 3) -> camera-frame points (..., 3) for agent pose (x, y, theta)."""
    x0, y0, th = pose
    c, s = math.cos(th), math.sin(th)
    dx = points_world[..., 0] - x0
    dy = points_world[..., 1] - y0
    Z = dx * c + dy * s
    X = dx * s - dy * c
    Y = mount_height - points_world[..., 2]
    return np.stack([X, Y, Z], axis=-1)
