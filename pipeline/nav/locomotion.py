"""Locomotion: follow a path with the three discrete actions, and get unstuck.

The follower aims at a look-ahead point on the path: it turns toward it while the
heading error exceeds ``turn_tolerance_deg``, and moves forward otherwise. The
tolerance is kept above half a turn step so the agent never swings back and
forth across its target heading. Its progress along the path only moves
forward, and only within ``search_ahead`` of where it was: a path that doubles
back around an obstacle is followed around it, not cut across. After
``stuck_bumps`` bumped forwards in a row it runs a recovery manoeuvre: a turn
and a few forwards, aimed by the caller (the agent picks the cheapest heading
on its cost map) or, without an aim, a random turn of 45–90 degrees.
The follower counts its recoveries so the caller can give up on a goal. Damage
taken while turning in place makes it step forward first, if the way is clear.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from l2m.sim.types import FORWARD, LEFT, RIGHT, Feedback
from l2m.errors import ConfigError


@dataclass(frozen=True)
class LocomotionConfig:
    """Path following and stuck recovery."""

    lookahead: float = 0.5  # aim at the first path point at least this far ahead [m]
    arrive_radius: float = 0.3  # the path is done once its end is this close [m]
    turn_tolerance_deg: float = 10.0  # turn while the heading error exceeds this [deg] (> half of a 15 deg turn)
    stuck_bumps: int = 3  # bumped forwards in a row that start a recovery
    recovery_turns: tuple[int, int] = (3, 6)  # a recovery turns a random number of steps in this range, inclusive
    recovery_forwards: int = 3  # forwards after the recovery turn
    flee_steps: int = 2  # forwards after taking damage while standing still (turning), when the way is clear
    flee_clearance: float = 1.0  # the way ahead is clear when the scanline reads at least this far [m]
    search_ahead: float = 1.0  # the nearest path point is looked for at most this far past the progress [m]

    def __post_init__(self) -> None:
        lo, hi = self.recovery_turns
        if self.lookahead <= 0 or self.arrive_radius <= 0 or self.stuck_bumps < 1 or not 1 <= lo <= hi or self.search_ahead <= 0:
            raise ConfigError("invalid LocomotionConfig: need lookahead, arrive_radius > 0, stuck_bumps >= 1, 1 <= turns")


def wrap_angle(a: float) -> float:
    """An angle [rad] wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class PathFollower:
    """Turns, then moves forward, along a path of world points; recovers when stuck."""

    def __init__(self, config: LocomotionConfig = LocomotionConfig(), seed: int = 0) -> None:
        self.config = config
        self.reset(seed)

    def reset(self, seed: int) -> None:
        self._rng = np.random.default_rng(seed)
        self.path: np.ndarray | None = None  # (N, 2) world xy [m]
        self._progress = 0
        self._bumps = 0
        self._last_action: int | None = None
        self._recovery: deque[int] = deque()
        self.recoveries = 0  # recoveries started since reset

    def set_path(self, path_xy: np.ndarray | None) -> None:
        """Follow ``path_xy`` (N, 2) [m] from its start; ``None`` clears it."""
        self.path = None if path_xy is None or len(path_xy) == 0 else np.asarray(path_xy, dtype=np.float64)
        self._progress = 0

    @property
    def progress(self) -> int:
        """Index of the path point the follower has reached (it never decreases along one path)."""
        return self._progress

    def ahead_indices(self, distance: float) -> np.ndarray:
        """(K,) indices of the path points from the current progress on, up to ``distance`` [m] along the path."""
        if self.path is None:
            return np.zeros(0, dtype=np.int64)
        rest = self.path[self._progress :]
        along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(rest, axis=0).T))])
        return self._progress + np.flatnonzero(along <= distance)

    @property
    def recovering(self) -> bool:
        return bool(self._recovery)

    def done(self, pose: tuple[float, float, float]) -> bool:
        """Whether there is no path left to follow from ``pose``."""
        if self.path is None:
            return True
        return math.hypot(self.path[-1, 0] - pose[0], self.path[-1, 1] - pose[1]) <= self.config.arrive_radius

    def feel(self, feedback: Feedback | None, clearance: float = 0.0, aim: Callable[[], int] | None = None) -> None:
        """Take the feedback of the last action (once per step, before :meth:`act`).

        ``clearance`` [m] is how far the way straight ahead is free (the agent reads
        it off the centre scanline). Repeated bumps start a recovery; damage taken
        while turning in place (a monster at the agent's side or back, lava under
        it) starts a short flight forward if the way is clear: standing still is
        the one response sure to keep hurting. ``aim`` (optional) returns the
        recovery's turn in signed steps (+ left, - right, 0 none) when one starts.
        """
        if feedback is not None and self._last_action == FORWARD:
            self._bumps = self._bumps + 1 if feedback.bump else 0
        hurt_standing = feedback is not None and feedback.damage > 0 and self._last_action in (LEFT, RIGHT)
        self._last_action = None
        if self._recovery:
            return
        if self._bumps >= self.config.stuck_bumps:
            self._start_recovery(None if aim is None else aim())
        elif hurt_standing and clearance >= self.config.flee_clearance:
            self._recovery.extend([FORWARD] * self.config.flee_steps)

    def act(self, pose: tuple[float, float, float]) -> int | None:
        """The next action from ``pose`` (the estimated one); ``None`` when the path is done (or absent)."""
        if self._recovery:
            return self._emit(self._recovery.popleft())
        if self.done(pose):
            return None
        target = self._target(pose)
        error = wrap_angle(math.atan2(target[1] - pose[1], target[0] - pose[0]) - pose[2])
        if abs(error) > math.radians(self.config.turn_tolerance_deg):
            return self._emit(LEFT if error > 0 else RIGHT)
        return self._emit(FORWARD)

    def _emit(self, action: int) -> int:
        self._last_action = action
        return action

    def record(self, action: int) -> None:
        """Note an action the caller chose itself, so the next feedback is read against it."""
        self._last_action = action

    def _start_recovery(self, turns: int | None = None) -> None:
        """Queue a recovery: ``turns`` signed turn steps (random when None), then the forwards."""
        if turns is None:
            lo, hi = self.config.recovery_turns
            turns = int(self._rng.integers(lo, hi + 1)) * (1 if self._rng.random() < 0.5 else -1)
        self._recovery.extend([LEFT if turns > 0 else RIGHT] * abs(turns) + [FORWARD] * self.config.recovery_forwards)
        self._bumps = 0
        self.recoveries += 1

    def _target(self, pose: tuple[float, float, float]) -> np.ndarray:
        """The look-ahead point: the first path point after the nearest one that is ``lookahead`` away.

        The nearest point is searched only within ``search_ahead`` [m] along the path from the progress.
        """
        rest = self.path[self._progress :]
        dist = np.hypot(rest[:, 0] - pose[0], rest[:, 1] - pose[1])
        along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(rest, axis=0).T))])
        nearest = int(np.argmin(np.where(along <= self.config.search_ahead, dist, np.inf)))
        self._progress += nearest
        far = np.flatnonzero(dist[nearest + 1 :] >= self.config.lookahead)
        return rest[nearest + 1 + far[0]] if far.size else rest[-1]
