"""Self-supervised navigability labels by back-projection (DESIGN.md §5; Qi et al. 2020, §3.1, appendix A.1.3).

A walk leaves behind a few labelled points on the floor, in the odometry frame
(the agent's estimated poses; it never sees the true ones):

- every pose it traversed without damage is a *navigable* point of radius
  ``navigable_radius`` (about the body's footprint);
- a step that cost health is a *non-navigable* point at the pose where it was
  taken, with a radius that grows with the damage (lava's 20 a step paints a
  far larger disc than a monster's 4);
- a bump (a ``forward`` that barely moved) is a non-navigable point just ahead
  of the agent, along its heading.

Every pixel of every frame of the walk is lifted to 3D with the one camera model
(:mod:`l2m.sim.camera`), its depth and the frame's estimated pose. It is
*non-navigable* if it lies inside a non-navigable disc at any height below
``body_height`` (a vertical cylinder: walls, barrels, monsters and hazard floor
alike), *navigable* if it is on the floor (``|z| <= floor_tolerance``) inside a
navigable disc, else unknown. Where a floor pixel is claimed by both, the
nearer evidence decides (``nearest_decides``): it stays navigable only if a
traversed pose is strictly nearer to it than the damage or bump point that
covers it, so a large damage disc spreads over the hazard ahead and beside the
agent but not back over the floor its body has just crossed safely; on a tie
non-navigable wins. Occlusion needs no test of its own: depth is the visible
surface. Each labelled pixel is weighted by the inverse floor-plane distance to
the closest point of its class that covers it, ``1 / max(d, min_weight_distance)``
[1/m] (the paper's appendix A.1.3).

The functions here are pure: arrays in, arrays out. They take only what the
agent has (depth, intrinsics, estimated poses, damage and bump feedback).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np

from l2m.sim.camera import PinholeCamera, camera_to_world

UNKNOWN, NAVIGABLE, NON_NAVIGABLE = 0, 1, 2
LABEL_NAMES: dict[int, str] = {UNKNOWN: "unknown", NAVIGABLE: "navigable", NON_NAVIGABLE: "non-navigable"}

CELL = 0.25  # m, side of the bucket grid that lists the points a pixel is tested against
FINE = 0.05  # m, side of the raster that marks where any disc can reach (CELL / FINE is whole)
FRAMES_PER_CHUNK = 16  # frames lifted at once: bounds the working memory of long walks


@dataclass(frozen=True)
class LabelConfig:
    """How walk outcomes become pixel labels. Recorded in every shard's metadata."""

    navigable_radius: float = 0.25  # m, disc around each traversed pose: about the body's footprint
    floor_tolerance: float = 0.05  # m, |z| at most this counts as floor (2% depth noise moves z by ~1 cm)
    body_height: float = 1.0  # m, non-navigable cylinders reach up to this height
    damage_radius_per_hp: float = 0.03  # m of non-navigable radius per health point lost in one step
    max_damage_radius: float = 1.0  # m, cap on the damage radius
    bump_distance: float = 0.4  # m, a bump's point lies this far ahead of the agent's centre
    bump_radius: float = 0.2  # m, radius of a bump's disc
    min_weight_distance: float = 0.1  # m, weight = 1 / max(distance, this), so at most 10 / m
    merge_distance: float = 0.03  # m, points of one kind and radius closer than this count once (a stuck agent jitters)
    # A floor pixel inside discs of both kinds: True, non-navigable unless a traversed
    # pose is strictly nearer than the covering damage/bump point; False, non-navigable always.
    nearest_decides: bool = True

    def __post_init__(self) -> None:
        problems = [
            f"{f.name} must be > 0, got {getattr(self, f.name)}"
            for f in fields(self)
            if f.type == "float" and not getattr(self, f.name) > 0
        ]
        if self.floor_tolerance >= self.body_height:
            problems.append(f"floor_tolerance ({self.floor_tolerance}) must be below body_height ({self.body_height})")
        if problems:
            raise ValueError("invalid LabelConfig: " + "; ".join(problems))

    def damage_radius(self, damage: float) -> float:
        """Radius [m] of the non-navigable disc for one step that cost ``damage`` health."""
        return min(self.max_damage_radius, self.damage_radius_per_hp * float(damage))

    def to_dict(self) -> dict[str, float | bool]:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, float | bool]) -> "LabelConfig":
        types = {f.name: f.type for f in fields(cls)}
        unknown = sorted(set(values) - set(types))
        if unknown:
            raise ValueError(f"unknown LabelConfig fields: {', '.join(unknown)}")
        return cls(**{k: bool(v) if types[k] == "bool" else float(v) for k, v in values.items()})


