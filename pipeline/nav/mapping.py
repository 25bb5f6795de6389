"""Mapping: egocentric geometric and semantic maps, their fusion, and the global allocentric map.

Every map here is a raster of square cells aligned with the odometry frame
(which equals the world frame at reset). Cells are indexed ``[row, col]`` with
``row`` along +y and ``col`` along +x; cell ``(r, c)`` covers
``[x0 + c * s, x0 + (c + 1) * s) x [y0 + r * s, y0 + (r + 1) * s)``.

- :func:`geometric_map` (M^G): the centre depth scanline, free along each ray and
  an obstacle at its end. Only things as tall as the camera are in it: barrels,
  ledges and lava are not (the geometry–affordance mismatch of the paper).
- :func:`semantic_map` (M^S): the predicted P(non-navigable) of the pixels that
  lie on the floor, carried to the ground plane with the same camera model, plus
  the pixels of things lower than the camera (what the scanline cannot see).
- :func:`fuse_cost`: scanline obstacles are impassable (``inf``), every other
  observed cell costs 1, plus ``hazard_cost * ((P - t) / (1 - t)) ** hazard_power`` where P is above
  ``t = hazard_threshold`` (the model calls the cell non-navigable).
- :func:`depth_obstacles`: the stronger geometric baseline's obstacles, every
  pixel between the floor and the body's height (``obstacles_from="depth"``).
- :class:`GlobalMap` (G): the egocentric maps are accumulated at the *estimated*
  pose, as an exponential running average per cell; the grid grows as needed.

"Egocentric" maps are centred on the agent but axis-aligned with the global map,
so accumulating them is an array slice, not a resampling that would blur
obstacles. Everything is vectorised over rays, pixels and cells.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import cv2
import numba
import numpy as np
from l2m.sim.camera import PinholeCamera, camera_to_world, world_to_camera
from l2m.errors import ConfigError

from .layers import LayerConfig, add_layers, forget_moving, mark_moving


FORGET_EVERY = 10  # steps between passes of forget_moving over the whole map (0.5 ms a pass at 768² cells)


@dataclass(frozen=True)
class MapConfig:
    """Geometry and fusion of the maps."""

    cell_size: float = 0.125  # side of one cell [m]: half the body radius of the agents we build for
    size_cells: int = 768  # side of the global map at reset [cells] (96 m at 0.125 m); it grows as the agent goes
    grow_cells: int = 128  # the map grows by at least this many cells on a side the agent's view would leave [cells]
    obstacles_from: str = "scanline"  # "scanline" (M^G of the paper) or "depth": every pixel between floor and body_height
    body_height: float = 0.6  # "depth" obstacles: pixels below this height above the floor block the body [m]
    max_range: float = 10.0  # scanline readings are trusted up to this range [m]; farther ones mark free space only
    semantic_range: float = 6.0  # pixels farther than this are not projected [m]: a floor row covers ~0.9 m there
    floor_tolerance: float = 0.1  # a lifted pixel with |z| below this is on the floor [m]
    update_rate: float = 0.5  # weight of the newest observation in the per-cell running average
    obstacle_threshold: float = 0.5  # an averaged scanline occupancy at or above this is an obstacle
    hazard_cost: float = 40.0  # extra cost of a cell with P(non-navigable) = 1
    hazard_power: float = 2.0  # cost grows as P ** power: confident hazards cost much, model noise little
    # Below this P the model calls the cell navigable, and it costs what seen floor costs: charging model noise
    # on seen floor made unknown space (cost 1) cheaper than floor seen safe, and the agent wandered into it.
    hazard_threshold: float = 0.5  # P(non-navigable) from which hazard cost starts, rising to hazard_cost at P = 1
    hazard_margin: float = 0.25  # hazard cost is spread this far around each cell [m] (the body's extent)
    # Unknown space is a guess: at the cost of seen floor, a route through it beat any route past a known hazard,
    # and the agent spent its steps on detours that were walled (nav+affordance on maps 1004, 1006: 2 successes of 10 -> 9).
    unknown_cost: float = 2.0  # cost of an unobserved cell: paths may cross unknown space, at twice the price of seen floor
    layers: LayerConfig = field(default_factory=LayerConfig)  # bumper, damage and moving-thing layers

    def __post_init__(self) -> None:
        problems = []
        if self.cell_size <= 0:
            problems.append(f"cell_size must be > 0, got {self.cell_size}")
        if self.size_cells < 16 or self.grow_cells < 1:
            problems.append(f"size_cells must be >= 16 and grow_cells >= 1, got {self.size_cells}, {self.grow_cells}")
        if self.obstacles_from not in ("scanline", "depth"):
            problems.append(f"obstacles_from must be 'scanline' or 'depth', got {self.obstacles_from!r}")
        if self.body_height <= self.floor_tolerance:
            problems.append(f"body_height must be above floor_tolerance, got {self.body_height}")
        if not 0 < self.semantic_range <= self.max_range:
            problems.append(f"semantic_range must be in (0, max_range], got {self.semantic_range}")
        if not 0 < self.update_rate <= 1:
            problems.append(f"update_rate must be in (0, 1], got {self.update_rate}")
        if not 0 <= self.hazard_threshold < 1:
            problems.append(f"hazard_threshold must be in [0, 1), got {self.hazard_threshold}")
        if self.hazard_cost < 0 or self.unknown_cost < 1:
            problems.append("hazard_cost must be >= 0 and unknown_cost >= 1 (A* needs every step to cost >= 1)")
        if problems:
            raise ConfigError("invalid MapConfig: " + "; ".join(problems))


@dataclass(frozen=True)
class GridGeometry:
    """Where the cells are: origin (x0, y0) of cell (0, 0)'s corner [m], cell side [m], (rows, cols)."""

    origin: tuple[float, float]
    cell_size: float
    shape: tuple[int, int]

    @classmethod
    def centred(cls, centre: tuple[float, float], config: MapConfig) -> "GridGeometry":
        half = config.size_cells * config.cell_size / 2.0
        return cls((centre[0] - half, centre[1] - half), config.cell_size, (config.size_cells, config.size_cells))

    def to_cell(self, xy: np.ndarray) -> np.ndarray:
        """World points (..., 2) [m] -> integer cells (..., 2) as (row, col); may lie outside the grid."""
        xy = np.asarray(xy, dtype=np.float64)
        col = np.floor((xy[..., 0] - self.origin[0]) / self.cell_size)
        row = np.floor((xy[..., 1] - self.origin[1]) / self.cell_size)
        return np.stack([row, col], axis=-1).astype(np.int64)

    def to_world(self, cells: np.ndarray) -> np.ndarray:
        """Cells (..., 2) as (row, col) -> their centres (..., 2) as (x, y) [m]."""
        cells = np.asarray(cells, dtype=np.float64)
        x = self.origin[0] + (cells[..., 1] + 0.5) * self.cell_size
        y = self.origin[1] + (cells[..., 0] + 0.5) * self.cell_size
        return np.stack([x, y], axis=-1)

    def contains(self, cells: np.ndarray) -> np.ndarray:
        cells = np.asarray(cells)
        return (cells[..., 0] >= 0) & (cells[..., 0] < self.shape[0]) & (cells[..., 1] >= 0) & (cells[..., 1] < self.shape[1])

    def window(self, centre_xy: tuple[float, float], radius: float) -> tuple[int, int, int, int]:
        """(row0, col0, row1, col1), half-open and clipped to the grid, of the cells within ``radius`` [m]."""
        r, c = self.to_cell(np.asarray(centre_xy))
        half = int(math.ceil(radius / self.cell_size)) + 1
        return (
            int(np.clip(r - half, 0, self.shape[0])),
            int(np.clip(c - half, 0, self.shape[1])),
            int(np.clip(r + half + 1, 0, self.shape[0])),
            int(np.clip(c + half + 1, 0, self.shape[1])),
        )


