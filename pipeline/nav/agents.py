"""The evaluated agents: random, frontier exploration and point-goal navigation, with and without affordances.

Every agent sees only what a robot would: the observation (rgb, depth, the
noisy odometry pose) and the feedback of its last action. It builds its own
:class:`~l2m.pipeline.nav.mapping.GlobalMap` at the estimated pose. The affordance
variants also call ``affordance(rgbd) -> P(non-navigable)`` on every frame, where
``rgbd`` is (H, W, 4) float32 with r, g, b in [0, 1] and depth in metres, built by
:func:`l2m.datasets.encoding.rgbd_input` exactly as training frames are, so the
learned model, or in tests a perfect mask, plugs in.

For replays, each agent exposes its map (``map``, ``cost_map``), its current
``path`` (world xy) and ``goal``, and the last ``affordance_map`` it predicted.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from l2m.datasets.encoding import rgbd_input
from l2m.sim.camera import PinholeCamera
from l2m.sim.types import ACTIONS, LEFT, Feedback, Observation
from l2m.errors import ConfigError

from .frontier import FrontierConfig, FrontierExplorer
from .locomotion import LocomotionConfig, PathFollower
from .mapping import GlobalMap, MapConfig, centre_rows
from .planning import PlannerConfig, plan_path

Affordance = Callable[[np.ndarray], np.ndarray]  # (H, W, 4) rgbd float32 -> (H, W) P(non-navigable)
Pose = tuple[float, float, float]  # x, y [m], theta [rad]
XY = tuple[float, float]  # [m]

AGENT_NAMES: tuple[str, ...] = ("random", "frontier", "frontier+affordance", "nav", "nav-replan1", "nav+affordance")


@dataclass(frozen=True)
class AgentConfig:
    """Everything that shapes the planning agents' behaviour."""

    map: MapConfig = field(default_factory=MapConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    frontier: FrontierConfig = field(default_factory=FrontierConfig)
    locomotion: LocomotionConfig = field(default_factory=LocomotionConfig)
    replan_every: int = 10  # steps between A* re-plans (the paper's baselines; 1 for nav-replan1)
    goal_tolerance: float = 0.3  # navigation: the agent holds still once its estimate is this close to the goal [m]
    recoveries_per_goal: int = 2  # exploration: stuck recoveries on one goal before it is blacklisted
    check_ahead: float = 1.5  # re-plan at once when an obstacle appears this close along the path [m]

    def __post_init__(self) -> None:
        if self.replan_every < 1 or self.recoveries_per_goal < 1 or self.goal_tolerance <= 0:
            raise ConfigError("replan_every and recoveries_per_goal must be >= 1, goal_tolerance > 0")


class MappingAgent(abc.ABC):
    """Shared by all agents: the map, the affordance call, and what replays read."""

    name = "mapping"

    def __init__(self, config: AgentConfig = AgentConfig(), affordance: Affordance | None = None, seed: int = 0) -> None:
        self.config = config
        self.affordance = affordance
        self.seed = seed
        self.map: GlobalMap | None = None
        self.camera: PinholeCamera | None = None
        self.path: np.ndarray | None = None  # (N, 2) world xy of the current plan [m]
        self.goal: tuple[float, float] | None = None  # world xy of the current goal [m]
        self.affordance_map: np.ndarray | None = None  # (H, W) the last P(non-navigable), affordance agents only
        self.steps = 0

    def reset(
        self,
        camera: PinholeCamera,
        start_odometry: tuple[float, float, float],
        goal: tuple[float, float] | None = None,
    ) -> None:
        """Start an episode. ``goal`` (navigation only) is relative to the start: (forward, left) [m] in its frame."""
        self.camera = camera
        self.map = GlobalMap(self.config.map, (float(start_odometry[0]), float(start_odometry[1])))
        self.path = None
        self.goal = None
        self.affordance_map = None
        self.steps = 0

    @property
    def cost_map(self) -> np.ndarray:
        """The fused global cost map (float32, ``inf`` = obstacle) on ``map.grid``."""
        return self.map.cost_map()

    def act(self, obs: Observation, feedback: Feedback | None) -> int:
        """The next action (an index into ACTIONS) given this step's observation and the last action's feedback."""
        if self.map is None:
            raise RuntimeError(f"{self.name}: act() before reset()")
        self._observe(obs)
        action = self._decide(obs, feedback)
        self.steps += 1
        return action

    def _observe(self, obs: Observation) -> None:
        p = None
        if self.affordance is not None:
            p = np.asarray(self.affordance(rgbd_input(obs.rgb, obs.depth)), dtype=np.float32)
            if p.shape != obs.depth.shape:
                raise ValueError(f"{self.name}: affordance returned shape {p.shape}, expected {obs.depth.shape}")
            if not np.isfinite(p).all():
                raise ValueError(f"{self.name}: affordance returned non-finite values")
            p = np.clip(p, 0.0, 1.0)
            self.affordance_map = p
        self.map.integrate(obs.depth, obs.odometry, self.camera, p)

    @abc.abstractmethod
    def _decide(self, obs: Observation, feedback: Feedback | None) -> int:
        """The action, once this step's observation is in the map."""


class RandomAgent(MappingAgent):
    """Uniformly random actions (the paper's floor); it still maps, so its coverage is measured the same way."""

    name = "random"

    def reset(self, camera: PinholeCamera, start_odometry: Pose, goal: XY | None = None) -> None:
        super().reset(camera, start_odometry, goal)
        self._rng = np.random.default_rng(self.seed)

    def _decide(self, obs: Observation, feedback: Feedback | None) -> int:
        return int(self._rng.integers(len(ACTIONS)))


class PlanningAgent(MappingAgent):
    """Plans with A* on its map and follows the plan with a :class:`PathFollower`."""

    def reset(self, camera: PinholeCamera, start_odometry: Pose, goal: XY | None = None) -> None:
        super().reset(camera, start_odometry, goal)
        self.follower = PathFollower(self.config.locomotion, seed=self.seed)

    def _set_plan(self, cells: np.ndarray | None) -> None:
        self.path = None if cells is None else self.map.grid.to_world(cells)
        self.follower.set_path(self.path)

    def _path_blocked(self) -> bool:
        """Whether a scanline obstacle (a monster walking in, a wall seen late) now lies on, or a cell
        beside, the next ``check_ahead`` metres of the path.

        The path's first ``inflation_radius`` is skipped: it may leave a wall the
        agent stands next to, which the planner allowed on purpose.
        """
        ahead = self.follower.ahead(self.config.check_ahead)[1:]
        ahead = ahead[np.hypot(*(ahead - self.follower.ahead(0.0)[:1]).T) > self.config.planner.inflation_radius]
        if len(ahead) == 0:
            return False
        grid = self.map.grid
        offsets = np.argwhere(np.ones((3, 3), bool)) - 1
        cells = (grid.to_cell(ahead)[:, None, :] + offsets[None, :, :]).reshape(-1, 2)
        cells = np.clip(cells, 0, np.asarray(grid.shape) - 1)
        r, c = cells[:, 0], cells[:, 1]
        return bool((self.map.known[r, c] & (self.map.occupancy[r, c] >= self.config.map.obstacle_threshold)).any())

    def _clearance(self, obs: Observation) -> float:
        """How far [m] the centre scanline reads free within +-10 degrees of straight ahead."""
        rows = centre_rows(self.camera)
        cols = np.abs(self.camera.column_tangents()) <= math.tan(math.radians(10.0))
        scan = obs.depth[rows][:, cols]
        scan = scan[np.isfinite(scan) & (scan > 0)]
        return float(scan.min()) if scan.size else 0.0

    def _follow(self, pose) -> int:
        """The follower's action, or a turn in place (which looks around) when it has nothing to follow."""
        action = self.follower.act(pose)
        if action is None:
            action = LEFT
            self.follower.record(action)
        return action


class FrontierAgent(PlanningAgent):
    """Frontier exploration: re-plan every ``replan_every`` steps, new goal on arrival, when unreachable or stuck."""

    name = "frontier"

    def reset(self, camera: PinholeCamera, start_odometry: Pose, goal: XY | None = None) -> None:
        super().reset(camera, start_odometry, goal)
        self.explorer = FrontierExplorer(self.config.frontier, self.config.planner)
        self._goal_cell: tuple[int, int] | None = None
        self._recoveries_at_goal = 0

    def _decide(self, obs: Observation, feedback: Feedback | None) -> int:
        pose = obs.odometry
        self.follower.feel(feedback, self._clearance(obs))
        if self.follower.recovering:
            return self._follow(pose)
        if self.follower.recoveries - self._recoveries_at_goal >= self.config.recoveries_per_goal:
            self.explorer.reject_goal(self.map)
        # Re-plan on schedule, on arrival, and when the goal was given up on; after a
        # failed selection (no path) wait for the schedule instead of retrying every step.
        if (
            self.steps % self.config.replan_every == 0
            or (self.path is not None and self.follower.done(pose))
            or self.explorer.goal != self._goal_cell
            or self._path_blocked()
        ):
            self._replan(pose)
        return self._follow(pose)

    def _replan(self, pose) -> None:
        plan = self.explorer.plan(self.map, (pose[0], pose[1]))
        if self.explorer.goal != self._goal_cell:
            self._goal_cell = self.explorer.goal
            self._recoveries_at_goal = self.follower.recoveries
        self._set_plan(None if plan is None else plan.waypoints)
        goal = self.explorer.goal
        self.goal = None if goal is None else tuple(float(v) for v in self.map.grid.to_world(np.asarray(goal)))


class NavAgent(PlanningAgent):
    """Point-goal navigation: A* to the goal every ``replan_every`` steps; straight at it when A* finds no path."""

    name = "nav"

    def reset(self, camera: PinholeCamera, start_odometry: Pose, goal: XY | None = None) -> None:
        if goal is None:
            raise ValueError(f"{self.name}: navigation needs a goal (forward, left) relative to the start")
        super().reset(camera, start_odometry, goal)
        x0, y0, th = start_odometry
        fwd, left = goal
        self.goal = (x0 + fwd * math.cos(th) - left * math.sin(th), y0 + fwd * math.sin(th) + left * math.cos(th))
        self._recoveries_seen = 0
        self._planned = False  # the current path came from A* (not the straight-line fallback)

    def _decide(self, obs: Observation, feedback: Feedback | None) -> int:
        pose = obs.odometry
        self.follower.feel(feedback, self._clearance(obs))
        if math.hypot(self.goal[0] - pose[0], self.goal[1] - pose[1]) <= self.config.goal_tolerance:
            self.follower.record(LEFT)  # arrived: turning in place holds the position
            return LEFT
        if self.follower.recovering:
            return self._follow(pose)
        if (
            self.steps % self.config.replan_every == 0
            or self.follower.done(pose)
            or self.follower.recoveries != self._recoveries_seen
            or (self._planned and self._path_blocked())
        ):
            self._recoveries_seen = self.follower.recoveries
            self._replan(pose)
        return self._follow(pose)

    def _replan(self, pose) -> None:
        grid = self.map.grid
        start = tuple(int(v) for v in grid.to_cell(np.asarray(pose[:2])))
        goal = tuple(int(v) for v in grid.to_cell(np.asarray(self.goal)))
        plan = plan_path(self.cost_map, start, goal, grid.cell_size, self.config.planner)
        self._planned = plan is not None
        if plan is None:
            self.path = np.array([pose[:2], self.goal], dtype=np.float64)
            self.follower.set_path(self.path)
        else:
            self._set_plan(plan.waypoints)


def make_agent(
    name: str, *, affordance: Affordance | None = None, seed: int = 0, config: AgentConfig = AgentConfig()
) -> MappingAgent:
    """Build one of ``AGENT_NAMES``; the ``+affordance`` agents need ``affordance``, the others ignore it."""
    if name not in AGENT_NAMES:
        raise ValueError(f"unknown agent {name!r}; expected one of {', '.join(AGENT_NAMES)}")
    uses_affordance = name.endswith("+affordance")
    if uses_affordance and affordance is None:
        raise ValueError(f"agent {name!r} needs an affordance model")
    aff = affordance if uses_affordance else None
    if name == "random":
        agent: MappingAgent = RandomAgent(config, None, seed)
    elif name.startswith("frontier"):
        agent = FrontierAgent(config, aff, seed)
    else:
        replan = 1 if name == "nav-replan1" else config.replan_every
        agent = NavAgent(replace(config, replan_every=replan), aff, seed)
    agent.name = name
    return agent