@dataclass(frozen=True)
class LabelPoints:
    """The labelled discs of one walk, in the odometry frame.

    xy: (P, 2) float64 centres [m]
    radius: (P,) float64 [m]
    navigable: (P,) bool, True for navigable discs, False for non-navigable ones
    """

    xy: np.ndarray
    radius: np.ndarray
    navigable: np.ndarray

    def __len__(self) -> int:
        return len(self.radius)

    @property
    def num_navigable(self) -> int:
        return int(self.navigable.sum())

    @property
    def num_non_navigable(self) -> int:
        return int((~self.navigable).sum())


def walk_points(poses: np.ndarray, damage: np.ndarray, bump: np.ndarray, config: LabelConfig) -> LabelPoints:
    """The labelled discs of a walk.

    poses: (F, 3) estimated pose (x, y, theta) of each frame [m, m, rad]
    damage: (F,) health lost by the action that led to each frame (0 for the first)
    bump: (F,) bool, the action that led to each frame was a forward that barely moved
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    damage = np.asarray(damage, dtype=np.float64).reshape(-1)
    bump = np.asarray(bump, dtype=bool).reshape(-1)
    if not len(poses) == len(damage) == len(bump):
        raise ValueError(f"poses, damage and bump disagree in length: {len(poses)}, {len(damage)}, {len(bump)}")
    hurt = damage > 0
    th = poses[bump, 2]
    groups = [(poses[~hurt, :2], config.navigable_radius, True)]
    for r in sorted({config.damage_radius(d) for d in damage[hurt]}):
        same = hurt & (np.array([config.damage_radius(d) for d in damage]) == r)
        groups.append((poses[same, :2], r, False))
    groups.append((poses[bump, :2] + config.bump_distance * np.stack([np.cos(th), np.sin(th)], axis=-1), config.bump_radius, False))
    xy, radius, navigable = [], [], []
    for centres, r, nav in groups:
        kept = _thin(centres, config.merge_distance)
        xy.append(kept)
        radius.append(np.full(len(kept), r))
        navigable.append(np.full(len(kept), nav))
    return LabelPoints(xy=np.concatenate(xy).reshape(-1, 2), radius=np.concatenate(radius), navigable=np.concatenate(navigable))


def _thin(xy: np.ndarray, distance: float) -> np.ndarray:
    """The points of ``xy`` (in order) that lie at least ``distance`` from every point kept before them."""
    kept: list[np.ndarray] = []
    for p in xy.reshape(-1, 2):
        if not kept or np.min(np.hypot(*(np.asarray(kept) - p).T)) >= distance:
            kept.append(p)
    return np.asarray(kept, dtype=np.float64).reshape(-1, 2)


class _DiscGrid:
    """Where the discs can reach, at two resolutions, relative to one corner ``origin``.

    - A fine raster (``FINE``) marks every cell that any disc can touch: most
      pixels of a frame are dismissed by one lookup.
    - A bucket grid (``CELL``) lists, per cell, the centres of the points whose
      reach square overlaps it, so a pixel is tested exactly against a few.
      Three tables: non-navigable points (reach = radius), navigable points
      (reach = navigable radius), and navigable points again with the reach of
      the largest non-navigable disc, for the few floor pixels inside a
      non-navigable disc that must find every traversed pose nearer than that
      disc's centre (``nearest_decides``).

    Exact (the raster is conservative), and KD-free. Padding slots hold a centre
    infinitely far away.
    """

    def __init__(self, points: LabelPoints, nav_radius: float) -> None:
        wide = float(points.radius.max())  # reach of a navigable point seen from inside a non-navigable disc
        reach = np.where(points.navigable, wide, points.radius)
        lo = (points.xy - reach[:, None]).min(axis=0) - CELL
        hi = (points.xy + reach[:, None]).max(axis=0) + CELL
        self.origin = lo  # (2,) float64 world xy of the grids' corner
        self.nx, self.ny = np.ceil((hi - lo) / CELL).astype(int).tolist()
        self.ratio = round(CELL / FINE)
        self.fine_nx, self.fine_ny = self.nx * self.ratio, self.ny * self.ratio
        rel = points.xy - lo

        # Fine raster: a cell is marked if its centre lies within radius + half a diagonal of a disc's centre.
        self.fine = np.zeros(self.fine_ny * self.fine_nx, dtype=bool)
        cells, pid = _cells_under(rel, points.radius, FINE, self.fine_nx)
        centre = (np.stack([cells % self.fine_nx, cells // self.fine_nx], axis=-1) + 0.5) * FINE
        gap2 = ((centre - rel[pid]) ** 2).sum(axis=-1)
        self.fine[cells[gap2 <= (points.radius[pid] + FINE * np.sqrt(0.5)) ** 2]] = True

        nav = points.navigable
        n_nav = int(nav.sum())
        self.nav_x, self.nav_y = self._table(rel[nav], np.full(n_nav, nav_radius))  # (Kn, cells) float32 centres
        self.wide_x, self.wide_y = self._table(rel[nav], np.full(n_nav, wide))  # (Kw, cells)
        self.non_x, self.non_y = self._table(rel[~nav], reach[~nav])  # (Kh, cells)
        self.non_r2 = self._table(rel[~nav], reach[~nav], values=points.radius[~nav] ** 2)[0]

    def _table(self, rel: np.ndarray, reach: np.ndarray, values: np.ndarray | None = None):
        """Per bucket cell, the x and y (or ``values``) of the points whose reach square overlaps it.

        Tables are (K, cells): numpy reduces across a short trailing axis ~50x
        slower than across a leading one.
        """
        n_cells = self.nx * self.ny
        cells, pid = _cells_under(rel, reach, CELL, self.nx)
        order = np.lexsort((pid, cells))
        cells, pid = cells[order], pid[order]
        first = np.searchsorted(cells, cells)  # index of each cell's first entry
        rank = np.arange(len(cells)) - first
        k = int(rank.max()) + 1 if len(cells) else 1
        cols = [rel[:, 0], rel[:, 1]] if values is None else [values]
        fill = np.inf if values is None else -1.0
        tables = []
        for col in cols:
            t = np.full((k, n_cells), fill, dtype=np.float32)
            t[rank, cells] = col[pid]
            tables.append(t)
        return tables


def _cells_under(rel: np.ndarray, reach: np.ndarray, size: float, nx: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat indices of the cells (side ``size``, ``nx`` per row) under each point's reach square, and whose point."""
    c0 = np.floor((rel - reach[:, None]) / size).astype(np.int64)
    c1 = np.floor((rel + reach[:, None]) / size).astype(np.int64)
    span = c1 - c0 + 1  # (P, 2) cells per axis
    counts = span[:, 0] * span[:, 1]
    pid = np.repeat(np.arange(len(rel)), counts)
    local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    cx = c0[pid, 0] + local % span[pid, 0]
    cy = c0[pid, 1] + local // span[pid, 0]
    return cy * nx + cx, pid


