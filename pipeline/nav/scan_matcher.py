"""Correlative scan matching (Olson 2009): correct the pose estimate against the global map every step.

Dead reckoning drifts (2 % noise on every step's distance and rotation is about
1 m after a 30 m path with 150 turns), and a drifted agent believes it has
arrived where it has not. Each step, before the frame is added to the map, the
centre depth scanline's hits are correlated with a likelihood field of the
surfaces registered so far (Gaussian in the distance to the nearest one, the
"lookup table" of Olson's correlative matcher, as in Hector SLAM and
Cartographer's local matcher) over a window of poses around the odometry
prediction:

1. coarse: every ``coarse_xy`` x ``coarse_theta_deg`` pose in the window;
2. fine: around the best coarse pose, every ``fine_xy`` x ``fine_theta_deg``.

The score of a pose is the mean likelihood of its scan points, less a weak
Gaussian prior on the distance from the prediction that breaks ties along
featureless walls. The estimate moves only when the scan overlaps the map well
enough (``min_score``) and enough points are in range (``min_points``), and then
by the match's correction weighed against the estimate's variance (a diagonal
Kalman update: the variance grows with every odometry step, :meth:`ScanMatcher.predict`,
and shrinks with every match; odometry is precise over a step and drifts over
many, the match is unbiased but noisy); otherwise odometry stands. After the correction the agent registers the scan's
hits at the corrected pose (:meth:`ScanMatcher.register`): the surface points
are kept per cell as a mean, so the reference is finer than the grid. Only hits that land, at the prediction,
within the search window plus ``gate_cells`` of a registered surface are matched: a wall seen for the first time has no counterpart
yet, and would pull the scan along itself toward the part already mapped. (Gating on cells the occupancy map
has *observed* was not enough: the scanline observes up to 10 m, the reference holds hits up to 6 m, and with
exact odometry and depth the far ends of oblique walls turned the estimate by ~0.05 degrees a step, 0.35 m off
after the 30 m hall of the tests.) Points on monsters simply score low: the field is bounded, so outliers
cannot drag the pose.

What it does not do: with the sim's 2 % odometry noise the estimate still drifts as much as dead reckoning
(0.1-0.9 m after that hall). Each new stretch of wall is registered at the pose of the moment, so the
reference inherits the estimate's error; the error random-walks at the rate new surfaces are registered,
and the scan's heading error at registration (a few tenths of a degree with 2 % depth noise) is no
smaller than the odometry's over the same stretch. Matched against a reference registered at the true poses
(a diagnostic only), the same matcher holds the pose within 0.06 m. Closing that gap needs loop closure
or a better sensor, not a finer search; so ``AgentConfig.scan_matching`` stays off by default.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from l2m.errors import ConfigError
from l2m.sim.camera import PinholeCamera, camera_to_world

from .mapping import GlobalMap, centre_rows

Pose = tuple[float, float, float]  # x, y [m], theta [rad]


@dataclass(frozen=True)
class ScanMatcherConfig:
    """Search window, resolution and acceptance of the matcher."""

    # One step's odometry error is small (2 % of a 0.25 m forward, of a 15 degree turn): a small window
    # corrects drift as it accrues and cannot jump to a wrong match far away.
    search_xy: float = 0.0625  # half-width of the translation window around the prediction [m]
    search_theta_deg: float = 1.0  # half-width of the rotation window [deg]
    coarse_xy: float = 0.03125  # translation step of the coarse search [m]
    coarse_theta_deg: float = 0.25  # rotation step of the coarse search [deg]
    fine_xy: float = 0.015625  # translation step of the fine search, over +- one coarse step [m]
    fine_theta_deg: float = 0.125  # rotation step of the fine search [deg]
    sigma: float = 0.08  # width of the likelihood around each registered surface point [m] (depth noise at 4 m)
    max_range: float = 6.0  # scan hits farther than this are not matched [m] (depth noise grows with range)
    scan_rows: int = 9  # each column's range is the median of the centre row and the rows above it, this many
    min_points: int = 12  # fewer hits in range: keep the odometry prediction
    min_score: float = 0.35  # the best pose's mean likelihood must reach this to be believed
    gate_cells: float = 1.0  # only hits within search_xy plus this of a registered surface at the prediction are matched [cells]
    # The estimate and the match are fused by their variances (a Kalman update, diagonal): the estimate's
    # variance grows with the odometry's noise per step, the match's is fixed.
    odometry_noise: float = 0.02  # std of the odometry's error per metre moved and per radian turned (its datasheet)
    match_xy: float = 0.05  # std of one match's translation [m]
    match_theta_deg: float = 0.5  # std of one match's rotation [deg]
    prior_xy: float = 0.2  # std of the prior on the translation correction [m]
    prior_theta_deg: float = 2.0  # std of the prior on the rotation correction [deg]
    prior_weight: float = 0.02  # weight of the prior against the mean likelihood (in [0, 1])

    def __post_init__(self) -> None:
        steps = (self.coarse_xy, self.coarse_theta_deg, self.fine_xy, self.fine_theta_deg, self.sigma, self.prior_xy, self.prior_theta_deg)
        if min(steps) <= 0 or self.search_xy < 0 or self.search_theta_deg < 0 or self.max_range <= 0:
            raise ConfigError("invalid ScanMatcherConfig: steps, sigma, priors and max_range must be > 0, windows >= 0")
        if min(self.odometry_noise, self.match_xy, self.match_theta_deg) <= 0:
            raise ConfigError("invalid ScanMatcherConfig: odometry_noise, match_xy and match_theta_deg must be > 0")
        if self.gate_cells <= 0:
            raise ConfigError("invalid ScanMatcherConfig: gate_cells must be > 0")
        if self.scan_rows < 1 or self.min_points < 3 or not 0 <= self.min_score <= 1 or self.prior_weight < 0:
            raise ConfigError("invalid ScanMatcherConfig: min_points >= 3, min_score in [0, 1], prior_weight >= 0")


def scan_points(depth: np.ndarray, camera: PinholeCamera, max_range: float, rows: int = 1) -> np.ndarray:
    """(N, 2) the scan's hits closer than ``max_range``, in the body frame (x forward, y left) [m].

    Each column's horizontal range is the median over the centre row(s) and the
    ``rows - 1`` rows above them: above the axis only tall things (walls,
    pillars, monsters) are seen, at the same horizontal range in every row, so
    the median cuts the depth noise without mixing in low obstacles or floor.
    """
    top = max(centre_rows(camera)[0] - (rows - 1), 0)
    band = np.nan_to_num(depth[top : centre_rows(camera)[-1] + 1].astype(np.float64), nan=0.0, posinf=0.0)
    # The median of each column's valid readings (np.nanmedian, 10x faster): misses sort last.
    valid = band > 0
    ranked = np.sort(np.where(valid, band, np.inf), axis=0)
    n = valid.sum(axis=0)
    cols = np.arange(band.shape[1])
    scan = np.where(n > 0, 0.5 * (ranked[np.maximum(n - 1, 0) // 2, cols] + ranked[n // 2, cols]), 0.0)
    u = np.arange(camera.width) + 0.5
    hit = (scan > 0) & (scan < max_range)
    points = camera_to_world(camera.lift(u[hit], np.full(int(hit.sum()), camera.cy), scan[hit]), (0.0, 0.0, 0.0), camera.mount_height)
    return points[:, :2]


class ScanMatcher:
    """Matches one scanline against a :class:`GlobalMap`; stateless between steps but for the last result."""

    def __init__(self, config: ScanMatcherConfig = ScanMatcherConfig(), variance: tuple[float, float] = (0.0, 0.0)) -> None:
        self.config = config
        self.variance = variance  # of the estimate: translation (per axis) [m²], rotation [rad²]
        self.last_score: float | None = None  # mean likelihood of the last accepted or rejected match
        self.last_correction: Pose = (0.0, 0.0, 0.0)  # what the last call moved the estimate by [m, m, rad]

    def predict(self, distance: float, rotation: float) -> None:
        """Grow the estimate's variance by one odometry step: ``distance`` [m] moved, ``rotation`` [rad] turned."""
        var_xy, var_th = self.variance
        k = self.config.odometry_noise
        self.variance = (var_xy + (k * distance) ** 2 + distance**2 * var_th, var_th + (k * rotation) ** 2)

    def scan(self, depth: np.ndarray, camera: PinholeCamera) -> np.ndarray:
        """This frame's scan hits (N, 2) in the body frame [m], as :meth:`correct` and :meth:`register` take them."""
        return scan_points(depth, camera, self.config.max_range, self.config.scan_rows)

    def correct(self, points: np.ndarray, gmap: GlobalMap, prediction: Pose) -> Pose:
        """The corrected pose: the best match of the scan ``points`` (body frame, :meth:`scan`) near ``prediction``
        (the odometry estimate) fused with it by their variances, or ``prediction`` itself when the scan does not
        match the map."""
        cfg = self.config
        self.last_score, self.last_correction = None, (0.0, 0.0, 0.0)
        if len(points) < cfg.min_points:
            return prediction
        seen = _to_world(points, prediction)
        field = _likelihood_field(gmap, _search_box(gmap, seen, float(np.hypot(*points.T).max()), cfg), cfg.sigma)
        if field is None:
            return prediction
        # Only hits near a registered surface carry information: a wall seen for the first time would
        # otherwise pull the scan along itself toward the part already mapped.
        points = points[_near_surface(field, seen, cfg.search_xy / gmap.grid.cell_size + cfg.gate_cells)]
        if len(points) < cfg.min_points:
            return prediction
        coarse = _search(points, field, prediction, (0.0, 0.0, 0.0), cfg.search_xy, cfg.coarse_xy, cfg.search_theta_deg, cfg.coarse_theta_deg, cfg)
        fine = _search(points, field, prediction, coarse[1], cfg.coarse_xy, cfg.fine_xy, cfg.coarse_theta_deg, cfg.fine_theta_deg, cfg)
        score, (dx, dy, dth) = fine
        self.last_score = score
        if score < cfg.min_score:
            return prediction
        # Kalman update: odometry is precise over one step and drifts over many; the match is unbiased but
        # noisy. Weighing them by variance removes drift without feeding the match's noise into the estimate.
        var_xy, var_th = self.variance
        r_xy, r_th = cfg.match_xy**2, math.radians(cfg.match_theta_deg) ** 2
        k_xy, k_th = var_xy / (var_xy + r_xy), var_th / (var_th + r_th)
        self.variance = ((1.0 - k_xy) * var_xy, (1.0 - k_th) * var_th)
        dx, dy, dth = k_xy * dx, k_xy * dy, k_th * dth
        self.last_correction = (dx, dy, dth)
        return (prediction[0] + dx, prediction[1] + dy, math.remainder(prediction[2] + dth, math.tau))

    def register(self, points: np.ndarray, gmap: GlobalMap, pose: Pose) -> None:
        """Add this frame's scan ``points`` (body frame, :meth:`scan`), seen from ``pose`` (the corrected
        estimate), to the map's reference."""
        gmap.add_hits(_to_world(points, pose))


