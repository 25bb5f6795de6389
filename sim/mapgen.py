"""Maps from a seed: irregular rooms joined by narrow hallways, with obstacles, hazards and monsters.

The generator is the stand-in for the paper's Oblige-made Doom maps. Everything is
drawn from one ``numpy`` generator seeded with the map seed, so a seed always gives
the same map. Layout, in order:

1. A grid of room slots covers a 40-80 m square-ish area. Each slot holds a room:
   a rectangle, sometimes cut into an L, sometimes with notches in its walls.
2. A random spanning tree over neighbouring slots (plus a few extra edges, so some
   rooms have two ways in) is carved as narrow L-shaped hallways, 1-1.75 m wide.
3. Pillars (tall) stand in big rooms; barrels and low ledges (below the camera)
   stand away from doorways, spaced so they never cut a room off.
4. Floor patches: decorative rugs and puddles (harmless), and lava (20 damage a
   step). Half the maps are *hazard-dense*: lava and monsters crowd the rooms
   around the start. The rest keep the start area nearly clear.
5. The start pose, the monsters' spawn points, and a navigation goal 8-18 m away
   that can be reached without damage while the shortest path ignoring hazards
   crosses lava (a lava patch is laid on that path when none lies there).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pyastar2d

from .palette import make_palette
from .world import (
    AGENT_RADIUS,
    BARREL_RADIUS,
    GRID_RES,
    MONSTER_RADIUS,
    N_DECOR,
    N_FLOOR_COLOURS,
    N_WALL_COLOURS,
    Floor,
    WorldMap,
)

DENSITY_RADIUS = 10.0  # m, hazard density is measured within this distance of the start
DENSE_THRESHOLD = 0.06  # hazard_density at or above this makes a map hazard-dense
SNAP = 0.25  # m, room and hallway coordinates are multiples of this


def generate_map(seed: int) -> WorldMap:
    """Generate the map for ``seed`` (any non-negative integer)."""
    if seed < 0:
        raise ValueError(f"map seed must be >= 0, got {seed}")
    rng = np.random.default_rng([seed, 20200426])
    width_m = _snap(rng.uniform(40.0, 80.0))
    height_m = _snap(rng.uniform(40.0, 80.0))
    gw, gh = _cells(width_m), _cells(height_m)

    free = np.zeros((gh, gw), dtype=bool)
    region = np.full((gh, gw), -1, dtype=np.int16)  # room index, or -2 for hallways
    rooms, anchors = _carve_rooms(rng, free, region, width_m, height_m)
    hallway = _carve_hallways(rng, free, region, anchors, width_m, height_m)
    _add_pillars(rng, free, rooms, hallway)
    floor = _paint_room_floors(rng, free, region, len(rooms))

    clearance = _distance_m(free)
    blocked = np.zeros_like(free)  # barrels and ledges, for spacing and passability
    barrels, ledges = _place_obstacles(rng, free, clearance, hallway, blocked)
    passable = passable_cells(free, blocked)

    dense = bool(rng.random() < 0.5)
    start = _pick_start(rng, rooms, passable)
    room_floor = floor.copy()
    _paint_decor(rng, floor, free, rooms)
    _paint_lava(rng, floor, free, rooms, start, dense)
    _clear_lava_near(floor, room_floor, start[:2], radius=1.5)
    _open_lava_ring(floor, room_floor, passable, start)
    nav_goal = _pick_nav_goal(rng, floor, passable, start)
    monsters = _place_monsters(rng, rooms, passable, floor, start, dense)
    return assemble_world(seed, free, region, floor, blocked, barrels, ledges, start, nav_goal, monsters, rooms, rng)


def passable_cells(free: np.ndarray, blocked: np.ndarray) -> np.ndarray:
    """Cells where the agent's centre fits: at least AGENT_RADIUS from walls, barrels and ledges."""
    return _distance_m(free & ~blocked) >= AGENT_RADIUS