def unit_rays(camera: PinholeCamera) -> np.ndarray:
    """(H, W, 3) camera-frame points of every pixel centre at a horizontal range of 1 m."""
    return camera.lift_image(np.ones((camera.height, camera.width)))


def label_frames(
    depth: np.ndarray, poses: np.ndarray, camera: PinholeCamera, points: LabelPoints, config: LabelConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Back-project a walk's discs into its frames.

    depth: (F, H, W) horizontal range [m]; 0 or non-finite = no reading (unknown)
    poses: (F, 3) estimated pose of each frame
    Returns labels (F, H, W) uint8 (0 unknown, 1 navigable, 2 non-navigable) and
    weights (F, H, W) float32 [1/m], 0 where unknown.
    """
    depth = np.asarray(depth)
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    n, h, w = depth.shape
    if (h, w) != (camera.height, camera.width):
        raise ValueError(f"depth images are {w}x{h}, camera is {camera.resolution}")
    if len(poses) != n:
        raise ValueError(f"{n} depth images but {len(poses)} poses")
    if points.num_navigable and not np.all(points.radius[points.navigable] == config.navigable_radius):
        raise ValueError("navigable points must all have config.navigable_radius")
    labels = np.zeros((n, h, w), dtype=np.uint8)
    weights = np.zeros((n, h, w), dtype=np.float32)
    if len(points) == 0 or n == 0:
        return labels, weights
    grid = _DiscGrid(points, config.navigable_radius)
    rays = unit_rays(camera)
    drop = rays[..., 1].astype(np.float32)  # (H, W) metres below the camera per metre of range
    # Floor-plane direction of every column at heading 0; a frame's heading rotates it.
    base = camera_to_world(rays[0], (0.0, 0.0, 0.0), 0.0)[:, :2]  # (W, 2)
    for start in range(0, n, FRAMES_PER_CHUNK):
        stop = min(n, start + FRAMES_PER_CHUNK)
        _label_chunk(depth[start:stop], poses[start:stop], camera, base, drop, grid, config, labels[start:stop], weights[start:stop])
    return labels, weights


def _label_chunk(depth, poses, camera, base, drop, grid, config, labels_out, weights_out) -> None:
    """Label frames ``depth`` (F, H, W) in place into ``labels_out`` / ``weights_out``.

    ``lift`` is linear in depth and ``camera_to_world`` is a rigid motion, so a
    pixel's world point is the camera position plus depth times its unit ray.
    The horizontal part of a ray depends only on the column and the heading, the
    vertical part only on the pixel: (F, W) directions and one (H, W) drop
    describe every ray of the chunk.
    """
    d = depth.astype(np.float32, copy=False)
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]  # (F, 1)
    dir_x = (c * base[None, :, 0] - s * base[None, :, 1]).astype(np.float32)[:, None, :]  # (F, 1, W)
    dir_y = (s * base[None, :, 0] + c * base[None, :, 1]).astype(np.float32)[:, None, :]
    cam_xy = (poses[:, :2] - grid.origin).astype(np.float32)  # (F, 2) camera position, grid-relative
    with np.errstate(invalid="ignore"):  # inf depth times a zero ray component: NaN, dropped below
        x = cam_xy[:, 0, None, None] + d * dir_x  # (F, H, W) grid-relative world x [m]
        y = cam_xy[:, 1, None, None] + d * dir_y
        z = camera.mount_height - d * drop[None]  # (F, H, W) height above the floor [m]
        fx = x * np.float32(1.0 / FINE)
        fy = y * np.float32(1.0 / FINE)
        # NaN fails every comparison, so missing readings drop out here.
        cand = (d > 0) & (z < config.body_height) & (fx >= 0) & (fy >= 0) & (fx < grid.fine_nx) & (fy < grid.fine_ny)
    idx = np.flatnonzero(cand)
    ix = fx.reshape(-1)[idx].astype(np.int32)
    iy = fy.reshape(-1)[idx].astype(np.int32)
    near = grid.fine[iy * grid.fine_nx + ix]
    idx, ix, iy = idx[near], ix[near], iy[near]
    if len(idx) == 0:
        return
    cell = (iy // grid.ratio) * grid.nx + ix // grid.ratio
    px = x.reshape(-1)[idx]  # (N,)
    py = y.reshape(-1)[idx]
    floor = np.abs(z.reshape(-1)[idx]) <= config.floor_tolerance  # (N,)

    # Exact wherever a traversed pose lies within the navigable radius, else larger.
    # np.take keeps (K, N) C-ordered; fancy indexing on axis 1 would not, and the reductions would crawl.
    d2_pose = _min_d2(px, py, np.take(grid.nav_x, cell, axis=1), np.take(grid.nav_y, cell, axis=1))  # (N,)
    hx, hy, hr2 = (np.take(t, cell, axis=1) for t in (grid.non_x, grid.non_y, grid.non_r2))  # (Kh, N)
    d2 = (px - hx) ** 2 + (py - hy) ** 2
    d2_non = np.where(d2 <= hr2, d2, np.inf).min(axis=0)  # (N,) nearest covering hazard point
    is_non = np.isfinite(d2_non)
    if config.nearest_decides:
        contested = np.flatnonzero(is_non & floor)
        if len(contested):
            c = cell[contested]
            wx, wy = np.take(grid.wide_x, c, axis=1), np.take(grid.wide_y, c, axis=1)
            d2_near = _min_d2(px[contested], py[contested], wx, wy)  # nearest traversed pose
            is_non[contested] = d2_non[contested] <= d2_near
    is_nav = floor & (d2_pose <= np.float32(config.navigable_radius**2)) & ~is_non

    labels = labels_out.reshape(-1)
    weights = weights_out.reshape(-1)
    dmin2 = np.float32(config.min_weight_distance**2)
    labels[idx[is_non]] = NON_NAVIGABLE
    weights[idx[is_non]] = 1.0 / np.sqrt(np.maximum(d2_non[is_non], dmin2))
    labels[idx[is_nav]] = NAVIGABLE
    weights[idx[is_nav]] = 1.0 / np.sqrt(np.maximum(d2_pose[is_nav], dmin2))


def _min_d2(px: np.ndarray, py: np.ndarray, cx: np.ndarray, cy: np.ndarray) -> np.ndarray:
    """(N,) smallest squared distance from pixels (N,) to candidate centres (K, N)."""
    dx = px - cx
    dx *= dx
    dy = py - cy
    dy *= dy
    dx += dy
    return dx.min(axis=0)


def label_walk(
    depth: np.ndarray,
    poses: np.ndarray,
    damage: np.ndarray,
    bump: np.ndarray,
    camera: PinholeCamera,
    config: LabelConfig,
) -> tuple[np.ndarray, np.ndarray, LabelPoints]:
    """Labels and weights for every frame of one walk (see :func:`walk_points`, :func:`label_frames`)."""
    points = walk_points(poses, damage, bump, config)
    labels, weights = label_frames(depth, poses, camera, points, config)
    return labels, weights, points
