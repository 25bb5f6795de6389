"""Event layers of the cost map: what the body felt and what moved, on top of what the sensors mapped.

Layered costmaps (Lu, Hershberger & Smart 2014, the ``costmap_2d`` of ROS) keep
one layer per cause and combine them into the cost the planner reads. Three
layers here, all on the :class:`~l2m.pipeline.nav.mapping.GlobalMap` grid:

- **bumper**: a forward that was stopped while the centre scanline showed the
  way clear hit something below the scanline (a barrel, a ledge). The cells of
  the body's front arc at contact, and a barrel-sized disc beyond it, are marked lethal for good: the thing is
  static, and it will not be driven into again. A bump the scanline explains (a
  wall, a monster) is left to the occupancy layer, which forgets monsters.
- **damage**: cells within ``damage_radius`` of where the body was hurt cost
  ``damage_cost`` extra, decaying with time constant ``damage_decay`` (lava
  stays where it is; a monster walks off, so the cost must fade).
- **moving**: a scanline obstacle on a cell the map had seen free, away from
  any mapped obstacle, is something that moves. Cells within ``moving_margin``
  of it cost up to ``moving_cost`` extra, decaying with ``moving_decay``: the
  planner keeps a wider berth than the body's inflation alone, which would put
  the agent exactly at contact distance of a monster. An obstacle that appeared
  this way and has not been seen for ``moving_forget`` steps is forgotten (the
  cell is floor again): the thing has walked off, and a monster mapped in a 1 m
  corridor otherwise sealed it, with the goal behind it, until the agent looked again.

Everything is vectorised over the layer's bounding box; the layers never read
ground truth, only the agent's pose estimate, feedback and observations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np
from l2m.errors import ConfigError

if TYPE_CHECKING:
    from .mapping import EgoMap, GlobalMap


@dataclass(frozen=True)
class LayerConfig:
    """Geometry and costs of the event layers."""

    body_radius: float = 0.25  # the agent's own footprint [m] (a robot knows its body)
    bump_arc_deg: float = 35.0  # the bumper covers the front arc +- this about the heading [deg]
    # The arc alone marks where the body touched, and a barrel is wider than that: a second contact on its
    # flank, or in the gap beside it, was a second bump on the same barrel (tests/test_evaluate.py).
    bump_size: float = 0.3  # a bump also marks a disc of this radius just ahead: what was hit is taken to be a barrel [m]
    damage_radius: float = 0.35  # cells this close to where damage was taken cost more [m]
    damage_cost: float = 40.0  # extra cost of a cell where damage was just taken
    damage_decay: float = 300.0  # time constant of the damage cost [steps]
    moving_margin: float = 0.8  # cells this close to something seen moving cost more [m]
    moving_cost: float = 30.0  # extra cost right at something just seen moving, falling linearly to 0 at the margin
    moving_decay: float = 20.0  # time constant of the moving cost [steps] (a monster walks 0.1 m per step)
    moving_range: float = 4.0  # only obstacles this close to the agent are taken for moving things [m] (monsters chase within 5 m)
    moving_forget: int = 50  # an obstacle that appeared on free floor is forgotten this long after it was last seen [steps]

    def __post_init__(self) -> None:
        values = (self.body_radius, self.bump_size, self.damage_radius, self.damage_decay, self.moving_margin, self.moving_decay, self.moving_range, self.moving_forget)
        if min(values) <= 0 or self.damage_cost < 0 or self.moving_cost < 0 or not 0 < self.bump_arc_deg <= 90:
            raise ConfigError("invalid LayerConfig: radii, margins and decays must be > 0, costs >= 0, bump_arc_deg in (0, 90]")


def _front_arc(pose: tuple[float, float, float], config: LayerConfig, cell_size: float) -> np.ndarray:
    """(K, 2) world xy [m] of points along the body's front arc, just outside it."""
    reach = config.body_radius + 0.5 * cell_size
    n = max(3, int(math.ceil(2 * math.radians(config.bump_arc_deg) * reach / (0.5 * cell_size))) + 1)
    angles = pose[2] + np.radians(np.linspace(-config.bump_arc_deg, config.bump_arc_deg, n))
    return np.stack([pose[0] + reach * np.cos(angles), pose[1] + reach * np.sin(angles)], axis=1)


def mark_bump(gmap: "GlobalMap", pose: tuple[float, float, float], config: LayerConfig) -> None:
    """A forward from ``pose`` (estimated) was stopped by something the scanline did not show: its front arc
    and a disc of ``bump_size`` just beyond the arc, where the thing it hit stands, are lethal."""
    cells = gmap.grid.to_cell(_front_arc(pose, config, gmap.grid.cell_size))
    cells = cells[gmap.grid.contains(cells)]
    gmap.bumped[cells[:, 0], cells[:, 1]] = True
    ahead = config.body_radius + config.bump_size
    window, near = _disc(gmap, (pose[0] + ahead * math.cos(pose[2]), pose[1] + ahead * math.sin(pose[2])), config.bump_size)
    gmap.bumped[window] |= near
    gmap.changed()