@dataclass(frozen=True)
class _Field:
    """For each cell of a window of the map, the nearest registered surface, packed as float32 (h + 2, w + 2, 5):
    its mean point x, y relative to ``corner`` [m], its unit normal nx, ny, and how far along the surface a
    point may lie before it is past it [m] (0 where the neighbourhood fits no line: the surface is then a
    point). A ring of cells around the window holds a surface far away, so a lookup outside the window clips
    onto the ring and scores 0 without a test. Lookups work in float32 relative to ``corner``, where 3x as
    fast and still exact to 1e-5 m."""

    surface: np.ndarray
    distance: np.ndarray  # (h, w) distance from each cell to the nearest registered cell [cells]
    corner: tuple[float, float]  # world xy [m] of the ring's first cell's corner, the origin of ``surface``
    cell_size: float
    sigma: float

    def local(self, xy: np.ndarray) -> np.ndarray:
        """World points (..., 2) [m] relative to ``corner``, float32."""
        return (np.asarray(xy, dtype=np.float64) - np.asarray(self.corner)).astype(np.float32)


def _search_box(gmap: GlobalMap, seen: np.ndarray, farthest: float, cfg: ScanMatcherConfig) -> tuple[int, int, int, int]:
    """(row0, col0, row1, col1), half-open and clipped to the grid: the cells whose nearest surface a lookup of
    the search can need, given the scan ``seen`` at the prediction (world xy (N, 2) [m]) and its farthest
    point's distance from the agent [m].

    A searched pose moves a point by at most ``reach`` (the translation window plus one coarse step, and the
    rotation window plus one coarse step at the farthest point); a point that passes the gate lies within
    ``gate`` of a surface at the prediction. So the nearest surface of any looked-up point lies within
    ``gate + 2 reach`` of the scan's bounding box; 3 more cells hold the normal's 5 x 5 neighbourhood and the
    distance transform's rounding. The whole circle of ``max_range`` around the agent (the window this
    replaced) is 3-5 times as many cells as the scan's box.
    """
    cell = gmap.grid.cell_size
    theta = math.radians(cfg.search_theta_deg + cfg.coarse_theta_deg)
    reach = cfg.search_xy + cfg.coarse_xy + farthest * math.sin(min(theta, math.pi / 2))
    margin = int(math.ceil((cfg.search_xy + 2.0 * reach) / cell + cfg.gate_cells)) + 3
    (rmin, cmin), (rmax, cmax) = gmap.grid.to_cell(seen.min(axis=0)), gmap.grid.to_cell(seen.max(axis=0))
    rows, cols = gmap.grid.shape
    return (
        int(np.clip(rmin - margin, 0, rows)),
        int(np.clip(cmin - margin, 0, cols)),
        int(np.clip(rmax + margin + 1, 0, rows)),
        int(np.clip(cmax + margin + 1, 0, cols)),
    )


