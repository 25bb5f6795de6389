"""The world's static description: what a generated map holds.

A :class:`WorldMap` is plain data (numpy arrays and numbers) built by
:func:`sim.mapgen.generate_map`. The physics, the renderer and the scorers read
it; the agent never does.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

GRID_RES = 0.125  # metres per cell of every raster in a WorldMap

AGENT_RADIUS = 0.25  # m, the body; the learner never reads it
WALL_HEIGHT = 3.0  # m, walls and pillars: taller than the camera
LEDGE_HEIGHT = 0.3  # m, low ledges: below the camera, the centre scanline misses them
BARREL_HEIGHT = 0.4  # m
BARREL_RADIUS = 0.3  # m
MONSTER_HEIGHT = 1.2  # m, taller than the camera
MONSTER_RADIUS = 0.3  # m
HAZARDS = ("lava", "monster")  # what hurts the agent, by the names damage sources carry

LAVA_DAMAGE = 20.0  # health per step standing on hazard floor
MONSTER_DAMAGE = 4.0  # health per step in contact with a monster


class Floor(IntEnum):
    """Values of :attr:`WorldMap.floor`. Room floors use ROOM + k (k = palette slot)."""

    SOLID = 0  # inside a wall or pillar: no floor
    LAVA = 1  # hazard: LAVA_DAMAGE per step
    DECOR = 2  # DECOR + k, k < N_DECOR: harmless patches that look unusual
    ROOM = 2 + 4  # ROOM + k, k < N_FLOOR_COLOURS


N_DECOR = 4
N_FLOOR_COLOURS = 4
N_WALL_COLOURS = 4


@dataclass(frozen=True)
class WorldMap:
    """A generated map. Rasters are indexed [iy, ix] with cell (0, 0) at world (0, 0).

    seed: the generator seed
    size: (width, height) of the map [m]
    walls: (N, 4) float32 tall wall segments x0, y0, x1, y1 [m]
    wall_colour: (N,) uint8 palette slot of each wall segment (< 2 * N_WALL_COLOURS)
    ledges: (L, 4) float32 low ledge segments (their outline) [m]
    barrels: (B, 2) float32 barrel centres [m]
    floor: (H, W) uint8 Floor value of every cell
    navigable: (H, W) bool ground truth: floor the agent's body can stand on without damage
    passable: (H, W) bool cells the agent's centre can occupy (clearance from solid things)
    start: (x, y, theta) start pose [m, m, rad]
    nav_goal: (x, y) navigation goal [m], reachable without damage; the shortest
        path that ignores hazards crosses them
    monster_spawns: (M, 2) float32 monster start positions [m]
    palette: (N_SHADES, N_COLOURS, 3) uint8 colours shaded by distance
    hazard_density: hazard concentration near the start (see mapgen.hazard_density)
    rooms: (R, 4) float32 room bounding boxes x0, y0, x1, y1 [m]
    """

    seed: int
    size: tuple[float, float]
    walls: np.ndarray
    wall_colour: np.ndarray
    ledges: np.ndarray
    barrels: np.ndarray
    floor: np.ndarray
    navigable: np.ndarray
    passable: np.ndarray
    start: tuple[float, float, float]
    nav_goal: tuple[float, float]
    monster_spawns: np.ndarray
    palette: np.ndarray
    hazard_density: float
    rooms: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        return self.floor.shape

    def cell_of(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World coordinates [m] -> (iy, ix) raster indices, clipped to the map."""
        h, w = self.floor.shape
        ix = np.clip((np.asarray(x) / GRID_RES).astype(np.int32), 0, w - 1)
        iy = np.clip((np.asarray(y) / GRID_RES).astype(np.int32), 0, h - 1)
        return iy, ix

    def floor_at(self, x: float, y: float) -> int:
        """Floor value under world point (x, y) [m]; SOLID outside the map."""
        ix, iy = int(x / GRID_RES), int(y / GRID_RES)
        h, w = self.floor.shape
        if not (0 <= ix < w and 0 <= iy < h):
            return int(Floor.SOLID)
        return int(self.floor[iy, ix])
