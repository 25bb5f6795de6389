"""Heading from structure: built walls meet at right angles, so their directions pin the heading.

Dead reckoning's error is mostly heading. A turn's 2 % noise is 0.3 degrees per
15 degree step and it accrues with every turn (a navigation trial turns a few
hundred times), while a forward step's distance noise hardly moves the estimate:
with the heading exact, the sim's odometry drifts about 0.1 m over 40 m. A
heading error of 3 degrees puts a goal 20 m away 1 m off, the commonest failure
of the navigation trials before this layer. Indoor SLAM systems use the same
regularity of built space (the *Manhattan world* of Coughlan & Yuille 1999; the
rectilinear constraint of many floor-plan mappers). Each step:

1. The scanline (each column the median over the centre row and the rows above
   it, as the scan matcher reads it, :func:`~l2m.pipeline.nav.scan_matcher.scan_points`)
   is cut into runs of neighbouring points, and each run is split at the point
   farthest from its chord until every piece is straight (split-and-merge line
   extraction).
2. Every straight segment at least ``min_length`` long gives its direction
   modulo 90 degrees, weighed by its length cubed (its inverse variance). Barrels and monsters are round and
   never straight, so they give none.
3. The structure's direction in the map frame starts as that of the first
   walls seen (the estimate is exact at the start by definition). From then on
   a frame's segments, seen in the estimated frame, differ from it by the
   heading error less the structure's own error; segments more than
   ``gate_deg`` off are not used (a surface that is not at a right angle, or a
   bad fit), and a two-state Kalman filter splits the rest between the two by
   their variances: early frames refine the structure, later ones, once turns
   have added heading variance, correct the heading.

What it assumes: most long straight surfaces are parallel or perpendicular to
each other. Where they are not, the gate rejects them and the heading is dead
reckoning's. It corrects heading only; the small position drift stays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from l2m.errors import ConfigError
from l2m.sim.camera import PinholeCamera

from .scan_matcher import scan_points

QUARTER = math.pi / 2.0


def wrap_quarter(angle: float | np.ndarray) -> float | np.ndarray:
    """An angle [rad] modulo 90 degrees, in [-45, 45) degrees."""
    return (angle + QUARTER / 2.0) % QUARTER - QUARTER / 2.0


@dataclass(frozen=True)
class HeadingConfig:
    """Segment extraction and the filter."""

    max_range: float = 4.0  # scan points farther than this are not used [m] (depth noise is 2 % of the range)
    scan_rows: int = 9  # each column is the median of the centre row and the rows above it, this many
    break_distance: float = 0.3  # neighbouring points farther apart than this start a new run [m]
    split_distance: float = 0.1  # a run is split where a point lies farther than this from its chord [m] (3 sigma at 4 m)
    min_points: int = 6  # a straight segment has at least this many points ...
    min_length: float = 0.5  # ... and is at least this long [m]
    gate_deg: float = 4.0  # segments farther than this from the structure's direction are not used [deg]
    odometry_noise: float = 0.02  # std of the rotation error per radian turned (its datasheet)
    # A line fitted to evenly spaced noisy points has a direction error that falls as L ** -1.5 (measured on
    # the sim's scans: 0.56 degrees over segments longer than 1 m, 1.9 over all): segments weigh L ** 3.
    segment_deg: float = 1.0  # std of the direction of a 1 m segment [deg]

    def __post_init__(self) -> None:
        positive = (self.max_range, self.break_distance, self.split_distance, self.min_length, self.gate_deg,
                    self.odometry_noise, self.segment_deg)
        if min(positive) <= 0 or self.scan_rows < 1 or self.min_points < 3:
            raise ConfigError("invalid HeadingConfig: distances, angles and noises must be > 0, scan_rows >= 1, min_points >= 3")


def segments(points: np.ndarray, config: HeadingConfig) -> tuple[np.ndarray, np.ndarray]:
    """The straight pieces of a scan ((N, 2) points in column order [m]): their directions [rad] and lengths [m]."""
    if len(points) < config.min_points:
        return np.zeros(0), np.zeros(0)
    gaps = np.hypot(*np.diff(points, axis=0).T) > config.break_distance
    bounds = np.concatenate([[0], np.flatnonzero(gaps) + 1, [len(points)]])
    stack = [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]
    angles, lengths = [], []
    while stack:
        a, b = stack.pop()
        if b - a < config.min_points:
            continue
        run = points[a:b]
        chord = run[-1] - run[0]
        length = float(np.hypot(*chord))
        if length < config.min_length:
            continue
        off = np.abs(chord[0] * (run[:, 1] - run[0, 1]) - chord[1] * (run[:, 0] - run[0, 0])) / length
        worst = int(np.argmax(off))
        if off[worst] > config.split_distance:
            stack += [(a, a + worst + 1), (a + worst, b)]  # the corner point ends one piece and starts the next
            continue
        # Total least squares: the principal direction of the points, not of the chord (end points are noisiest).
        centred = run - run.mean(axis=0)
        sxx, syy, sxy = (centred[:, 0] ** 2).sum(), (centred[:, 1] ** 2).sum(), (centred[:, 0] * centred[:, 1]).sum()
        angles.append(0.5 * math.atan2(2.0 * sxy, sxx - syy))
        lengths.append(length)
    return np.asarray(angles), np.asarray(lengths)


class HeadingFilter:
    """Corrects the heading of a pose estimate with the directions of straight walls; one per episode.

    A two-state Kalman filter on the errors of the heading and of the learnt structure direction: a
    segment seen in the estimated frame differs from the structure by (heading error - structure error),
    so each frame informs both, in proportion to their variances. At the start the heading is exact and
    the frames teach the structure; as turns add heading variance, they correct the heading instead.
    """

    def __init__(self, config: HeadingConfig = HeadingConfig()) -> None:
        self.config = config
        self.structure: float | None = None  # the walls' direction in the map frame, modulo 90 degrees [rad]
        self.covariance = np.zeros((2, 2))  # of the (heading, structure) errors [rad²]; the heading is exact at the start

    def predict(self, rotation: float) -> None:
        """Grow the heading variance by one odometry step that turned ``rotation`` [rad]."""
        self.covariance[0, 0] += (self.config.odometry_noise * rotation) ** 2

    def correct(self, depth: np.ndarray, camera: PinholeCamera, pose: tuple[float, float, float]) -> tuple[float, float, float]:
        """``pose`` with its heading corrected by this frame's walls (or ``pose`` itself when they say nothing)."""
        cfg = self.config
        return self.update(*segments(scan_points(depth, camera, cfg.max_range, cfg.scan_rows), cfg), pose)

    def update(self, angles: np.ndarray, lengths: np.ndarray, pose: tuple[float, float, float]) -> tuple[float, float, float]:
        """:meth:`correct` given the frame's straight segments: directions in the body frame [rad], lengths [m]."""
        cfg = self.config
        if angles.size == 0:
            return pose
        directions = angles + pose[2]  # in the map frame, as the estimate sees them
        if self.structure is None:  # the first walls seen: their mean direction (on 4x the angle, so modulo 90)
            votes = np.sum(lengths**3 * np.exp(4j * directions))
            self.structure = math.atan2(votes.imag, votes.real) / 4.0
            # Seen through the estimate, the structure carries the heading's error of the moment, plus the fit's.
            heading = self.covariance[0, 0]
            self.covariance = np.array([[heading, heading], [heading, heading + math.radians(cfg.segment_deg) ** 2 / np.sum(lengths**3)]])
            return pose
        innovation = wrap_quarter(directions - self.structure)  # heading error - structure error, per segment
        used = np.abs(innovation) <= math.radians(cfg.gate_deg)
        if not used.any():
            return pose
        weights = lengths[used] ** 3
        measured = float(np.sum(weights * innovation[used]) / weights.sum())
        noise = math.radians(cfg.segment_deg) ** 2 / weights.sum()  # independent segments: inverse variances add
        h = np.array([1.0, -1.0])
        p = self.covariance
        gain = p @ h / (h @ p @ h + noise)
        self.covariance = p - np.outer(gain, h @ p)
        self.structure = float(self.structure - gain[1] * measured)
        return (pose[0], pose[1], math.remainder(pose[2] - float(gain[0]) * measured, math.tau))
