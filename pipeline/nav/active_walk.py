"""Active trajectory sampling (paper §3.1 and appendix): walk where the seed model is least sure.

At the first step of a walk the model predicts P(non-navigable) for the view;
:func:`~l2m.pipeline.nav.mapping.semantic_map` carries it to the ground plane
with the one camera model, and :func:`entropy_cost` turns it into a cost map
whose cost *falls* as the prediction's entropy rises: 1 at P = 0.5, ``1 +
entropy_weight`` at P = 0 or 1. Centre-scanline obstacles stay impassable and
floor the model never saw costs as much as a confident prediction, so the plan
stays on what the model judged. The goal is drawn exactly as a random walk draws
it (a floor point of the first view, :class:`~l2m.pipeline.nav.walk_policy.RandomGoalWalk`);
the walk then follows the minimum-cost A* path to it (``plan_path``, the planner
stack's search) with the planner stack's :class:`~l2m.pipeline.nav.locomotion.PathFollower`.
Minimising this cost is maximising the label entropy along the path: the walk
goes out of its way to step on what the model cannot tell apart.

The path is planned once, from the first-step map, as in the paper. Re-planning
on later frames would need a prediction per step (17x the model calls) and
would steer the walk off an uncertain patch just as it gets close enough to
judge it, the opposite of what the walk is for; the labels come from the
feedback sensor, not from the plan, so a plan that turns out wrong costs nothing.

Like the random walk, it reads only the observation, the odometry and the
feedback; the walk ends the same ways (reached, stuck after ``stuck_bumps``
bumps in a row, timeout), so its logs label exactly like random ones.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from l2m.datasets.encoding import rgbd_input
from l2m.sim.camera import PinholeCamera
from l2m.sim.types import Feedback, Observation

from .locomotion import LocomotionConfig, PathFollower
from .mapping import GlobalMap, MapConfig
from .planning import PlannerConfig, plan_path
from .walk_policy import RandomGoalWalk, WalkConfig

Affordance = Callable[[np.ndarray], np.ndarray]  # (H, W, 4) rgbd float32 -> (H, W) P(non-navigable)


@dataclass(frozen=True)
class ActiveWalkConfig:
    """The entropy cost map and the plan of an active walk."""

    entropy_weight: float = 10.0  # extra cost of a cell the model is sure of (P = 0 or 1), over 1 at P = 0.5
    goal_tries: int = 5  # goals drawn from the first view until one is reachable; then another start
    # A walk never leaves ~8 m of its start (goals are <= 6 m away): a 16 m map keeps A* cheap.
    map: MapConfig = field(default_factory=lambda: MapConfig(size_cells=128))
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    locomotion: LocomotionConfig = field(default_factory=LocomotionConfig)

    def __post_init__(self) -> None:
        problems = []
        if not self.entropy_weight > 0:
            problems.append(f"entropy_weight must be > 0, got {self.entropy_weight}")
        if self.goal_tries < 1:
            problems.append(f"goal_tries must be >= 1, got {self.goal_tries}")
        if problems:
            raise ValueError("invalid ActiveWalkConfig: " + "; ".join(problems))


def binary_entropy(p: np.ndarray) -> np.ndarray:
    """Entropy [bit] of a Bernoulli(P) per element: 1 at P = 0.5, 0 at P = 0 or 1."""
    p = np.clip(np.asarray(p, dtype=np.float64), 0.0, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        h = -(p * np.log2(p) + (1.0 - p) * np.log2(1.0 - p))
    return np.nan_to_num(h, nan=0.0)  # 0 log 0 = 0


def entropy_cost(p: np.ndarray, entropy_weight: float) -> np.ndarray:
    """float32 cost per cell of a P(non-navigable) map: ``1 + entropy_weight * (1 - H(P))``.

    Lowest (1, what A* needs as the least step cost) where the model is least
    sure, P = 0.5; highest (``1 + entropy_weight``) where it is sure, P = 0 or 1.
    """
    return (1.0 + entropy_weight * (1.0 - binary_entropy(p))).astype(np.float32)


def active_cost_map(world_map: GlobalMap, entropy_weight: float) -> np.ndarray:
    """The cost map an active walk plans on: entropy cost where the semantic map saw floor,
    the highest cost elsewhere, ``inf`` on scanline obstacles."""
    cost = np.full(world_map.grid.shape, 1.0 + entropy_weight, dtype=np.float32)
    seen = world_map.hazard_known
    cost[seen] = entropy_cost(world_map.hazard[seen], entropy_weight)
    cost[world_map.obstacles()] = np.inf
    return cost


class ActiveEntropyWalk:
    """A walk along the minimum-entropy-cost path to a goal in the first view (the module docstring).

    After a successful :meth:`reset`, ``cost_map``, ``grid`` and ``path`` (world xy [m]) hold the plan,
    for the log's ``/walk/costmap`` and ``/walk/plan``.
    """

    def __init__(
        self,
        camera: PinholeCamera,
        config: WalkConfig,
        active: ActiveWalkConfig,
        rng: np.random.Generator,
        affordance: Affordance,
    ) -> None:
        self.camera = camera
        self.config = config
        self.active = active
        self.affordance = affordance
        self._goals = RandomGoalWalk(camera, config, rng)  # the random walk's goal draw, same rng stream
        self.follower = PathFollower(active.locomotion)
        self.goal: tuple[float, float] | None = None
        self.map: GlobalMap | None = None
        self.cost_map: np.ndarray | None = None
        self.path: np.ndarray | None = None
        self.steps = 0
        self._bumps_in_a_row = 0

    def reset(self, obs: Observation) -> tuple[float, float, float] | None:
        """Predict, map, draw a goal and plan to it; returns the goal pose (x, y, bearing from the start),
        or None when no reachable goal was found (the caller picks another start)."""
        self.map_first_view(obs)
        for _ in range(self.active.goal_tries):
            goal = self._goals.reset(obs)
            if goal is None:
                return None
            if self.plan_to(obs.odometry, goal[:2]):
                return goal
        return None

    def map_first_view(self, obs: Observation) -> None:
        """The model's prediction of the first view, on the ground plane, and its entropy cost map."""
        self.steps = self._bumps_in_a_row = 0
        self.goal = self.path = None
        x, y, _ = obs.odometry
        p = np.clip(np.asarray(self.affordance(rgbd_input(obs.rgb, obs.depth)), dtype=np.float32), 0.0, 1.0)
        if p.shape != obs.depth.shape:
            raise ValueError(f"affordance returned shape {p.shape}, expected {obs.depth.shape}")
        self.map = GlobalMap(self.active.map, (float(x), float(y)))
        self.map.integrate(obs.depth, obs.odometry, self.camera, p)
        self.cost_map = active_cost_map(self.map, self.active.entropy_weight)

    def plan_to(self, pose: tuple[float, float, float], goal_xy: tuple[float, float]) -> bool:
        """Plan the minimum-cost path from ``pose`` to ``goal_xy`` [m] on the first view's cost map and
        start following it; False (and no plan) when A* finds none."""
        grid = self.map.grid
        start = tuple(int(v) for v in grid.to_cell(np.asarray(pose[:2])))
        cell = tuple(int(v) for v in grid.to_cell(np.asarray(goal_xy)))
        plan = plan_path(self.cost_map, start, cell, grid.cell_size, self.active.planner)
        if plan is None:
            return False
        self.goal = (float(goal_xy[0]), float(goal_xy[1]))
        self.path = grid.to_world(plan.waypoints)
        self.path[-1] = self.goal  # end on the goal itself, not its cell's centre
        self.follower.reset(0)
        self.follower.set_path(self.path)
        return True

    def act(self, obs: Observation, feedback: Feedback) -> tuple[int | None, str]:
        """Next action along the plan; ``(None, end)`` with end in {"reached", "stuck", "timeout"}, as the random walk."""
        if self.goal is None:
            raise RuntimeError("act() before a successful reset()")
        cfg = self.config
        self._bumps_in_a_row = self._bumps_in_a_row + 1 if feedback.bump else 0
        x, y, _ = obs.odometry
        if math.hypot(self.goal[0] - x, self.goal[1] - y) <= cfg.arrive_radius:
            return None, "reached"
        if self._bumps_in_a_row >= cfg.stuck_bumps:
            return None, "stuck"
        if self.steps >= cfg.max_steps:
            return None, "timeout"
        action = self.follower.act(obs.odometry)
        if action is None:  # the path's end is within the follower's radius of the pose: the goal is
            return None, "reached"
        self.steps += 1
        return action, ""
