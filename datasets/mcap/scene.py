"""``/gt/scene``: the map's static ground truth as one foxglove SceneUpdate (walls, ledges, barrels, floor patches)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from l2m.sim.world import (
    BARREL_HEIGHT,
    BARREL_RADIUS,
    GRID_RES,
    LEDGE_HEIGHT,
    WALL_HEIGHT,
    Floor,
    WorldMap,
)

from ..topics import WORLD_FRAME, yaw_quaternion
from .codec import (
    _field_key,
    _length_delimited,
    _set_quaternion,
    _timestamp_body,
    _varint,
)


def _rectangles(mask: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Cover a (H, W) bool raster with axis-aligned cell rectangles (ix0, iy0, ix1, iy1), ends exclusive.

    Runs of each row are merged with identical runs of the rows above, so a
    patch becomes a few rectangles rather than one box per cell.
    """
    padded = np.zeros((mask.shape[0], mask.shape[1] + 2), np.int8)
    padded[:, 1:-1] = mask
    edges = np.diff(padded, axis=1)
    open_runs: dict[tuple[int, int], int] = {}
    rects = []
    occupied = mask.any(axis=1)
    # Only rows with runs, or right after them (where runs close), can change anything.
    for iy in np.flatnonzero(occupied | np.concatenate([[False], occupied[:-1]])).tolist():
        starts = np.flatnonzero(edges[iy] == 1)
        ends = np.flatnonzero(edges[iy] == -1)
        runs = set(zip(starts.tolist(), ends.tolist()))
        for run in [r for r in open_runs if r not in runs]:
            rects.append((run[0], open_runs.pop(run), run[1], iy))
        for run in runs:
            open_runs.setdefault(run, iy)
    rects.extend((r[0], y0, r[1], mask.shape[0]) for r, y0 in open_runs.items())
    return sorted(rects)


def _add_box(entity: Any, centre: tuple[float, float, float], size: tuple[float, float, float], yaw: float, rgba: tuple) -> None:
    cube = entity.cubes.add()
    cube.pose.position.x, cube.pose.position.y, cube.pose.position.z = centre
    _set_quaternion(cube.pose.orientation, yaw_quaternion(yaw))
    cube.size.x, cube.size.y, cube.size.z = size
    cube.color.r, cube.color.g, cube.color.b, cube.color.a = rgba


_WALL_RGBA = (0.62, 0.62, 0.66, 1.0)
_LEDGE_RGBA = (0.55, 0.4, 0.25, 1.0)
_BARREL_RGBA = (0.2, 0.6, 0.2, 1.0)
_LAVA_RGBA = (1.0, 0.35, 0.0, 0.9)
_DECOR_RGBA = (0.3, 0.55, 1.0, 0.6)
_WALL_THICKNESS = 0.1  # drawn thickness of a wall segment [m]


class StaticScene:
    """The map's static ground truth as a SceneUpdate: walls, ledges, barrels, lava and decorative patches.

    Built once per map (hundreds of primitives); :meth:`encode` only prepends the timestamp.
    """

    def __init__(self, world: WorldMap) -> None:
        entity = SceneEntity(frame_id=WORLD_FRAME, id="map")
        for segments, height, rgba in ((world.walls, WALL_HEIGHT, _WALL_RGBA), (world.ledges, LEDGE_HEIGHT, _LEDGE_RGBA)):
            for x0, y0, x1, y1 in np.asarray(segments, np.float64).reshape(-1, 4).tolist():
                length = math.hypot(x1 - x0, y1 - y0)
                centre = ((x0 + x1) / 2.0, (y0 + y1) / 2.0, height / 2.0)
                _add_box(entity, centre, (length, _WALL_THICKNESS, height), math.atan2(y1 - y0, x1 - x0), rgba)
        for x, y in np.asarray(world.barrels, np.float64).reshape(-1, 2).tolist():
            cyl = entity.cylinders.add()
            cyl.pose.position.x, cyl.pose.position.y, cyl.pose.position.z = x, y, BARREL_HEIGHT / 2.0
            cyl.pose.orientation.w = 1.0
            cyl.size.x = cyl.size.y = 2.0 * BARREL_RADIUS
            cyl.size.z = BARREL_HEIGHT
            cyl.bottom_scale = cyl.top_scale = 1.0
            cyl.color.r, cyl.color.g, cyl.color.b, cyl.color.a = _BARREL_RGBA
        floor = world.floor
        patches = ((floor == Floor.LAVA, _LAVA_RGBA), ((floor >= Floor.DECOR) & (floor < Floor.ROOM), _DECOR_RGBA))
        for mask, rgba in patches:
            for ix0, iy0, ix1, iy1 in _rectangles(mask):
                centre = ((ix0 + ix1) * GRID_RES / 2.0, (iy0 + iy1) * GRID_RES / 2.0, 0.005)
                _add_box(entity, centre, ((ix1 - ix0) * GRID_RES, (iy1 - iy0) * GRID_RES, 0.01), 0.0, rgba)
        self._fields = entity.SerializeToString()
        self._stamp_key = _field_key(SceneEntity, "timestamp")
        self._entities_key = _field_key(SceneUpdate, "entities")

    def encode(self, t_ns: int) -> bytes:
        stamp = _timestamp_body(t_ns)
        return _length_delimited(self._entities_key, self._stamp_key + _varint(len(stamp)) + stamp + self._fields)