def _disc(gmap: "GlobalMap", centre: tuple[float, float], radius: float) -> tuple[tuple[slice, slice], np.ndarray]:
    """(window, mask) of the cells whose centres lie within ``radius`` [m] of ``centre`` (world xy [m])."""
    r0, c0, r1, c1 = gmap.grid.window(centre, radius)
    rows, cols = np.mgrid[r0:r1, c0:c1]
    xy = gmap.grid.to_world(np.stack([rows, cols], axis=-1))
    return (slice(r0, r1), slice(c0, c1)), np.hypot(xy[..., 0] - centre[0], xy[..., 1] - centre[1]) <= radius


def mark_damage(gmap: "GlobalMap", pose: tuple[float, float, float], config: LayerConfig) -> None:
    """Damage was taken at ``pose`` (estimated): the cells around it become costly, from now on decaying."""
    window, near = _disc(gmap, pose[:2], config.damage_radius)
    gmap.hurt_step[window][near] = gmap.step
    gmap.changed()


def mark_moving(gmap: "GlobalMap", ego: "EgoMap") -> None:
    """Before ``ego`` is blended in: its obstacles on cells seen free, away from mapped obstacles and within
    ``moving_range`` of the agent, are moving things."""
    win = ego.window
    was_free = gmap.known[win] & (gmap.occupancy[win] < 0.1)
    appeared = ego.obstacle & was_free
    if not appeared.any():
        return
    # Only near the agent (the ego window is centred on it): far readings scatter off walls by depth noise and
    # pose error, and 93 % of the marks beyond were walls (82 % of those 6-10 m away), which forget_moving would erase.
    h, w = appeared.shape
    rows, cols = np.ogrid[:h, :w]
    reach = gmap.config.layers.moving_range / gmap.grid.cell_size
    appeared &= (rows - h // 2) ** 2 + (cols - w // 2) ** 2 <= reach * reach
    static = gmap.known[win] & (gmap.occupancy[win] >= gmap.config.obstacle_threshold)
    near_static = cv2.dilate(static.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    gmap.moving_step[win][appeared & ~near_static] = gmap.step


def forget_moving(gmap: "GlobalMap") -> None:
    """Obstacles that appeared on free floor (see :func:`mark_moving`) and were last seen ``moving_forget`` steps
    ago or more are floor again, and no longer marked as moving."""
    stale = (gmap.moving_step > -1e8) & (gmap.obstacle_step <= gmap.step - gmap.config.layers.moving_forget)
    if stale.any():
        gmap.occupancy[stale] = 0.0
        gmap.moving_step[stale] = -1e9
        gmap.changed()


def _decayed(steps: np.ndarray, now: int, decay: float, pad: int) -> tuple[tuple[slice, slice], np.ndarray] | None:
    """(window, factor): exp(-age / decay) of the cells marked within 5 time constants, on their bounding box
    grown by ``pad`` cells (0 outside the marked cells); None when nothing is recent."""
    recent = steps >= now - 5.0 * decay
    rows = np.flatnonzero(recent.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(recent.any(axis=0))
    win = (
        slice(max(rows[0] - pad, 0), min(rows[-1] + pad + 1, steps.shape[0])),
        slice(max(cols[0] - pad, 0), min(cols[-1] + pad + 1, steps.shape[1])),
    )
    factor = np.where(recent[win], np.exp(-(now - steps[win]) / decay), 0.0).astype(np.float32)
    return win, factor


def add_layers(cost: np.ndarray, gmap: "GlobalMap", window: tuple[slice, slice]) -> np.ndarray:
    """In place on ``cost`` (the fused sensor cost of ``window`` of the map): the bumper's lethal cells, the
    decaying damage and moving costs."""
    config = gmap.config.layers
    size = gmap.grid.cell_size
    damage = _decayed(gmap.hurt_step[window], gmap.step, config.damage_decay, 0)
    if damage is not None:
        win, factor = damage
        cost[win] += (config.damage_cost * factor).astype(np.float32)
    margin = config.moving_margin / size
    moving = _decayed(gmap.moving_step[window], gmap.step, config.moving_decay, int(math.ceil(margin)) + 1)
    if moving is not None:
        win, factor = moving
        # Cost falls linearly from the moving cell to the margin: a grey dilation of factor * (1 - d / margin).
        seen = factor > 0
        dist = cv2.distanceTransform((~seen).astype(np.uint8), cv2.DIST_L2, 5)
        nearest = cv2.dilate(factor, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * int(margin) + 1,) * 2))
        ramp = np.clip(1.0 - dist / margin, 0.0, 1.0) * nearest
        cost[win] += (config.moving_cost * ramp).astype(np.float32)
    cost[gmap.bumped[window]] = np.inf
    return cost