def assemble_world(
    seed: int,
    free: np.ndarray,
    region: np.ndarray,
    floor: np.ndarray,
    blocked: np.ndarray,
    barrels: np.ndarray,
    ledges: np.ndarray,
    start: tuple[float, float, float],
    nav_goal: tuple[float, float],
    monsters: np.ndarray,
    rooms: list,
    rng: np.random.Generator,
) -> WorldMap:
    """Finish a map from its rasters: ground-truth navigability, wall segments, palette, hazard density.

    free: (H, W) bool floor cells (not wall or pillar); region: (H, W) int16 room index
    per free cell (-2 hallway); floor: (H, W) uint8 Floor values; blocked: (H, W) bool
    cells under barrels and ledges.
    """
    passable = passable_cells(free, blocked)
    lava = floor == Floor.LAVA
    standable = passable & ~lava  # centre positions the body can take without damage
    reach = cv2.dilate(standable.astype(np.uint8), _disc(AGENT_RADIUS)).astype(bool)
    navigable = free & ~blocked & ~lava & reach
    walls, wall_colour = _extract_walls(free, region, rng.integers(0, N_WALL_COLOURS, size=len(rooms) + 1))
    h, w = free.shape
    world = WorldMap(
        seed=seed,
        size=(w * GRID_RES, h * GRID_RES),
        walls=walls,
        wall_colour=wall_colour,
        ledges=np.asarray(ledges, np.float32).reshape(-1, 4),
        barrels=np.asarray(barrels, np.float32).reshape(-1, 2),
        floor=floor,
        navigable=navigable,
        passable=passable,
        start=start,
        nav_goal=nav_goal,
        monster_spawns=np.asarray(monsters, np.float32).reshape(-1, 2),
        palette=make_palette(rng),
        hazard_density=0.0,
        rooms=np.asarray(rooms, dtype=np.float32).reshape(-1, 4),
    )
    object.__setattr__(world, "hazard_density", hazard_density(world))
    return world


def hazard_density(world: WorldMap) -> float:
    """Hazard concentration around the start: the lava fraction of the floor within
    DENSITY_RADIUS of the start, plus 0.02 per monster spawning within that radius."""
    x0, y0 = world.start[0], world.start[1]
    h, w = world.floor.shape
    ys, xs = np.ogrid[0:h, 0:w]
    near = ((xs + 0.5) * GRID_RES - x0) ** 2 + ((ys + 0.5) * GRID_RES - y0) ** 2 <= DENSITY_RADIUS**2
    floor_near = near & (world.floor != Floor.SOLID)
    lava_frac = float((floor_near & (world.floor == Floor.LAVA)).sum()) / max(1, int(floor_near.sum()))
    spawns = world.monster_spawns
    n_near = int((np.hypot(spawns[:, 0] - x0, spawns[:, 1] - y0) <= DENSITY_RADIUS).sum()) if len(spawns) else 0
    return lava_frac + 0.02 * n_near


def hazard_split(world: WorldMap) -> str:
    """"dense" or "sparse": the paper's split of test maps by hazards near the start."""
    return "dense" if world.hazard_density >= DENSE_THRESHOLD else "sparse"


# --- layout -----------------------------------------------------------------------


def _snap(v: float) -> float:
    return round(v / SNAP) * SNAP


def _cells(v: float) -> int:
    return int(round(v / GRID_RES))


def _disc(radius_m: float) -> np.ndarray:
    r = max(1, int(math.ceil(radius_m / GRID_RES)))
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def _distance_m(free: np.ndarray) -> np.ndarray:
    """Distance from each free cell to the nearest non-free cell [m]."""
    return cv2.distanceTransform(free.astype(np.uint8), cv2.DIST_L2, 5) * GRID_RES


def _fill_rect(grid: np.ndarray, x0: float, y0: float, x1: float, y1: float, value) -> None:
    grid[_cells(y0) : _cells(y1), _cells(x0) : _cells(x1)] = value


