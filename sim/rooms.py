"""Hand-built worlds: one rectangular room with obstacles and hazards where you put them.

For tests, tutorials and debugging, where a generated map would hide the case at hand:

    world = build_room(8, 6, barrels=[(5, 3)], lava=[(2, 1, 3, 2)], start=(1, 3, 0))
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from .mapgen import assemble_world
from .world import BARREL_RADIUS, GRID_RES, Floor, WorldMap

WALL_MARGIN = 1.0  # m of solid around the room


def _cells(v: float) -> int:
    return int(round(v / GRID_RES))


def build_room(
    width: float,
    height: float,
    *,
    start: tuple[float, float, float],
    barrels: list[tuple[float, float]] = (),
    ledges: list[tuple[float, float, float, float]] = (),
    pillars: list[tuple[float, float, float, float]] = (),
    lava: list[tuple[float, float, float, float]] = (),
    decor: list[tuple[float, float, float, float]] = (),
    monsters: list[tuple[float, float]] = (),
    goal: tuple[float, float] | None = None,
    seed: int = 0,
) -> WorldMap:
    """A ``width`` x ``height`` m room whose floor spans room coordinates [0, width] x [0, height].

    All positions are room coordinates [m]; rectangles are (x0, y0, x1, y1). ``ledges``
    and ``pillars`` are solid rectangles (low and tall); ``lava`` and ``decor`` are floor
    patches. The world adds a solid margin of WALL_MARGIN around the room, so world
    coordinates are room coordinates + WALL_MARGIN; every argument here is shifted for you.
    """
    m = WALL_MARGIN
    shape = (_cells(height + 2 * m), _cells(width + 2 * m))
    free = np.zeros(shape, bool)
    free[_cells(m) : _cells(m + height), _cells(m) : _cells(m + width)] = True

    def rect(r):
        x0, y0, x1, y1 = r
        return np.s_[_cells(y0 + m) : _cells(y1 + m), _cells(x0 + m) : _cells(x1 + m)]

    for r in pillars:
        free[rect(r)] = False
    region = np.where(free, 0, -1).astype(np.int16)
    floor = np.where(free, Floor.ROOM, Floor.SOLID).astype(np.uint8)
    for k, r in enumerate(decor):
        floor[rect(r)] = Floor.DECOR + k % 4
    for r in lava:
        floor[rect(r)] = Floor.LAVA
    floor[~free] = Floor.SOLID
    blocked = np.zeros(shape, bool)
    outline = []
    for x0, y0, x1, y1 in ledges:
        blocked[rect((x0, y0, x1, y1))] = True
        X0, Y0, X1, Y1 = x0 + m, y0 + m, x1 + m, y1 + m
        outline += [(X0, Y0, X1, Y0), (X1, Y0, X1, Y1), (X1, Y1, X0, Y1), (X0, Y1, X0, Y0)]
    for bx, by in barrels:
        disc = np.zeros(shape, np.uint8)
        cv2.circle(disc, (_cells(bx + m), _cells(by + m)), _cells(BARREL_RADIUS), 1, -1)
        blocked |= disc > 0
    sx, sy, sth = start
    gx, gy = goal if goal is not None else (sx, sy)
    return assemble_world(
        seed,
        free,
        region,
        floor,
        blocked,
        [(bx + m, by + m) for bx, by in barrels],
        outline,
        (sx + m, sy + m, math.remainder(sth, math.tau)),
        (gx + m, gy + m),
        [(mx + m, my + m) for mx, my in monsters],
        [(m, m, m + width, m + height)],
        np.random.default_rng(seed),
    )