@dataclass(frozen=True)
class EgoMap:
    """One step's local maps: a window ``[row0:row0+h, col0:col0+w]`` of the global grid.

    free, obstacle: (h, w) bool, the geometric map M^G (obstacle wins where both)
    hazard: (h, w) float32 P(non-navigable) of the semantic map M^S, NaN where it
        saw nothing; None for a geometry-only agent
    """

    row0: int
    col0: int
    free: np.ndarray
    obstacle: np.ndarray
    hazard: np.ndarray | None

    @property
    def window(self) -> tuple[slice, slice]:
        h, w = self.free.shape
        return slice(self.row0, self.row0 + h), slice(self.col0, self.col0 + w)


def centre_rows(camera: PinholeCamera) -> list[int]:
    """The pixel rows of the centre scanline: the one or two rows nearest the optical axis."""
    return sorted({(camera.height - 1) // 2, camera.height // 2})


def geometric_map(
    depth: np.ndarray, pose: tuple[float, float, float], camera: PinholeCamera, grid: GridGeometry, config: MapConfig
) -> tuple[int, int, np.ndarray, np.ndarray]:
    """M^G from the centre scanline: (row0, col0, free, obstacle) in a window around the agent.

    Of the two rows nearest the axis (even image heights) each column keeps the
    farther reading: a tall thing is seen by both, so the maximum only discards a
    low thing the slightly downward row may graze at long range. Missing readings
    (0, NaN) mark nothing. Readings beyond ``max_range`` mark free space to
    ``max_range`` but no obstacle.
    """
    scan = np.nan_to_num(depth[centre_rows(camera)].astype(np.float64), nan=0.0, posinf=0.0).max(axis=0)  # (W,)
    valid = scan > 0
    hit = valid & (scan < config.max_range)
    reach = np.where(valid, np.minimum(scan, config.max_range), 0.0)
    u = np.arange(camera.width) + 0.5
    origin = np.asarray(pose[:2], dtype=np.float64)

    def ray_ends(rng: np.ndarray) -> np.ndarray:  # (W,) ranges -> (W, 2) world xy on the axis row
        return camera_to_world(camera.lift(u, np.full_like(u, camera.cy), rng), pose, camera.mount_height)[:, :2]

    row0, col0, row1, col1 = grid.window(pose[:2], config.max_range)
    shape = (row1 - row0, col1 - col0)
    # Free: the star-shaped polygon from the camera through the ray ends. The ends
    # of hits are pulled back half a cell so depth noise does not erase the wall.
    free_ends = ray_ends(np.where(hit, np.maximum(reach - 0.5 * grid.cell_size, 0.0), reach))
    poly = np.vstack([origin[None], free_ends])
    # cv2 puts integer coordinates at cell centres; 4 fractional bits of precision.
    px = ((poly[:, 0] - grid.origin[0]) / grid.cell_size - 0.5 - col0) * 16.0
    py = ((poly[:, 1] - grid.origin[1]) / grid.cell_size - 0.5 - row0) * 16.0
    free = np.zeros(shape, dtype=np.uint8)
    cv2.fillPoly(free, [np.round(np.stack([px, py], axis=1)).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=4)
    obstacle = np.zeros(shape, dtype=bool)
    cells = grid.to_cell(ray_ends(reach)[hit]) - np.array([row0, col0])
    inside = (cells[:, 0] >= 0) & (cells[:, 0] < shape[0]) & (cells[:, 1] >= 0) & (cells[:, 1] < shape[1])
    obstacle[cells[inside, 0], cells[inside, 1]] = True
    return row0, col0, free.astype(bool) & ~obstacle, obstacle


def depth_obstacles(
    depth: np.ndarray,
    pose: tuple[float, float, float],
    camera: PinholeCamera,
    grid: GridGeometry,
    config: MapConfig,
    window: tuple[int, int, int, int],
) -> np.ndarray:
    """(h, w) bool of ``window``: cells holding a pixel between the floor and ``body_height``, within ``max_range``.

    The height filter of a depth-camera costmap (a ROS voxel or STVL layer in 2D):
    everything the body would hit is an obstacle, whether the centre scanline
    sees it or not (barrels, ledges); floor is not (lava is floor: only semantics
    can tell it apart).
    """
    depth = np.nan_to_num(depth.astype(np.float64), nan=0.0, posinf=0.0)
    points = camera_to_world(camera.lift_image(depth), pose, camera.mount_height)  # (H, W, 3)
    rng = np.hypot(points[..., 0] - pose[0], points[..., 1] - pose[1])
    low = (depth > 0) & (rng < config.max_range) & (points[..., 2] > config.floor_tolerance) & (points[..., 2] < config.body_height)
    row0, col0, row1, col1 = window
    out = np.zeros((row1 - row0, col1 - col0), dtype=bool)
    cells = grid.to_cell(points[low][:, :2]) - np.array([row0, col0])
    inside = (cells[:, 0] >= 0) & (cells[:, 0] < out.shape[0]) & (cells[:, 1] >= 0) & (cells[:, 1] < out.shape[1])
    out[cells[inside, 0], cells[inside, 1]] = True
    return out


def semantic_map(
    depth: np.ndarray,
    p_nonnav: np.ndarray,
    pose: tuple[float, float, float],
    camera: PinholeCamera,
    grid: GridGeometry,
    config: MapConfig,
) -> tuple[int, int, np.ndarray]:
    """M^S: (row0, col0, hazard) with hazard (h, w) float32 P(non-navigable), NaN where unobserved.

    Each pixel is lifted with its depth and carried to the world at the estimated
    pose. Floor pixels (|z| <= floor_tolerance) are read in the inverse direction:
    every cell in range is projected into the image and takes the prediction of
    the pixel it lands on if that pixel sees floor. Far floor rows are sparse on
    the ground (a row spans ~0.9 m at 6 m), so splatting them forward would leave
    stripes; a cell whose pixel sees something else is occluded and stays unknown.
    Pixels above the floor but below the camera (barrels, ledges, the feet of
    monsters: what the scanline never sees) are splatted forward onto their
    cells, whose value is the larger of the two readings.
    """
    if p_nonnav.shape != depth.shape:
        raise ValueError(f"affordance map is {p_nonnav.shape}, depth image is {depth.shape}")
    depth = np.nan_to_num(depth.astype(np.float64), nan=0.0, posinf=0.0)
    points = camera_to_world(camera.lift_image(depth), pose, camera.mount_height)  # (H, W, 3)
    rng = np.hypot(points[..., 0] - pose[0], points[..., 1] - pose[1])
    usable = (depth > 0) & (rng <= config.semantic_range)
    floor = usable & (np.abs(points[..., 2]) <= config.floor_tolerance)
    low = usable & (points[..., 2] > config.floor_tolerance) & (points[..., 2] < camera.mount_height)

    row0, col0, row1, col1 = grid.window(pose[:2], config.semantic_range)
    hazard = np.full((row1 - row0, col1 - col0), np.nan, dtype=np.float32)
    # Only cells in range and inside the horizontal field of view can be seen.
    cells = _disk_offsets(int(math.ceil(config.semantic_range / grid.cell_size))) + grid.to_cell(np.asarray(pose[:2]))
    rel = grid.to_world(cells) - np.asarray(pose[:2])
    c, s = math.cos(pose[2]), math.sin(pose[2])
    ahead = rel[:, 0] * c + rel[:, 1] * s
    right = rel[:, 0] * s - rel[:, 1] * c
    keep = (np.hypot(rel[:, 0], rel[:, 1]) <= config.semantic_range) & (np.abs(right) < ahead * (camera.cx / camera.fx))
    keep &= grid.contains(cells)
    cells = cells[keep]
    ground = np.concatenate([grid.to_world(cells), np.zeros((len(cells), 1))], axis=1)
    u, v, _ = camera.project(world_to_camera(ground, pose, camera.mount_height))
    seen = (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
    iu, iv = u[seen].astype(np.int64), v[seen].astype(np.int64)
    on_floor = floor[iv, iu]
    cells = cells[seen][on_floor] - np.array([row0, col0])
    hazard[cells[:, 0], cells[:, 1]] = p_nonnav[iv[on_floor], iu[on_floor]]

    if low.any():
        cells = grid.to_cell(points[low][:, :2]) - np.array([row0, col0])
        _splat_mean_max(hazard, cells, p_nonnav[low])
    return row0, col0, hazard


@numba.njit(cache=True)
def _splat_mean_max(hazard: np.ndarray, cells: np.ndarray, values: np.ndarray) -> None:
    """In place: each cell of ``hazard`` (h, w) that ``cells`` (N, 2) (row, col) hit takes the larger of its value
    and the mean of the ``values`` (N,) landing on it; a NaN (unseen floor) gives way, as in ``np.fmax``.

    Compiled: the numpy version (np.unique, two bincounts) cost 0.46 ms of the 1.8 ms of a frame's
    semantic map. The sums run in float64 in input order, as ``np.bincount`` adds, so the bytes are the same.
    """
    h, w = hazard.shape
    total = np.zeros((h, w), np.float64)
    count = np.zeros((h, w), np.int64)
    for i in range(cells.shape[0]):
        r, c = cells[i, 0], cells[i, 1]
        if 0 <= r < h and 0 <= c < w:
            total[r, c] += np.float64(values[i])
            count[r, c] += 1
    for r in range(h):
        for c in range(w):
            if count[r, c]:
                mean = total[r, c] / count[r, c]
                old = np.float64(hazard[r, c])
                hazard[r, c] = mean if np.isnan(old) else (old if np.isnan(mean) else max(old, mean))


@functools.lru_cache(maxsize=8)
def _disk_offsets(radius_cells: int) -> np.ndarray:
    """(N, 2) int (row, col) offsets of the cells within ``radius_cells`` of a centre cell (shared, do not modify)."""
    r = radius_cells + 1
    rows, cols = np.mgrid[-r : r + 1, -r : r + 1]
    inside = rows**2 + cols**2 <= r * r
    out = np.stack([rows[inside], cols[inside]], axis=1).astype(np.int64)
    out.flags.writeable = False
    return out


def egocentric_maps(
    depth: np.ndarray,
    pose: tuple[float, float, float],
    camera: PinholeCamera,
    grid: GridGeometry,
    config: MapConfig,
    p_nonnav: np.ndarray | None = None,
) -> EgoMap:
    """M^G and (given the affordance prediction) M^S of one frame, in one window of the global grid."""
    if depth.shape != (camera.height, camera.width):
        raise ValueError(f"depth image is {depth.shape[1]}x{depth.shape[0]}, camera is {camera.resolution}")
    row0, col0, free, obstacle = geometric_map(depth, pose, camera, grid, config)
    if config.obstacles_from == "depth":
        window = (row0, col0, row0 + free.shape[0], col0 + free.shape[1])
        obstacle = obstacle | depth_obstacles(depth, pose, camera, grid, config, window)
        free = free & ~obstacle
    hazard = None
    if p_nonnav is not None:
        srow0, scol0, local = semantic_map(depth, p_nonnav, pose, camera, grid, config)
        # The semantic window lies inside the geometric one (semantic_range <= max_range).
        hazard = np.full(free.shape, np.nan, dtype=np.float32)
        r, c = srow0 - row0, scol0 - col0
        hazard[r : r + local.shape[0], c : c + local.shape[1]] = local
    return EgoMap(row0, col0, free, obstacle, hazard)


def disk(radius_cells: float) -> np.ndarray:
    """A uint8 disk kernel of the given radius [cells] (at least 1x1)."""
    r = max(int(math.floor(radius_cells)), 0)
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    return (xx * xx + yy * yy <= radius_cells * radius_cells + 1e-9).astype(np.uint8)


def fuse_cost(
    occupancy: np.ndarray,
    occupancy_known: np.ndarray,
    hazard: np.ndarray | None,
    hazard_known: np.ndarray | None,
    config: MapConfig,
) -> np.ndarray:
    """The fusion F(M^S, M^G): a float32 cost per cell, ``inf`` for scanline obstacles.

    Observed cells cost ``1 + hazard_cost * ((P - t) / (1 - t)) ** hazard_power`` above ``t =
    hazard_threshold`` and 1 below it (P spread over
    ``hazard_margin`` by a maximum filter, so a path keeps the body off the
    hazard, not only its centre); unobserved cells cost ``unknown_cost`` (or the
    spread hazard cost, whichever is higher).
    """
    cost = np.full(occupancy.shape, config.unknown_cost, dtype=np.float32)
    cost[occupancy_known] = 1.0
    rows = np.flatnonzero(hazard_known.any(axis=1)) if hazard_known is not None else np.zeros(0)
    if hazard is not None and rows.size:
        cols = np.flatnonzero(hazard_known.any(axis=0))
        margin = config.hazard_margin / config.cell_size
        # Hazard cost exists only around semantically observed cells: work on their bounding box.
        pad = int(np.ceil(margin)) + 1
        win = (
            slice(max(rows[0] - pad, 0), min(rows[-1] + pad + 1, cost.shape[0])),
            slice(max(cols[0] - pad, 0), min(cols[-1] + pad + 1, cost.shape[1])),
        )
        p = np.where(hazard_known[win], hazard[win], 0.0).astype(np.float32)
        if margin >= 1:
            p = cv2.dilate(p, disk(margin))
        t = config.hazard_threshold
        excess = np.clip((p - t) / (1.0 - t), 0.0, 1.0)
        np.maximum(cost[win], 1.0 + config.hazard_cost * excess**config.hazard_power, out=cost[win])
    cost[occupancy_known & (occupancy >= config.obstacle_threshold)] = np.inf
    return cost


class GlobalMap:
    """The allocentric map G, centred on the start, updated every step at the estimated pose.

    Per cell it keeps two running averages (exponential, weight ``update_rate`` on
    the newest observation; the first observation sets the value): the scanline
    occupancy (0 free .. 1 obstacle) and the semantic P(non-navigable). Averaging
    steadies the map against depth and odometry noise and lets a place a monster
    has left become free again. It also carries the event layers of
    :mod:`~l2m.pipeline.nav.layers`: where the body bumped into something, where
    it was hurt, and where something that moves was seen.

    The grid starts ``size_cells`` wide and grows by chunks of at least
    ``grow_cells`` on any side the current view would leave, so every map is
    covered from any start without knowing its size. A cell keeps its world
    position when the grid grows; ``grid`` (origin and shape) changes, so hold
    positions in metres across steps, not cell indices.
    """

    # Every per-cell array and its value where nothing was observed yet.
    LAYERS = {
        "occupancy": np.float32(0.0),
        "known": False,  # seen by the scanline at least once
        "hazard": np.float32(0.0),
        "hazard_known": False,  # seen by the semantic map at least once
        "hit_n": np.float32(0.0),  # scan points registered here by the scan matcher (never carved free) ...
        "hit_x": np.float32(0.0),  # ... and the sums of their x and y [m]: the mean point is the surface, finer than a cell
        "hit_y": np.float32(0.0),
        "bumped": False,  # the body was stopped here by something the sensors did not show: lethal
        "hurt_step": np.float32(-1e9),  # the last step damage was taken here
        "moving_step": np.float32(-1e9),  # the last step something that moves was seen here
        "obstacle_step": np.float32(-1e9),  # the last step the scanline saw an obstacle here
        "visited": False,  # the body's trail, marked by whoever tracks it (the RL policy's input)
    }

    def __init__(self, config: MapConfig, centre: tuple[float, float]) -> None:
        self.config = config
        self.grid = GridGeometry.centred(centre, config)
        for name, fill in self.LAYERS.items():
            setattr(self, name, np.full(self.grid.shape, fill, dtype=np.asarray(fill).dtype))
        self.step = 0  # integrations so far: the clock of the decaying layers [steps]
        self._cost: np.ndarray | None = None

    def cover(self, xy: tuple[float, float], radius: float) -> None:
        """Grow the grid (by whole chunks) until the cells within ``radius`` [m] of ``xy`` [m] lie inside it."""
        r, c = self.grid.to_cell(np.asarray(xy))
        half = int(math.ceil(radius / self.grid.cell_size)) + 1
        rows, cols = self.grid.shape
        chunk = self.config.grow_cells

        def grow(short: int) -> int:
            return 0 if short <= 0 else int(math.ceil(short / chunk)) * chunk

        top, left = grow(half - r), grow(half - c)
        bottom, right = grow(r + half + 1 - rows), grow(c + half + 1 - cols)
        if not (top or left or bottom or right):
            return
        for name, fill in self.LAYERS.items():
            old = getattr(self, name)
            new = np.full((rows + top + bottom, cols + left + right), fill, dtype=old.dtype)
            new[top : top + rows, left : left + cols] = old
            setattr(self, name, new)
        x0, y0 = self.grid.origin
        size = self.grid.cell_size
        self.grid = GridGeometry((x0 - left * size, y0 - top * size), size, (rows + top + bottom, cols + left + right))
        self._cost = None

    def update(self, ego: EgoMap) -> None:
        """Blend one step's egocentric maps into G."""
        win = ego.window
        mark_moving(self, ego)
        rate = self.config.update_rate
        _blend(self.occupancy[win], self.known[win], ego.obstacle.astype(np.float32), ego.free | ego.obstacle, rate)
        if ego.hazard is not None:
            _blend(self.hazard[win], self.hazard_known[win], ego.hazard, ~np.isnan(ego.hazard), rate)
        self.obstacle_step[win][ego.obstacle] = self.step
        self.step += 1
        self._cost = None
        if self.step % FORGET_EVERY == 0:
            forget_moving(self)

    def integrate(
        self,
        depth: np.ndarray,
        pose: tuple[float, float, float],
        camera: PinholeCamera,
        p_nonnav: np.ndarray | None = None,
    ) -> EgoMap:
        """Build this frame's egocentric maps at ``pose`` (the estimated one), blend them in, return them."""
        self.cover(pose[:2], self.config.max_range)
        ego = egocentric_maps(depth, pose, camera, self.grid, self.config, p_nonnav)
        self.update(ego)
        return ego

    def add_hits(self, xy: np.ndarray, max_hits: int = 2**31) -> None:
        """Register scan hits (N, 2) world xy [m] in the cells they fall in (the scan matcher's reference);
        a cell that holds ``max_hits`` already keeps its mean (the reference does not follow a drifting pose)."""
        cells = self.grid.to_cell(xy)
        inside = self.grid.contains(cells)
        inside[inside] &= self.hit_n[cells[inside, 0], cells[inside, 1]] < max_hits
        r, c = cells[inside, 0], cells[inside, 1]
        np.add.at(self.hit_n, (r, c), 1.0)
        np.add.at(self.hit_x, (r, c), xy[inside, 0])
        np.add.at(self.hit_y, (r, c), xy[inside, 1])

    def obstacles(self) -> np.ndarray:
        """(rows, cols) bool: cells whose averaged scanline occupancy makes them obstacles."""
        return self.known & (self.occupancy >= self.config.obstacle_threshold)

    def free(self) -> np.ndarray:
        """(rows, cols) bool: cells the scanline has seen and that are not obstacles."""
        return self.known & (self.occupancy < self.config.obstacle_threshold)

    def changed(self) -> None:
        """Drop the cached cost map (after a layer was marked outside :meth:`update`)."""
        self._cost = None

    def cost_map(self) -> np.ndarray:
        """The fused float32 cost map (``inf`` = obstacle) with the event layers, not inflated; cached until the next update."""
        if self._cost is None:
            cost = fuse_cost(self.occupancy, self.known, self.hazard, self.hazard_known, self.config)
            self._cost = add_layers(cost, self, (slice(None), slice(None)))
        return self._cost

    def cost_window(self, row0: int, col0: int, row1: int, col1: int) -> np.ndarray:
        """The same cost as :meth:`cost_map` on cells [row0:row1, col0:col1] (clipped to the grid), computed on
        that window alone: what a check along the next metres of a path needs every step, at a fraction of the map."""
        if self._cost is not None:
            return self._cost[max(row0, 0) : row1, max(col0, 0) : col1]
        layers = self.config.layers
        pad = int(math.ceil(max(self.config.hazard_margin, layers.moving_margin) / self.grid.cell_size)) + 2
        rows, cols = self.grid.shape
        r0, c0, r1, c1 = max(row0 - pad, 0), max(col0 - pad, 0), min(row1 + pad, rows), min(col1 + pad, cols)
        win = (slice(r0, r1), slice(c0, c1))
        cost = fuse_cost(self.occupancy[win], self.known[win], self.hazard[win], self.hazard_known[win], self.config)
        cost = add_layers(cost, self, win)
        return cost[max(row0, 0) - r0 : min(row1, rows) - r0, max(col0, 0) - c0 : min(col1, cols) - c0]

    def explored_area(self) -> float:
        """Area the scanline has observed [m²]."""
        return float(np.count_nonzero(self.known)) * self.config.cell_size**2  # count_nonzero: ~8x a bool sum


def _blend(avg: np.ndarray, known: np.ndarray, value: np.ndarray, observed: np.ndarray, rate: float) -> None:
    """In place on views: running average of ``value`` where ``observed``; first sightings set the value."""
    update = observed & known
    avg[update] += rate * (value[update] - avg[update])
    first = observed & ~known
    avg[first] = value[first]
    known |= observed