def _carve_rooms(rng, free, region, width_m, height_m):
    nx = max(3, int(round(width_m / 13.0)))
    ny = max(3, int(round(height_m / 13.0)))
    slot_w, slot_h = width_m / nx, height_m / ny
    rooms, anchors = [], {}
    for j in range(ny):
        for i in range(nx):
            k = len(rooms)
            rw = _snap(max(5.0, rng.uniform(0.55, 0.9) * slot_w))
            rh = _snap(max(5.0, rng.uniform(0.55, 0.9) * slot_h))
            x0 = _snap(i * slot_w + rng.uniform(0.5, max(0.6, slot_w - rw - 0.5)))
            y0 = _snap(j * slot_h + rng.uniform(0.5, max(0.6, slot_h - rh - 0.5)))
            x1, y1 = min(x0 + rw, width_m - 0.5), min(y0 + rh, height_m - 0.5)
            _fill_rect(free, x0, y0, x1, y1, True)
            _fill_rect(region, x0, y0, x1, y1, k)
            keep = (x0 + x1) / 2, (y0 + y1) / 2
            if rng.random() < 0.4:  # L-shape: cut one corner away
                cw, ch = _snap(rng.uniform(0.3, 0.45) * (x1 - x0)), _snap(rng.uniform(0.3, 0.45) * (y1 - y0))
                right, top = rng.random() < 0.5, rng.random() < 0.5
                cx0 = x1 - cw if right else x0
                cy0 = y1 - ch if top else y0
                _fill_rect(free, cx0, cy0, cx0 + cw, cy0 + ch, False)
                _fill_rect(region, cx0, cy0, cx0 + cw, cy0 + ch, -1)
                # the hallways start from the quadrant opposite the cut, which is always free
                keep = (x0 + x1) / 2 + (-0.2 if right else 0.2) * (x1 - x0), (y0 + y1) / 2 + (-0.2 if top else 0.2) * (y1 - y0)
            for _ in range(rng.integers(0, 3)):  # notches: shallow bites out of a wall
                depth, span = _snap(rng.uniform(0.5, 1.25)), _snap(rng.uniform(1.0, 3.0))
                side = rng.integers(0, 4)
                if side < 2:
                    nx0 = _snap(rng.uniform(x0 + 1.0, max(x0 + 1.1, x1 - span - 1.0)))
                    ny0 = y0 if side == 0 else y1 - depth
                    _fill_rect(free, nx0, ny0, nx0 + span, ny0 + depth, False)
                    _fill_rect(region, nx0, ny0, nx0 + span, ny0 + depth, -1)
                else:
                    ny0 = _snap(rng.uniform(y0 + 1.0, max(y0 + 1.1, y1 - span - 1.0)))
                    nx0 = x0 if side == 2 else x1 - depth
                    _fill_rect(free, nx0, ny0, nx0 + depth, ny0 + span, False)
                    _fill_rect(region, nx0, ny0, nx0 + depth, ny0 + span, -1)
            rooms.append((x0, y0, x1, y1))
            anchors[(i, j)] = (k, _snap(keep[0]), _snap(keep[1]))
    return rooms, anchors


