"""Active trajectory sampling (paper §3.1 and appendix): walk where the seed model is least sure.

At the first step of a walk the model predicts P(non-navigable) for the view;
:func:`~l2m.pipeline.nav.mapping.semantic_map` carries it to the ground plane
with the one camera model, and :func:`entropy_cost` turns it into a cost map
whose cost *falls* as the prediction's entropy rises: 1 at P = 0.5, ``1 +
entropy_weight`` at P = 0 or 1. Centre-scanline obstacles stay impassable and
floor the model never saw costs as much as a confident prediction, so the plan
stays on what the model judged. ``goal_candidates`` goals are drawn exactly as
a random walk draws its one (floor points of the first view,
:class:`~l2m.pipeline.nav.walk_policy.RandomGoalWalk`), the minimum-cost A* path
(``plan_path``, the planner stack's search) is planned to each, and the walk
follows the path of the lowest cost per cell, the one with the most entropy per
step, with the planner stack's :class:`~l2m.pipeline.nav.locomotion.PathFollower`.
Minimising this cost is maximising the label entropy along the path: the walk
goes out of its way to step on what the model cannot tell apart. With one
candidate the goal is the random walk's and only the path differs.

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
from .planning import Plan, PlannerConfig, plan_path
from .walk_policy import RandomGoalWalk, WalkConfig

Affordance = Callable[[np.ndarray], np.ndarray]  # (H, W, 4) rgbd float32 -> (H, W) P(non-navigable)


@dataclass(frozen=True)
class ActiveWalkConfig:
    """The entropy cost map and the plan of an active walk."""

    entropy_weight: float = 10.0  # extra cost of a cell the model is sure of (P = 0 or 1), over 1 at P = 0.5
    goal_candidates: int = 8  # goals drawn from the first view; the walk takes the one of least cost per path cell
    goal_tries: int = 5  # further goals drawn while none is reachable; then another start
    # A walk never leaves ~8 m of its start (goals are <= 6 m away): a 16 m map keeps A* cheap.
    map: MapConfig = field(default_factory=lambda: MapConfig(size_cells=128))
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    locomotion: LocomotionConfig = field(default_factory=LocomotionConfig)

    def __post_init__(self) -> None:
        problems = []
        if not self.entropy_weight > 0:
            problems.append(f"entropy_weight must be > 0, got {self.entropy_weight}")
        if self.goal_tries < 1 or self.goal_candidates < 1:
            problems.append(f"goal_tries and goal_candidates must be >= 1, got {self.goal_tries}, {self.goal_candidates}")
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
        """Predict, map, draw goals, plan to each and follow the plan of least cost per cell; returns its goal
        pose (x, y, bearing from the start), or None when no reachable goal was found (the caller picks another start)."""
        self.map_first_view(obs)
        best, best_plan, best_cost, draws = None, None, math.inf, 0
        while draws < self.active.goal_candidates or (best is None and draws < self.active.goal_candidates + self.active.goal_tries):
            goal = self._goals.reset(obs)
            draws += 1
            if goal is None:
                return None
            plan = self._plan(obs.odometry, goal[:2])
            per_cell = math.inf if plan is None else plan.cost / max(len(plan.cells) - 1, 1)
            if per_cell < best_cost:  # strictly: the earliest draw wins a tie
                best, best_plan, best_cost = goal, plan, per_cell
        if best is None:
            return None
        self._follow(best_plan, best[:2])
        return best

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
        plan = self._plan(pose, goal_xy)
        if plan is not None:
            self._follow(plan, goal_xy)
        return plan is not None

    def _follow(self, plan: Plan, goal_xy: tuple[float, float]) -> None:
        self.goal = (float(goal_xy[0]), float(goal_xy[1]))
        self.path = self.map.grid.to_world(plan.waypoints)
        self.path[-1] = self.goal  # end on the goal itself, not its cell's centre
        self.follower.reset(0)
        self.follower.set_path(self.path)

    def _plan(self, pose: tuple[float, float, float], goal_xy: tuple[float, float]) -> Plan | None:
        grid = self.map.grid
        start = tuple(int(v) for v in grid.to_cell(np.asarray(pose[:2])))
        cell = tuple(int(v) for v in grid.to_cell(np.asarray(goal_xy)))
        return plan_path(self.cost_map, start, cell, grid.cell_size, self.active.planner)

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
