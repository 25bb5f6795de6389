"""First-person RGB-D rendering by ray casting, with per-pixel ground truth.

One compiled pass per frame (numba; the first call in a fresh checkout compiles
it in a few seconds and caches the machine code next to this file):

1. Cull the wall and ledge segments to the view cone (three half-plane tests),
   clip them to a near plane and project their ends to image columns. Along a
   straight segment, 1/Z is affine in the image column, so each segment is
   rasterised over the columns it spans and the nearest one per column wins.
   This is the ray-segment intersection of every column ray, in the form with
   the least arithmetic.
2. Every pixel row below the horizon sees the floor at ``Z = h / tan(row angle)``
   and every row above sees the ceiling; a pixel shows the wall iff its column's
   wall is nearer than its row's floor/ceiling point (walls run floor to ceiling).
   Floor pixels are back-projected to world XY and look up a pre-coloured floor
   raster (room floors with 0.5 m tiles, lava, decor) and ground-truth navigability.
3. Low ledges draw over the floor up to their top edge; barrels and monsters are
   billboards, painted far to near with a per-pixel depth test.
4. Colour indices (5 bits) and distance shades (3 bits) make one byte per pixel,
   turned into RGB by one 256-entry table lookup, as Doom's COLORMAP does.

Depth is the horizontal range ``Z * sqrt(1 + tan^2)`` (see ``sim.camera``).
Why compiled: the same steps as whole-array numpy operations took 0.21 ms a
frame at 96x72 (map 1, 10 monsters), almost all of it the fixed cost of ~100
small numpy calls; the compiled loop takes 0.03 ms (both measured in one run).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .camera import PinholeCamera
from .palette import BARREL, CEILING, DECOR, FLOOR, LAVA, LEDGE, MONSTER, N_COLOURS, N_SHADES, SHADE_DISTANCE, WALL
from .world import (
    BARREL_HEIGHT,
    BARREL_RADIUS,
    GRID_RES,
    LEDGE_HEIGHT,
    MONSTER_HEIGHT,
    MONSTER_RADIUS,
    N_DECOR,
    N_FLOOR_COLOURS,
    WALL_HEIGHT,
    Floor,
    WorldMap,
)

TILE = 0.5  # m, floor tile size (alternating shade)
NEAR = 0.05  # m, near clipping plane
COLOUR_BITS = 5  # colour index bits of a pixel byte; the top 3 bits are the shade


def floor_colours(floor: np.ndarray) -> np.ndarray:
    """Floor raster -> colour index of every cell: its material's colour, +1 on odd 0.5 m tiles."""
    lut = np.full(256, FLOOR, dtype=np.uint8)
    lut[Floor.LAVA] = LAVA
    for k in range(N_DECOR):
        lut[Floor.DECOR + k] = DECOR + 2 * k
    for k in range(N_FLOOR_COLOURS):
        lut[Floor.ROOM + k] = FLOOR + 2 * k
    per_tile = int(round(TILE / GRID_RES))
    ys, xs = np.indices(floor.shape)
    parity = ((ys // per_tile + xs // per_tile) & 1).astype(np.uint8)
    return lut[floor] + parity


class Renderer:
    """Renders one map through one camera. Build once per map; call :meth:`render` per step."""

    def __init__(self, world: WorldMap, camera: PinholeCamera, max_depth: float = 30.0) -> None:
        if N_COLOURS > 1 << COLOUR_BITS:
            raise ValueError(f"{N_COLOURS} colours do not fit in {COLOUR_BITS} bits")
        self.world = world
        self.camera = camera
        self.max_depth = float(max_depth)
        self._tx = camera.column_tangents().astype(np.float64)  # (W,)
        ty = camera.row_tangents()  # (H,)
        self._range_scale = np.sqrt(1.0 + self._tx**2)  # range = Z * scale
        below, above = ty > 1e-6, ty < -1e-6
        with np.errstate(divide="ignore"):
            z_floor = np.where(below, camera.mount_height / np.where(below, ty, 1.0), np.inf)
            z_ceil = np.where(above, (WALL_HEIGHT - camera.mount_height) / np.where(above, -ty, 1.0), np.inf)
        # Floor rows farther than max_depth are left to the walls, which always close the map.
        floor_rows = below & (z_floor <= self.max_depth)
        self._floor_row0 = int(np.argmax(floor_rows)) if floor_rows.any() else camera.height
        # Each row's perpendicular depth to the floor (floor rows) or the ceiling (rows above the horizon),
        # rounded to float32 as the depth image stores it, so a floor pixel's depth and its raster cell agree.
        self._z_plane = np.where(floor_rows, z_floor, np.where(above, z_ceil, np.inf)).astype(np.float32).astype(np.float64)

        # Walls, then ledges, in one table: one pass finds the nearest of each per column.
        self._segments = np.concatenate([world.walls, world.ledges]).astype(np.float64).reshape(-1, 4)
        self._n_walls = len(world.walls)
        self._seg_colour = world.wall_colour.astype(np.uint8) + WALL
        # Floor rasters padded by the farthest floor point we cast, so lookups need no clamping.
        reach = self.max_depth * float(np.sqrt(1.0 + self._tx.max() ** 2)) + 1.0
        self._pad = int(math.ceil(reach / GRID_RES))
        self._floor_colour = np.pad(floor_colours(world.floor), self._pad, constant_values=CEILING).ravel()
        self._nav = np.pad(world.navigable, self._pad, constant_values=False).ravel()
        self._grid_w = world.floor.shape[1] + 2 * self._pad
        self._lut = np.ascontiguousarray(world.palette.reshape(N_SHADES * N_COLOURS, 3)[self._lut_order()])  # (256, 3)
        self._barrels = np.ascontiguousarray(world.barrels, np.float64).reshape(-1, 2)
        tmax = float(abs(self._tx).max()) + 1e-3  # the view cone's half-width, with a margin
        shade_scale = (N_SHADES - 1) / SHADE_DISTANCE
        self._optics = np.array([camera.fx, camera.fy, camera.cx, camera.cy, camera.mount_height, self.max_depth, tmax, shade_scale])

    @staticmethod
    def _lut_order() -> np.ndarray:
        """Byte value (shade << COLOUR_BITS | colour) -> row of the (shade, colour) palette."""
        byte = np.arange(256)
        shade, colour = byte >> COLOUR_BITS, byte & ((1 << COLOUR_BITS) - 1)
        return np.minimum(shade, N_SHADES - 1) * N_COLOURS + np.minimum(colour, N_COLOURS - 1)

    def render(self, pose: tuple[float, float, float], monsters: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Render at agent pose (x, y, theta) with monsters at (M, 2).

        Returns rgb (H, W, 3) uint8, noiseless range depth (H, W) float32 [m], and
        ground-truth navigability (H, W) bool.
        """
        px, py, th = pose
        view = np.array([px, py, math.cos(th), math.sin(th)])
        return _cast(
            view, self._segments, self._n_walls, self._seg_colour, self._tx, self._z_plane, self._floor_row0, self._optics,
            self._pad, self._grid_w, self._floor_colour, self._nav, self._range_scale, self._lut,
            self._barrels, np.asarray(monsters, np.float64).reshape(-1, 2),
        )


@numba.njit(cache=True)
def _cast(view, segments, n_walls, seg_colour, tx, z_plane, floor_row0, optics, pad, grid_w, floor_colour, nav_raster, range_scale, lut, barrels, monsters):
    """The whole frame, column by column: see the module docstring for the steps.

    view: (x, y, cos theta, sin theta) of the camera; optics: fx, fy, cx, cy,
    mount height, max depth, tan of the half field of view (+ margin), shade scale.
    """
    px, py, c, s = view[0], view[1], view[2], view[3]
    fx, fy, cx, cy, mount, max_depth, tmax, shade_scale = optics[0], optics[1], optics[2], optics[3], optics[4], optics[5], optics[6], optics[7]
    w, h = tx.shape[0], z_plane.shape[0]

    # 1. nearest wall and ledge per column: each segment in the view cone, clipped to the near plane,
    # covers the columns between its projected ends, where its inverse depth is affine in the column
    wall_inv = np.zeros(w)
    wall_seg = np.full(w, -1, np.int64)
    ledge_inv = np.zeros(w)
    for k in range(segments.shape[0]):
        xa, ya = segments[k, 0] - px, segments[k, 1] - py
        xb, yb = segments[k, 2] - px, segments[k, 3] - py
        fa, la = xa * c + ya * s, xa * s - ya * c  # forward, lateral (right positive)
        fb, lb = xb * c + yb * s, xb * s - yb * c
        if (fa <= NEAR and fb <= NEAR) or (la > tmax * fa and lb > tmax * fb) or (la < -tmax * fa and lb < -tmax * fb):
            continue
        if fa < NEAR:
            t = (NEAR - fa) / (fb - fa)
            fa, la = NEAR, la + t * (lb - la)
        elif fb < NEAR:
            t = (NEAR - fb) / (fa - fb)
            fb, lb = NEAR, lb + t * (la - lb)
        ua, ub = cx + fx * la / fa, cx + fx * lb / fb
        ia, ib = 1.0 / fa, 1.0 / fb
        span = ub - ua
        slope = (ib - ia) / span if abs(span) > 1e-6 else 0.0  # an edge-on segment covers no column
        # the columns whose centre u = j + 0.5 lies in [min(ua, ub), max(ua, ub))
        j0 = int(math.ceil(max(min(ua, ub) - 0.5, 0.0)))
        j1 = int(math.ceil(min(max(ua, ub) - 0.5, w)))
        for j in range(j0, j1):
            inv = ia + slope * (j + 0.5 - ua)
            if k < n_walls:
                if inv > wall_inv[j]:  # ties go to the first segment
                    wall_inv[j], wall_seg[j] = inv, k
            elif inv > ledge_inv[j]:
                ledge_inv[j] = inv

    # 2. walls against the floor/ceiling plane of each row; floor pixels look up the floor rasters
    zimg = np.empty((h, w), np.float32)
    colour = np.empty((h, w), np.uint8)
    nav = np.zeros((h, w), np.bool_)
    z_wall = np.empty(w)
    wall_colour = np.empty(w, np.uint8)
    far_wall = 0.0
    origin = pad * GRID_RES
    for j in range(w):
        z_wall[j] = min(1.0 / wall_inv[j], 4.0 * max_depth) if wall_inv[j] > 0.0 else 4.0 * max_depth
        wall_colour[j] = seg_colour[wall_seg[j]] if wall_seg[j] >= 0 else CEILING
        far_wall = max(far_wall, z_wall[j])
        dx, dy = c + tx[j] * s, s - tx[j] * c  # the column's ray, unit forward component
        for i in range(h):
            zp = z_plane[i]
            if z_wall[j] < zp:
                zimg[i, j], colour[i, j] = z_wall[j], wall_colour[j]
            elif i >= floor_row0:
                cell = int((py + origin + zp * dy) * (1.0 / GRID_RES)) * grid_w + int((px + origin + zp * dx) * (1.0 / GRID_RES))
                zimg[i, j], colour[i, j], nav[i, j] = zp, floor_colour[cell], nav_raster[cell]
            else:
                zimg[i, j], colour[i, j] = zp, CEILING

        # 3a. the nearest low ledge face, drawn over what is behind it up to its top edge
        if ledge_inv[j] > 0.0:
            z_ledge = 1.0 / ledge_inv[j]
            top = cy + fy * (mount - LEDGE_HEIGHT) / z_ledge
            for i in range(h):
                if i + 0.5 >= top and z_ledge < zimg[i, j]:
                    zimg[i, j], colour[i, j], nav[i, j] = z_ledge, LEDGE, False

    # 3b. barrels and monsters: upright cylinders in view and not wholly behind walls, painted far to near
    n_b = barrels.shape[0]
    n = n_b + monsters.shape[0]
    obj = np.empty((n, 6))  # forward, lateral, radius, height, first column, last column + 1
    body = np.empty(n, np.uint8)
    order_key = np.empty(n)
    count = 0
    for q in range(n):
        ox, oy = (barrels[q, 0], barrels[q, 1]) if q < n_b else (monsters[q - n_b, 0], monsters[q - n_b, 1])
        rx, ry = ox - px, oy - py
        f, lat = rx * c + ry * s, rx * s - ry * c
        if not (f > 0.15 and abs(lat) < tmax * f + MONSTER_RADIUS and f < min(max_depth, far_wall + MONSTER_RADIUS)):
            continue
        radius = BARREL_RADIUS if q < n_b else MONSTER_RADIUS
        zn = max(f - radius, NEAR)  # its nearest surface
        uc, half = cx + fx * lat / f, fx * radius / zn
        c0 = int(min(max(math.floor(uc - half + 0.5), 0.0), w))
        c1 = int(min(max(math.floor(uc + half + 0.5), 0.0), w))
        behind_walls = True
        for j in range(c0, c1):
            if zn < z_wall[j]:
                behind_walls = False
        if behind_walls:
            continue
        obj[count, 0], obj[count, 1], obj[count, 2] = f, lat, radius
        obj[count, 3], obj[count, 4], obj[count, 5] = BARREL_HEIGHT if q < n_b else MONSTER_HEIGHT, c0, c1
        body[count] = BARREL if q < n_b else MONSTER
        order_key[count] = -f
        count += 1
    for q in np.argsort(order_key[:count], kind="mergesort"):
        f, lat, radius, height = obj[q, 0], obj[q, 1], obj[q, 2], obj[q, 3]
        zn = max(f - radius, NEAR)
        uc, half = cx + fx * lat / f, fx * radius / zn
        top, bottom = cy + fy * (mount - height) / zn, cy + fy * mount / zn
        r0, r1 = max(int(math.floor(top + 0.5)), 0), min(int(math.floor(bottom + 0.5)), h)
        # a band of the second colour: a barrel's hoop, a monster's eyes
        band_top, band_bottom = (0.55, 0.7) if body[q] == BARREL else (0.12, 0.22)
        for j in range(int(obj[q, 4]), int(obj[q, 5])):
            x = min(max((j + 0.5 - uc) / half, -1.0), 1.0)
            zc = np.float32(f - radius * math.sqrt(1.0 - x * x))  # nearest in the middle, f at the rims
            for i in range(r0, r1):
                if zc < zimg[i, j]:
                    rel = (i + 0.5 - top) / max(bottom - top, 1e-3)
                    zimg[i, j], nav[i, j] = zc, False
                    colour[i, j] = body[q] + 1 if band_top <= rel < band_bottom else body[q]

    # 4. range depth, and one byte per pixel (shade << 5 | colour) looked up in the palette
    depth = np.empty((h, w), np.float32)
    rgb = np.empty((h, w, 3), np.uint8)
    for i in range(h):
        for j in range(w):
            d = min(zimg[i, j] * range_scale[j], max_depth)
            depth[i, j] = d
            # ranges beyond SHADE_DISTANCE keep the darkest shade (a shade of 8 would wrap to the brightest)
            byte = min(int(d * shade_scale), N_SHADES - 1) << COLOUR_BITS | colour[i, j]
            rgb[i, j, 0], rgb[i, j, 1], rgb[i, j, 2] = lut[byte, 0], lut[byte, 1], lut[byte, 2]
    return rgb, depth, nav