def _carve_hallways(rng, free, region, anchors, width_m, height_m):
    """Join neighbouring rooms by a random spanning tree of L-shaped hallways, plus a few loops."""
    slots = sorted(anchors)
    edges = [(a, b) for a in slots for b in slots if b in ((a[0] + 1, a[1]), (a[0], a[1] + 1))]
    order = rng.permutation(len(edges))
    parent = {s: s for s in slots}

    def root(s):
        while parent[s] != s:
            parent[s] = parent[parent[s]]
            s = parent[s]
        return s

    hallway = np.zeros_like(free)
    for e in order:
        a, b = edges[e]
        ra, rb = root(a), root(b)
        if ra == rb and rng.random() > 0.15:
            continue
        parent[ra] = rb
        _, ax, ay = anchors[a]
        _, bx, by = anchors[b]
        half = _snap(rng.uniform(1.0, 1.75)) / 2
        if rng.random() < 0.5:  # horizontal leg first, then vertical
            legs = [(min(ax, bx) - half, ay - half, max(ax, bx) + half, ay + half), (bx - half, min(ay, by) - half, bx + half, max(ay, by) + half)]
        else:
            legs = [(ax - half, min(ay, by) - half, ax + half, max(ay, by) + half), (min(ax, bx) - half, by - half, max(ax, bx) + half, by + half)]
        for x0, y0, x1, y1 in legs:
            x0, y0 = max(x0, 0.5), max(y0, 0.5)
            x1, y1 = min(x1, width_m - 0.5), min(y1, height_m - 0.5)
            sub = np.s_[_cells(y0) : _cells(y1), _cells(x0) : _cells(x1)]
            hallway[sub] |= ~free[sub]  # only the part outside the rooms is hallway
            region[sub] = np.where(free[sub], region[sub], -2)
            free[sub] = True
    return hallway


def _add_pillars(rng, free, rooms, hallway):
    near_hall = cv2.dilate(hallway.astype(np.uint8), _disc(2.0)).astype(bool)
    for x0, y0, x1, y1 in rooms:
        if (x1 - x0) * (y1 - y0) < 60.0:
            continue
        for _ in range(rng.integers(0, 4)):
            size = _snap(rng.uniform(0.5, 1.0))
            px, py = _snap(rng.uniform(x0 + 2.0, x1 - 2.0 - size)), _snap(rng.uniform(y0 + 2.0, y1 - 2.0 - size))
            window = np.s_[_cells(py - 1.5) : _cells(py + size + 1.5), _cells(px - 1.5) : _cells(px + size + 1.5)]
            if free[window].all() and not near_hall[window].any():
                _fill_rect(free, px, py, px + size, py + size, False)


def _paint_room_floors(rng, free, region, n_rooms):
    colour_of_room = rng.integers(0, N_FLOOR_COLOURS, size=n_rooms + 1)  # last entry: hallways
    floor = np.full(free.shape, Floor.SOLID, dtype=np.uint8)
    lut = (Floor.ROOM + colour_of_room).astype(np.uint8)
    floor[free] = lut[np.where(region[free] >= 0, region[free], n_rooms)]
    return floor


def _place_obstacles(rng, free, clearance, hallway, blocked):
    """Barrels and ledges inside rooms, at least 1 m from walls, doorways and each other."""
    near_hall = cv2.dilate(hallway.astype(np.uint8), _disc(2.0)).astype(bool)
    spacing = np.zeros_like(free)
    ok = (clearance >= 1.3) & ~near_hall
    candidates = np.flatnonzero(ok)
    barrels, ledges = [], []
    if len(candidates) == 0:
        return np.zeros((0, 2), np.float32), np.zeros((0, 4), np.float32)
    n_barrels = int(len(candidates) * GRID_RES**2 / 18.0)  # about one per 18 m^2 of open floor
    n_ledges = int(len(candidates) * GRID_RES**2 / 60.0)
    h, w = free.shape
    reach = _cells(3.5 / 2 + 0.1 + 1.0) + 2  # cells: the largest footprint plus its spacing
    disc = _disc(1.0)
    for kind in ["ledge"] * n_ledges + ["barrel"] * n_barrels:
        idx = candidates[rng.integers(0, len(candidates))]
        cy, cx = divmod(int(idx), w)
        x, y = (cx + 0.5) * GRID_RES, (cy + 0.5) * GRID_RES
        # Work in a window around the object: the same pixels as on the whole map, far cheaper.
        y0, x0 = max(cy - reach, 0), max(cx - reach, 0)
        win = np.s_[y0 : min(cy + reach, h), x0 : min(cx + reach, w)]
        footprint = np.zeros(blocked[win].shape, np.uint8)
        if kind == "barrel":
            cv2.circle(footprint, (cx - x0, cy - y0), _cells(BARREL_RADIUS), 1, -1)
        else:
            length = rng.uniform(1.5, 3.5)
            if clearance[cy, cx] < length / 2 + 1.0:
                continue
            horizontal = rng.random() < 0.5
            hx, hy = (length / 2, 0.1) if horizontal else (0.1, length / 2)
            footprint[_cells(y - hy) - y0 : _cells(y + hy) - y0, _cells(x - hx) - x0 : _cells(x + hx) - x0] = 1
        mask = footprint.astype(bool)
        if (mask & spacing[win]).any():
            continue
        blocked[win] |= mask
        spacing[win] |= cv2.dilate(footprint, disc).astype(bool)
        if kind == "barrel":
            barrels.append((x, y))
        else:
            ledges.extend(_box_outline(x - hx, y - hy, x + hx, y + hy))
    return np.asarray(barrels, np.float32).reshape(-1, 2), np.asarray(ledges, np.float32).reshape(-1, 4)