def _likelihood_field(gmap: GlobalMap, box: tuple[int, int, int, int], sigma: float) -> _Field | None:
    """The nearest registered surface of every cell in ``box`` (None with fewer than 3 hit cells there).

    Scan points registered at their matched poses, not the averaged occupancy:
    rays grazing a wall carve free space through the wall cells they cross,
    which would leave the wall full of holes. Each hit cell's surface is its mean
    point and a normal fitted to the mean points of its 5 x 5 neighbourhood
    (point-to-line matching, as PL-ICP: distance to the nearest mean *point*
    would pull a scan along a wall toward the sample spacing).
    """
    r0, c0, r1, c1 = box
    win = (slice(r0, r1), slice(c0, c1))
    count = gmap.hit_n[win]
    hit = count > 0
    if hit.sum() < 3:
        return None
    n = np.maximum(count, 1.0).astype(np.float64)
    # Mean points relative to the ring's corner: the second moments below then lose no digits to the offset.
    size = gmap.grid.cell_size
    corner = (gmap.grid.origin[0] + (c0 - 1) * size, gmap.grid.origin[1] + (r0 - 1) * size)
    mx, my, w = gmap.hit_x[win] / n - corner[0], gmap.hit_y[win] / n - corner[1], hit.astype(np.float64)

    def box_sum(a: np.ndarray) -> np.ndarray:  # neighbourhood sums over 5 x 5 cells
        return cv2.boxFilter(a, -1, (5, 5), normalize=False, borderType=cv2.BORDER_CONSTANT)

    cells = box_sum(w)
    sw = np.maximum(cells, 1.0)
    ex, ey = box_sum(w * mx) / sw, box_sum(w * my) / sw
    cxx, cyy, cxy = box_sum(w * mx * mx) / sw - ex * ex, box_sum(w * my * my) / sw - ey * ey, box_sum(w * mx * my) / sw - ex * ey
    along = 0.5 * np.arctan2(2.0 * cxy, cxx - cyy)  # the direction of largest spread: the surface
    # A line needs 3 cells spread along one direction (the smaller spread under a quarter of the larger).
    # Fewer cells, or a corner or blob, have no direction: the angle of a zero spread is the box filter's
    # running-sum rounding, and it changed with the window's position. Such a surface is its point.
    half, diff = 0.5 * (cxx + cyy), np.hypot(0.5 * (cxx - cyy), cxy)
    line = (cells >= 2.5) & (half - diff < 0.25 * (half + diff))
    distance, labels = cv2.distanceTransformWithLabels((~hit).astype(np.uint8), cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    # Label k (1-based) is the k-th zero pixel in row-major order: each hit cell's surface, then each cell's nearest.
    rows, cols = np.nonzero(hit)
    a = along[rows, cols]
    own = np.stack([mx[rows, cols], my[rows, cols], -np.sin(a), np.cos(a), np.where(line[rows, cols], size, 0.0)], axis=-1)
    surface = np.empty((r1 - r0 + 2, c1 - c0 + 2, 5), dtype=np.float32)
    surface[...] = (_FAR, _FAR, 1.0, 0.0, 0.0)
    surface[1:-1, 1:-1] = own[labels - 1]
    return _Field(surface, distance, corner, size, sigma)


_FAR = 1e6  # [m] the ring's surface point: any lookup there is ~1e6 sigma away from it


def _near_surface(field: _Field, xy: np.ndarray, gate_cells: float) -> np.ndarray:
    """(N,) bool: the world points (N, 2) lie within ``gate_cells`` of a registered surface."""
    cell = np.floor(field.local(xy) / np.float32(field.cell_size)).astype(np.int64) - 1  # (col, row) in the window
    h, w = field.distance.shape
    inside = (cell[:, 1] >= 0) & (cell[:, 1] < h) & (cell[:, 0] >= 0) & (cell[:, 0] < w)
    return inside & (field.distance[np.where(inside, cell[:, 1], 0), np.where(inside, cell[:, 0], 0)] <= gate_cells)


def _lookup(field: _Field, local: np.ndarray) -> np.ndarray:
    """Likelihood exp(-d² / 2 sigma²) of points (..., 2) relative to the field's corner (float32 [m]), d the
    distance to the nearest surface (along its normal, plus how far the point lies past the surface's cell
    along it); 0 outside the window."""
    h, w = field.surface.shape[:2]
    # Cells in the ring-padded window: one gather of the packed surface, no test for the window's edges.
    inv = np.float32(1.0 / field.cell_size)
    col = np.clip((local[..., 0] * inv).astype(np.int64), 0, w - 1)  # truncation is floor for the ring's >= 0 side
    row = np.clip((local[..., 1] * inv).astype(np.int64), 0, h - 1)
    surface = field.surface.reshape(-1, 5)[row * w + col]
    ox, oy = local[..., 0] - surface[..., 0], local[..., 1] - surface[..., 1]
    nx, ny = surface[..., 2], surface[..., 3]
    across = ox * nx + oy * ny
    beyond = np.maximum(np.abs(ox * ny - oy * nx) - surface[..., 4], np.float32(0.0))
    return np.exp((across * across + beyond * beyond) * np.float32(-0.5 / field.sigma**2))


def _to_world(points: np.ndarray, pose: Pose) -> np.ndarray:
    """Body-frame points (N, 2) seen from ``pose``, in world xy (N, 2) [m]."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.stack([pose[0] + c * points[:, 0] - s * points[:, 1], pose[1] + s * points[:, 0] + c * points[:, 1]], axis=1)


def _search(
    points: np.ndarray,
    field: _Field,
    prediction: Pose,
    centre: tuple[float, float, float],
    half_xy: float,
    step_xy: float,
    half_theta_deg: float,
    step_theta_deg: float,
    cfg: ScanMatcherConfig,
) -> tuple[float, tuple[float, float, float]]:
    """The best (score, correction) over a grid of corrections around ``centre`` (a correction to ``prediction``)."""
    n_xy = int(round(half_xy / step_xy))
    n_th = int(round(half_theta_deg / step_theta_deg))
    offsets = np.arange(-n_xy, n_xy + 1) * step_xy
    dx, dy = (v.ravel() for v in np.meshgrid(centre[0] + offsets, centre[1] + offsets, indexing="ij"))  # (K,)
    dth = centre[2] + np.radians(np.arange(-n_th, n_th + 1) * step_theta_deg)  # (T,)
    th = prediction[2] + dth
    c, s = np.cos(th).astype(np.float32)[:, None], np.sin(th).astype(np.float32)[:, None]
    px, py = points[:, 0].astype(np.float32)[None, :], points[:, 1].astype(np.float32)[None, :]
    # Body-frame points rotated by each heading: (T, N, 2); then shifted by each translation: (T, K, N, 2).
    rotated = np.stack([c * px - s * py, s * px + c * py], axis=-1)
    shifts = field.local(np.stack([dx, dy], axis=1) + np.array(prediction[:2]))  # (K, 2)
    local = rotated[:, None, :, :] + shifts[None, :, None, :]
    score = _lookup(field, local).mean(axis=2, dtype=np.float64)  # (T, K)
    prior = 0.5 * ((dx**2 + dy**2)[None, :] / cfg.prior_xy**2 + (np.degrees(dth) ** 2)[:, None] / cfg.prior_theta_deg**2)
    objective = score - cfg.prior_weight * prior
    t, k = np.unravel_index(int(np.argmax(objective)), objective.shape)
    return float(score[t, k]), (float(dx[k]), float(dy[k]), float(dth[t]))
