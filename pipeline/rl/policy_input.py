"""The RL policy's observation, built from what the agent senses only (paper §4.1, after Chen et al. 2019).

    inputs = PolicyInput(config, camera, start_odometry, goal=None)
    x = inputs.observe(obs)  # {"rgb", "depth", "map_small", "map_large"[, "goal"]}

The maps are the agent's own :class:`~l2m.pipeline.nav.mapping.GlobalMap`, built
from depth at the *estimated* (odometry) pose, plus the trail of estimated poses;
the crops are egocentric and heading-up: row 0 is ahead, the agent at the centre.
Channels of a crop (uint8, 255 = all of the pixel's cells): explored by the
scanline, scanline obstacle, visited. The goal (navigation) is the goal estimate
in the frame of the estimated pose, (forward, left) [m]. Nothing here reads ground
truth: the gym environments and the evaluation's ``ppo`` agents share this class,
so the policy sees the same inputs in training and under the protocol.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np
from l2m.sim.camera import PinholeCamera
from l2m.sim.types import Observation

from ..nav.mapping import GlobalMap, MapConfig
from .config import InputConfig

GOAL_RANGE = 200.0  # |forward|, |left| of the goal are clipped to this [m]: more than any map's diagonal
CROP_CHANNELS = 3  # explored, obstacle, visited


def egocentric_crop(
    window: np.ndarray | Sequence[np.ndarray],
    corner: tuple[float, float],
    cell_size: float,
    pose: tuple[float, float, float],
    extent: float,
    pixels: int,
) -> np.ndarray:
    """(pixels, pixels, C) uint8: the square of side ``extent`` [m] around ``pose``, heading up.

    ``window`` (rows, cols, C) uint8, or its C layers (rows, cols) uint8 (views are
    fine), is a raster of cells of ``cell_size`` [m] whose cell (0, 0) has its corner
    at world ``corner`` (x, y) [m], rows along +y. It is first shrunk by whole cells
    (area average, so a thin wall in a coarse crop fades instead of vanishing at
    random), then rotated and scaled with bilinear sampling. Outside the window reads 0.
    """
    layers = [window[..., i] for i in range(window.shape[2])] if isinstance(window, np.ndarray) else list(window)
    channels = len(layers)
    shrink = max(int(extent / (pixels * cell_size)), 1)  # whole cells per output pixel, rounded down
    h, w = (layers[0].shape[0] // shrink) * shrink, (layers[0].shape[1] // shrink) * shrink
    if h == 0 or w == 0:
        return np.zeros((pixels, pixels, channels), np.uint8)
    if shrink > 1:  # layer by layer: the same averages, without interleaving the large window first
        layers = [cv2.resize(layer[:h, :w], (w // shrink, h // shrink), interpolation=cv2.INTER_AREA) for layer in layers]
    window = cv2.merge(layers)
    cell = cell_size * shrink
    # Inverse map: output pixel (u, v) -> window pixel (cx, cy). The output centre cc is the
    # pose; up (-v) is the heading, left (-u) its left; integer coordinates are pixel centres.
    k = pixels / extent * cell  # output pixels per window pixel
    c, s = math.cos(pose[2]), math.sin(pose[2])
    cc = (pixels - 1) / 2.0
    ax = (pose[0] - corner[0]) / cell - 0.5
    ay = (pose[1] - corner[1]) / cell - 0.5
    inverse = np.array([[s / k, -c / k, ax + cc * (c - s) / k], [-c / k, -s / k, ay + cc * (s + c) / k]])
    out = cv2.warpAffine(
        np.ascontiguousarray(window), inverse, (pixels, pixels),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT, borderValue=0,
    )
    return out.reshape(pixels, pixels, channels)


def goal_in_frame(goal_xy: tuple[float, float], pose: tuple[float, float, float]) -> np.ndarray:
    """(2,) float32: ``goal_xy`` (world or odometry frame) as (forward, left) [m] from ``pose``, clipped to GOAL_RANGE."""
    dx, dy = goal_xy[0] - pose[0], goal_xy[1] - pose[1]
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.clip(np.array([dx * c + dy * s, -dx * s + dy * c], np.float32), -GOAL_RANGE, GOAL_RANGE)


class PolicyInput:
    """One episode's policy observations: the agent's map, its trail and (navigation) its goal estimate."""

    def __init__(
        self,
        config: InputConfig,
        camera: PinholeCamera,
        start_odometry: tuple[float, float, float],
        goal: tuple[float, float] | None = None,
    ) -> None:
        """``goal``: navigation only, relative to the start as (forward, left) [m] in its frame."""
        self.config = config
        self.camera = camera
        self.map = GlobalMap(MapConfig(), (float(start_odometry[0]), float(start_odometry[1])))
        self.goal_xy: tuple[float, float] | None = None  # the goal in the odometry frame [m]
        if goal is not None:
            x0, y0, th = start_odometry
            fwd, left = goal
            self.goal_xy = (x0 + fwd * math.cos(th) - left * math.sin(th), y0 + fwd * math.sin(th) + left * math.cos(th))
        r = config.trail_radius / self.map.config.cell_size
        n = int(math.ceil(r))
        rows, cols = np.mgrid[-n : n + 1, -n : n + 1]
        self._trail = np.stack([rows[rows**2 + cols**2 <= r * r], cols[rows**2 + cols**2 <= r * r]], axis=1)
        self._explored_area = 0.0  # the map's, counted once per observation (the reward reads it twice a step)

    @property
    def explored_area(self) -> float:
        """Area [m²] the agent's own map has observed (the scorer's definition, on the estimated map)."""
        return self._explored_area

    def goal_distance(self, pose: tuple[float, float, float]) -> float:
        """Distance [m] from ``pose`` (estimated) to the goal estimate."""
        return math.hypot(self.goal_xy[0] - pose[0], self.goal_xy[1] - pose[1])

    def observe(self, obs: Observation) -> dict[str, np.ndarray]:
        """Integrate one observation (depth at the odometry pose) and return the policy's input dict."""
        cfg = self.config
        pose = obs.odometry
        self.map.integrate(obs.depth, pose, self.camera)
        self._explored_area = self.map.explored_area()
        grid = self.map.grid
        cells = self._trail + grid.to_cell(np.asarray(pose[:2]))
        cells = cells[grid.contains(cells)]
        self.map.visited[cells[:, 0], cells[:, 1]] = True  # a map layer: it grows with the grid
        x = {
            **self.images(obs),
            "map_small": self._crop(pose, cfg.small_crop),
            "map_large": self._crop(pose, cfg.large_crop),
        }
        if self.goal_xy is not None:
            x["goal"] = goal_in_frame(self.goal_xy, pose)
        return x

    def images(self, obs: Observation) -> dict[str, np.ndarray]:
        """rgb (h, w, 3) uint8 and depth (h, w) float32 [m], resized to ``config.image``."""
        size = self.config.image_size
        rgb, depth = obs.rgb, np.nan_to_num(obs.depth, nan=0.0, posinf=0.0)
        if (rgb.shape[1], rgb.shape[0]) != size:
            rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
            depth = cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST)
        return {"rgb": np.ascontiguousarray(rgb), "depth": np.clip(depth, 0.0, self.config.max_depth).astype(np.float32)}

    def _crop(self, pose: tuple[float, float, float], extent: float) -> np.ndarray:
        """One crop of the map layers; only the window the rotated square can touch is read."""
        grid = self.map.grid
        row0, col0, row1, col1 = grid.window(pose[:2], extent * math.sqrt(0.5))
        win = (slice(row0, row1), slice(col0, col1))
        known = self.map.known[win]
        obstacle = known & (self.map.occupancy[win] >= self.map.config.obstacle_threshold)
        layers = [np.multiply(layer, np.uint8(255), dtype=np.uint8) for layer in (known, obstacle, self.map.visited[win])]  # 0 / 255
        corner = (grid.origin[0] + col0 * grid.cell_size, grid.origin[1] + row0 * grid.cell_size)
        return egocentric_crop(layers, corner, grid.cell_size, pose, extent, self.config.crop_pixels)