def _box_outline(x0, y0, x1, y1):
    return [(x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0)]


def _random_cell(rng, mask):
    idx = np.flatnonzero(mask)
    cy, cx = divmod(int(idx[rng.integers(0, len(idx))]), mask.shape[1])
    return (cx + 0.5) * GRID_RES, (cy + 0.5) * GRID_RES


def _pick_start(rng, rooms, passable):
    # The start needs elbow room: at least 0.75 m from anything solid.
    roomy = cv2.erode(passable.astype(np.uint8), _disc(0.5)).astype(bool)
    x, y = _random_cell(rng, roomy)
    return (float(x), float(y), float(rng.uniform(-math.pi, math.pi)))


def _rooms_near(rooms, point, radius):
    x, y = point
    out = []
    for k, (x0, y0, x1, y1) in enumerate(rooms):
        dx = max(x0 - x, 0.0, x - x1)
        dy = max(y0 - y, 0.0, y - y1)
        if math.hypot(dx, dy) <= radius:
            out.append(k)
    return out


def _blob(rng, floor, free, cx, cy, size, value):
    """Paint a blob of 1-3 overlapping discs or a rectangle onto free floor."""
    patch = np.zeros(floor.shape, np.uint8)
    if rng.random() < 0.3:
        hw, hh = rng.uniform(0.5, 1.0) * size, rng.uniform(0.5, 1.0) * size
        cv2.rectangle(patch, (_cells(cx - hw), _cells(cy - hh)), (_cells(cx + hw), _cells(cy + hh)), 1, -1)
    else:
        for _ in range(rng.integers(1, 4)):
            ox, oy = rng.uniform(-0.6, 0.6, size=2) * size
            cv2.circle(patch, (_cells(cx + ox), _cells(cy + oy)), max(2, _cells(rng.uniform(0.5, 1.0) * size)), 1, -1)
    floor[(patch > 0) & free] = value


def _paint_decor(rng, floor, free, rooms):
    for x0, y0, x1, y1 in rooms:
        for _ in range(rng.poisson(1.2)):
            value = Floor.DECOR + rng.integers(0, N_DECOR)
            _blob(rng, floor, free, rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(0.6, 1.6), value)


def _paint_lava(rng, floor, free, rooms, start, dense):
    near = set(_rooms_near(rooms, start[:2], 12.0))
    for k, (x0, y0, x1, y1) in enumerate(rooms):
        rate = (2.5 if k in near else 0.8) if dense else (0.0 if k in near else 0.4)
        for _ in range(rng.poisson(rate)):
            _blob(rng, floor, free, rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(0.7, 1.8), Floor.LAVA)
    if dense:  # a ring of pools around the start room, between 3 and 9 m away
        for _ in range(rng.integers(3, 6)):
            a, r = rng.uniform(-math.pi, math.pi), rng.uniform(3.0, 9.0)
            _blob(rng, floor, free, start[0] + r * math.cos(a), start[1] + r * math.sin(a), rng.uniform(0.7, 1.5), Floor.LAVA)


