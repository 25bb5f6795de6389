"""Frontier exploration (Yamauchi 1997): go to the nearest boundary between known-free and unknown space.

Frontier cells are observed free cells with an unobserved 8-neighbour that the
inflated cost map lets the agent stand on cheaply (not on an obstacle's margin,
not on a predicted hazard). They are grouped into clusters with
OpenCV's connected components; each cluster offers one goal, its cell nearest
the cluster's centroid. The explorer keeps its goal until it arrives, the
frontier there has been observed away, A* finds no path to it, or the agent
gives up on it (stuck); a goal given up on is blacklisted for the episode. A goal
A* found no path to is passed over only while some other goal is reachable: when
none is, they are all tried again at the next selection.

Sealed in (no frontier reachable), the explorer goes to look again: it plans to a
frontier as if obstacles the scanline has not seen for ``stale_after`` steps were
passable at ``stale_cost``, and drives the part of that path the map allows, up to
the first impassable cell. A monster mapped in a corridor as it came down it stays
an obstacle until the corridor is seen again; on test map 1000 that sealed the
agent in a room, and it turned in place for the last 1,364 of its 2,000 steps.
Walls in view are seen every step, so they are never stale, and a stale one looked
at again is an obstacle again: the fallback ends when nothing stale is left.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from l2m.errors import ConfigError

from .mapping import GlobalMap
from .planning import Plan, PlannerConfig, inflate, plan_path


@dataclass(frozen=True)
class FrontierConfig:
    """Goal selection."""

    min_cluster_cells: int = 6  # smaller frontier pieces are noise (ray gaps, depth speckle)
    min_goal_distance: float = 1.0  # goals closer than this [m] are tried only when nothing farther is left
    arrival_radius: float = 0.5  # the goal is reached within this distance [m]
    blacklist_radius: float = 1.0  # goals this close [m] to a rejected one are not selected again
    max_candidates: int = 6  # goals tried with A* per selection, nearest first
    max_goal_cost: float = 10.0  # goals only on cells the inflated cost map prices below this (not on hazards)
    stale_after: int = 100  # sealed in: obstacles unseen for this many steps may have left ... [steps]
    stale_cost: float = 10.0  # ... and are priced so when planning where to look again

    def __post_init__(self) -> None:
        if self.min_cluster_cells < 1 or self.max_candidates < 1 or self.max_goal_cost <= 1:
            raise ConfigError("min_cluster_cells and max_candidates must be >= 1, max_goal_cost > 1")
        if self.stale_after < 1 or self.stale_cost < 1:
            raise ConfigError("stale_after and stale_cost must be >= 1")
        if self.arrival_radius <= 0 or self.blacklist_radius < 0:
            raise ConfigError("arrival_radius must be > 0 and blacklist_radius >= 0")


@dataclass(frozen=True)
class Frontiers:
    """Frontier clusters of one map.

    mask: (rows, cols) bool, every frontier cell (clusters of any size)
    goals: (K, 2) int (row, col), one goal per cluster of at least min_cluster_cells
    sizes: (K,) int cells per cluster
    """

    mask: np.ndarray
    goals: np.ndarray
    sizes: np.ndarray


def find_frontiers(free: np.ndarray, known: np.ndarray, passable: np.ndarray, min_cluster_cells: int) -> Frontiers:
    """Frontier cells of ``free`` next to ``~known``, restricted to ``passable``, and their cluster goals."""
    mask = np.zeros(free.shape, dtype=bool)
    goals = np.zeros((0, 2), dtype=np.int64)
    sizes = np.zeros(0, dtype=np.int64)
    rows = np.flatnonzero(known.any(axis=1))
    if rows.size == 0:
        return Frontiers(mask, goals, sizes)
    cols = np.flatnonzero(known.any(axis=0))
    # Work on the known bounding box plus one cell: nothing outside it can be a frontier.
    r0, r1 = max(rows[0] - 1, 0), min(rows[-1] + 2, free.shape[0])
    c0, c1 = max(cols[0] - 1, 0), min(cols[-1] + 2, free.shape[1])
    unknown = (~known[r0:r1, c0:c1]).astype(np.uint8)
    near_unknown = cv2.dilate(unknown, np.ones((3, 3), np.uint8)).astype(bool)
    local = free[r0:r1, c0:c1] & passable[r0:r1, c0:c1] & near_unknown
    mask[r0:r1, c0:c1] = local
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(local.astype(np.uint8), connectivity=8)
    big = np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] >= min_cluster_cells) + 1
    if big.size == 0:
        return Frontiers(mask, goals, sizes)
    rr, cc = np.nonzero(np.isin(labels, big))
    lab = labels[rr, cc]
    # centroids are (x, y) = (col, row); the member nearest its cluster's centroid is the goal.
    d2 = (cc - centroids[lab, 0]) ** 2 + (rr - centroids[lab, 1]) ** 2
    order = np.lexsort((d2, lab))
    _, first = np.unique(lab[order], return_index=True)
    pick = order[first]
    goals = np.stack([rr[pick] + r0, cc[pick] + c0], axis=1).astype(np.int64)
    sizes = stats[lab[pick], cv2.CC_STAT_AREA].astype(np.int64)
    return Frontiers(mask, goals, sizes)


class FrontierExplorer:
    """Chooses and keeps a close-by frontier goal and plans the path to it on a :class:`GlobalMap`."""

    def __init__(self, config: FrontierConfig = FrontierConfig(), planner: PlannerConfig = PlannerConfig()) -> None:
        self.config = config
        self.planner = planner
        self.reset()

    def reset(self) -> None:
        self.goal: tuple[float, float] | None = None  # world xy of the current goal [m] (the grid may grow)
        self.rejected: list[tuple[float, float]] = []  # world xy of goals given up on [m], for the episode
        self.unreachable: list[tuple[float, float]] = []  # world xy of goals A* found no path to [m], until none is reachable

    def reject_goal(self) -> None:
        """Give up on the current goal (the agent kept getting stuck): blacklist it, select anew next time."""
        if self.goal is not None:
            self.rejected.append(self.goal)
        self.goal = None

    def plan(self, grid_map: GlobalMap, position: tuple[float, float]) -> Plan | None:
        """Keep or re-select the goal, and plan to it from ``position`` [m]; ``None`` when no frontier is reachable."""
        grid = grid_map.grid
        cost = grid_map.cost_map()
        inflated = inflate(cost, grid.cell_size, self.planner)
        cheap = inflated < self.config.max_goal_cost
        frontiers = find_frontiers(grid_map.free(), grid_map.known, cheap, self.config.min_cluster_cells)
        start = tuple(int(v) for v in grid.to_cell(np.asarray(position)))
        here = np.asarray(position, dtype=np.float64)
        if self.goal is not None:
            goal = tuple(int(v) for v in grid.to_cell(np.asarray(self.goal)))
            if np.hypot(*(np.asarray(self.goal) - here)) <= self.config.arrival_radius or not self._still_frontier(frontiers, grid_map, goal):
                self.goal = None
            else:
                plan = plan_path(cost, start, goal, grid.cell_size, self.planner, inflated)
                if plan is not None:
                    return plan
                self.unreachable.append(self.goal)
                self.goal = None
        plan = self._select(frontiers, grid_map, cost, inflated, start, here)
        if plan is None:
            self.unreachable.clear()  # nothing is reachable now: try them all again next time
            plan = self._look_again(frontiers, grid_map, cost, inflated, start, here)
        return plan

    def _look_again(
        self,
        frontiers: Frontiers,
        grid_map: GlobalMap,
        cost: np.ndarray,
        inflated: np.ndarray,
        start: tuple[int, int],
        here: np.ndarray,
    ) -> Plan | None:
        """Sealed in: a plan up to the first impassable cell of a path to a frontier through stale obstacles
        (the goal stays that frontier); None when no stale obstacle opens a way."""
        stale = np.isinf(cost) & (grid_map.obstacle_step <= grid_map.step - self.config.stale_after) & ~grid_map.bumped
        if not stale.any():
            return None
        relaxed = cost.copy()
        relaxed[stale] = self.config.stale_cost
        through = self._select(frontiers, grid_map, relaxed, inflate(relaxed, grid_map.grid.cell_size, self.planner), start, here)
        self.unreachable.clear()
        if through is None:
            return None
        # Drive what the map allows: up to the first impassable cell once clear of the start's neighbourhood.
        cells = through.cells
        away = np.hypot(*(cells - np.asarray(start)).T) > self.planner.inflation_radius / grid_map.grid.cell_size + 1
        blocked = np.flatnonzero(away & np.isinf(inflated[cells[:, 0], cells[:, 1]]))
        if blocked.size == 0 or blocked[0] < 2:
            return None
        look = tuple(int(v) for v in cells[blocked[0] - 1])
        return plan_path(cost, start, look, grid_map.grid.cell_size, self.planner, inflated)

    def _still_frontier(self, frontiers: Frontiers, grid_map: GlobalMap, goal: tuple[int, int]) -> bool:
        """Whether frontier cells remain within arrival_radius of the goal cell (else it was observed from afar)."""
        r = int(np.ceil(self.config.arrival_radius / grid_map.grid.cell_size))
        g0, g1 = goal
        return bool(frontiers.mask[max(g0 - r, 0) : g0 + r + 1, max(g1 - r, 0) : g1 + r + 1].any())

    def _select(
        self,
        frontiers: Frontiers,
        grid_map: GlobalMap,
        cost: np.ndarray,
        inflated: np.ndarray,
        start: tuple[int, int],
        here: np.ndarray,
    ) -> Plan | None:
        if frontiers.goals.shape[0] == 0:
            return None
        grid = grid_map.grid
        xy = grid.to_world(frontiers.goals)
        allowed = np.ones(len(xy), dtype=bool)
        if self.rejected or self.unreachable:
            bad = np.asarray(self.rejected + self.unreachable)
            d = np.hypot(xy[:, None, 0] - bad[None, :, 0], xy[:, None, 1] - bad[None, :, 1])
            allowed = (d > self.config.blacklist_radius).all(axis=1)
        dist = np.hypot(xy[:, 0] - here[0], xy[:, 1] - here[1])
        order = np.lexsort((dist, dist < self.config.min_goal_distance))
        for i in order[allowed[order]][: self.config.max_candidates]:
            goal = (int(frontiers.goals[i, 0]), int(frontiers.goals[i, 1]))
            plan = plan_path(cost, start, goal, grid.cell_size, self.planner, inflated)
            if plan is not None:
                self.goal = (float(xy[i, 0]), float(xy[i, 1]))
                return plan
            self.unreachable.append((float(xy[i, 0]), float(xy[i, 1])))
        return None