def _clear_lava_near(floor, room_floor, point, radius):
    mask = np.zeros(floor.shape, np.uint8)
    cv2.circle(mask, (_cells(point[0]), _cells(point[1])), _cells(radius), 1, -1)
    clear = (mask > 0) & (floor == Floor.LAVA)
    floor[clear] = room_floor[clear]


def _open_lava_ring(floor, room_floor, passable, start, share=0.5):
    """Lava may crowd the start, never wall it in: remove lava pools, nearest first, until the
    floor reachable from the start without damage is at least ``share`` of all passable floor."""
    lava = (floor == Floor.LAVA).astype(np.uint8)
    n, pools = cv2.connectedComponents(lava, connectivity=8)
    sy, sx = _cells(start[1]), _cells(start[0])
    ys, xs = np.nonzero(lava)
    if n <= 1:
        return
    d2 = np.full(n, np.inf)
    np.minimum.at(d2, pools[ys, xs], (ys - sy) ** 2 + (xs - sx) ** 2)
    total = int(passable.sum())
    for pool in np.argsort(d2)[: n - 1]:
        safe = (passable & (floor != Floor.LAVA)).astype(np.uint8)
        _, comp = cv2.connectedComponents(safe, connectivity=8)
        if (comp == comp[sy, sx]).sum() >= share * total:
            return
        mask = pools == pool
        floor[mask] = room_floor[mask]


def _coarse(mask: np.ndarray) -> np.ndarray:
    """Halve the resolution: a coarse cell is set only if all four of its fine cells are."""
    h, w = mask.shape[0] // 2 * 2, mask.shape[1] // 2 * 2
    return mask[:h, :w].reshape(h // 2, 2, w // 2, 2).all(axis=(1, 3))


def _astar(passable_coarse, lava_coarse, start, goal, lava_ok):
    weights = np.where(passable_coarse, 1.0, np.inf).astype(np.float32)
    if not lava_ok:
        weights[lava_coarse] = np.inf
    return pyastar2d.astar_path(weights, start, goal, allow_diagonal=True)


def _pick_nav_goal(rng, floor, passable, start):
    """A goal 8-18 m from the start, reachable without damage, whose hazard-blind shortest path crosses lava."""
    lava = floor == Floor.LAVA
    pc = _coarse(passable)
    lc = ~_coarse(~lava)  # a coarse cell with any lava counts as lava
    res = 2 * GRID_RES
    to_cell = lambda x, y: (min(int(y / res), pc.shape[0] - 1), min(int(x / res), pc.shape[1] - 1))  # noqa: E731
    s = to_cell(start[0], start[1])
    h, w = pc.shape
    ys, xs = np.mgrid[0:h, 0:w]
    dist = np.hypot((xs + 0.5) * res - start[0], (ys + 0.5) * res - start[1])
    ring = pc & ~lc & (dist >= 8.0) & (dist <= 18.0)
    cand = np.flatnonzero(ring)
    fallback = None
    for idx in cand[rng.permutation(len(cand))[:40]]:
        g = divmod(int(idx), w)
        blind = _astar(pc, lc, s, g, lava_ok=True)
        if blind is None or len(blind) < 8:
            continue
        safe = _astar(pc, lc, s, g, lava_ok=False)
        if safe is None:
            continue
        if lc[blind[:, 0], blind[:, 1]].any():
            return ((g[1] + 0.5) * res, (g[0] + 0.5) * res)
        if fallback is None:
            fallback = (g, blind)
    if fallback is None:
        raise RuntimeError("map generator found no reachable navigation goal")
    # No lava on the way: lay a pool on the hazard-blind path, keeping a safe way round.
    g, blind = fallback
    for frac in (0.5, 0.4, 0.6, 0.3, 0.7):
        py, px = blind[int(frac * (len(blind) - 1))]
        trial = floor.copy()
        mask = np.zeros(floor.shape, np.uint8)
        cv2.circle(mask, (int((px + 0.5) * 2), int((py + 0.5) * 2)), _cells(0.9), 1, -1)
        trial[(mask > 0) & (floor != Floor.SOLID)] = Floor.LAVA
        lt = ~_coarse(trial != Floor.LAVA)
        if not lt[s] and _astar(pc, lt, s, g, lava_ok=False) is not None:
            floor[:] = trial
            break
    return ((g[1] + 0.5) * res, (g[0] + 0.5) * res)


def _place_monsters(rng, rooms, passable, floor, start, dense):
    ok = passable & (floor != Floor.LAVA)
    ok &= _distance_m(passable) >= MONSTER_RADIUS
    h, w = ok.shape
    spawns = []
    near = set(_rooms_near(rooms, start[:2], 12.0))
    for k, (x0, y0, x1, y1) in enumerate(rooms):
        rate = (1.2 if k in near else 0.4) if dense else (0.1 if k in near else 0.35)
        for _ in range(rng.poisson(rate)):
            sub = np.zeros_like(ok)
            sub[_cells(y0) : _cells(y1), _cells(x0) : _cells(x1)] = True
            sub &= ok
            if not sub.any():
                continue
            x, y = _random_cell(rng, sub)
            if math.hypot(x - start[0], y - start[1]) >= 4.0:
                spawns.append((x, y))
    return np.asarray(spawns, np.float32).reshape(-1, 2)


def _extract_walls(free, region, colour_of_region):
    """Wall segments along every free/solid cell edge, merged into runs per room.

    Returns (N, 4) float32 segments and (N,) uint8 palette slots: 2 * colour + side,
    where side 1 marks walls facing along y (drawn a shade darker, as in Doom)."""
    h, w = free.shape
    reg = np.where(region >= 0, region, len(colour_of_region) - 1)
    segs, cols = [], []
    padded = np.pad(free, 1, constant_values=False)
    preg = np.pad(reg, 1, constant_values=0)
    # Horizontal edges: between rows r-1 and r of the padded grid (world y = (r - 1) * res).
    for r in range(1, h + 2):
        a, b = padded[r - 1, 1:-1], padded[r, 1:-1]
        edge = a != b
        if not edge.any():
            continue
        owner = np.where(a, preg[r - 1, 1:-1], preg[r, 1:-1])  # the free side's room
        key = np.where(edge, owner * 2 + a.astype(np.int64), -1)
        for start, stop, k in _runs(key):
            segs.append((start * GRID_RES, (r - 1) * GRID_RES, stop * GRID_RES, (r - 1) * GRID_RES))
            cols.append(2 * colour_of_region[k // 2] + 1)
    # Vertical edges: between columns c-1 and c.
    for c in range(1, w + 2):
        a, b = padded[1:-1, c - 1], padded[1:-1, c]
        edge = a != b
        if not edge.any():
            continue
        owner = np.where(a, preg[1:-1, c - 1], preg[1:-1, c])
        key = np.where(edge, owner * 2 + a.astype(np.int64), -1)
        for start, stop, k in _runs(key):
            segs.append(((c - 1) * GRID_RES, start * GRID_RES, (c - 1) * GRID_RES, stop * GRID_RES))
            cols.append(2 * colour_of_region[k // 2])
    return np.asarray(segs, np.float32), np.asarray(cols, np.uint8)


def _runs(key: np.ndarray):
    """Maximal runs of equal, non-negative values: yields (start, stop, value)."""
    change = np.flatnonzero(np.diff(key) != 0) + 1
    bounds = np.concatenate([[0], change, [len(key)]])
    for s, e in zip(bounds[:-1], bounds[1:]):
        if key[s] >= 0:
            yield int(s), int(e), int(key[s])
