"""First-person RGB-D rendering by vectorised ray casting, with per-pixel ground truth.

One pass per frame, all numpy, in float32:

1. Cull the wall and ledge segments to the view cone (three half-plane tests),
   clip them to a near plane and project their ends to image columns. Along a
   straight segment, 1/Z is affine in the image column, so each segment's inverse
   depth at every pixel column is ``A + B * u``: the nearest segment per column is
   an argmax over a (W, K) table. This is the ray-segment intersection of every
   column ray, written in the form that needs the fewest array passes.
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
"""

from __future__ import annotations

import math

import cv2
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
        h, w = camera.height, camera.width
        self._tx = camera.column_tangents()  # (W,)
        self._u = (np.arange(w) + 0.5).astype(np.float32)  # column centres
        ty = camera.row_tangents()  # (H,)
        self._range_scale = np.sqrt(1.0 + self._tx**2).astype(np.float32)  # range = Z * scale
        below, above = ty > 1e-6, ty < -1e-6
        with np.errstate(divide="ignore"):
            z_floor = np.where(below, camera.mount_height / np.where(below, ty, 1.0), np.inf)
            z_ceil = np.where(above, (WALL_HEIGHT - camera.mount_height) / np.where(above, -ty, 1.0), np.inf)
        # Floor rows farther than max_depth are left to the walls, which always close the map.
        floor_rows = below & (z_floor <= self.max_depth)
        self._floor_rows = slice(int(np.argmax(floor_rows)), h) if floor_rows.any() else slice(h, h)
        self._z_floor_rows = z_floor[self._floor_rows].astype(np.float32)[:, None]  # (F, 1)
        self._z_plane = np.where(floor_rows, z_floor, np.where(above, z_ceil, np.inf)).astype(np.float32)[:, None]
        self._row_centres = (np.arange(h) + 0.5).astype(np.float32)[:, None]
        self._plane_colour = np.full((h, w), CEILING, dtype=np.uint8)

        # Walls, then ledges, in one table: one pass finds the nearest of each per column.
        self._segments = np.concatenate([world.walls, world.ledges]).astype(np.float32).reshape(-1, 4)
        self._n_walls = len(world.walls)
        self._seg_colour = world.wall_colour.astype(np.uint8) + WALL
        # Floor rasters padded by the farthest floor point we cast, so lookups need no clamping.
        reach = self.max_depth * float(np.sqrt(1.0 + self._tx.max() ** 2)) + 1.0
        self._pad = int(math.ceil(reach / GRID_RES))
        self._floor_colour = np.pad(floor_colours(world.floor), self._pad, constant_values=CEILING).ravel()
        self._nav = np.pad(world.navigable, self._pad, constant_values=False).ravel()
        self._grid_w = world.floor.shape[1] + 2 * self._pad
        self._lut = np.ascontiguousarray(world.palette.reshape(N_SHADES * N_COLOURS, 3)[self._lut_order()]).reshape(1, 256, 3)
        self._tmax = float(abs(self._tx).max()) + 1e-3
        self._shade_scale = (N_SHADES - 1) / SHADE_DISTANCE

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
        cam = self.camera
        px, py, th = pose
        c, s = math.cos(th), math.sin(th)
        fwd = np.array([c, s], np.float32)
        right = np.array([s, -c], np.float32)
        p = np.array([px, py], np.float32)

        # 1. nearest wall and ledge per column
        with np.errstate(divide="ignore", invalid="ignore"):  # see _nearest_segments
            z_wall, wall_colour, z_ledge = self._nearest_segments(p, fwd, right)
        np.minimum(z_wall, self.max_depth * 4, out=z_wall)

        # 2. walls against the floor/ceiling plane of each row
        zimg = np.minimum(z_wall[None, :], self._z_plane)  # (H, W) perpendicular depth
        wall_px = z_wall[None, :] < self._z_plane
        rows = self._floor_rows
        zf = self._z_floor_rows
        dx = fwd[0] + self._tx * right[0]  # (W,) column ray directions, unit forward component
        dy = fwd[1] + self._tx * right[1]
        gx = ((px + self._pad * GRID_RES + zf * dx[None, :]) * (1.0 / GRID_RES)).astype(np.int32)  # (F, W)
        gy = ((py + self._pad * GRID_RES + zf * dy[None, :]) * (1.0 / GRID_RES)).astype(np.int32)
        cell = gy * self._grid_w + gx
        plane_colour = self._plane_colour.copy()
        plane_colour[rows] = np.take(self._floor_colour, cell)
        colour = np.where(wall_px, wall_colour[None, :], plane_colour)
        nav = np.zeros(zimg.shape, dtype=bool)
        nav[rows] = np.take(self._nav, cell)
        nav &= ~wall_px

        # 3a. low ledges: the nearest ledge face in each column, drawn up to its top edge
        if np.isfinite(z_ledge).any():
            top = cam.cy + cam.fy * (cam.mount_height - LEDGE_HEIGHT) / z_ledge
            ledge_px = (z_ledge[None, :] < zimg) & (self._row_centres >= top[None, :])
            np.copyto(zimg, z_ledge[None, :], where=ledge_px)
            colour[ledge_px] = LEDGE
            nav &= ~ledge_px

        # 3b. billboards, far to near
        for obj in self._visible_objects(p, fwd, right, monsters, z_wall):
            self._draw_billboard(zimg, colour, nav, *obj)

        # 4. one byte per pixel: shade << 5 | colour, then one table lookup
        depth = zimg * self._range_scale[None, :]
        np.minimum(depth, self.max_depth, out=depth)
        shade = (depth * self._shade_scale).astype(np.uint8)
        np.left_shift(shade, COLOUR_BITS, out=shade)
        np.bitwise_or(shade, colour, out=shade)
        rgb = cv2.LUT(cv2.merge((shade, shade, shade)), self._lut)
        return rgb, depth, nav

    def _nearest_segments(self, p, fwd, right) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per column (W,): perpendicular depth of the nearest wall, its colour, and the
        depth of the nearest ledge face (inf where a column sees none)."""
        w = self.camera.width
        th = self._tmax
        # (N, 4) -> forward and lateral coordinates of both ends: fa, la, fb, lb
        rot = np.array([[fwd[0], right[0], 0, 0], [fwd[1], right[1], 0, 0], [0, 0, fwd[0], right[0]], [0, 0, fwd[1], right[1]]], np.float32)
        ends = (self._segments - np.array([p[0], p[1], p[0], p[1]], np.float32)) @ rot
        fa, la, fb, lb = ends.T
        tfa, tfb = th * fa, th * fb
        outside = ((fa <= NEAR) & (fb <= NEAR)) | ((la > tfa) & (lb > tfb)) | ((la < -tfa) & (lb < -tfb))
        k = np.flatnonzero(~outside)  # ascending: walls first, then ledges
        n_walls = int(np.searchsorted(k, self._n_walls))
        fa, la, fb, lb = ends[k].T
        # Clip to the near plane: move an end that lies behind it along the segment.
        ta = np.where(fa < NEAR, (NEAR - fa) / (fb - fa), 0.0)
        tb = np.where(fb < NEAR, (NEAR - fb) / (fa - fb), 0.0)
        fa, la, fb, lb = fa + ta * (fb - fa), la + ta * (lb - la), fb + tb * (fa - fb), lb + tb * (la - lb)
        cam = self.camera
        ua, ub = cam.cx + cam.fx * la / fa, cam.cx + cam.fx * lb / fb
        ia, ib = 1.0 / fa, 1.0 / fb
        span = ub - ua
        slope = np.where(np.abs(span) > 1e-6, (ib - ia) / span, 0.0)  # edge-on segments cover no column
        lo, hi = np.minimum(ua, ub), np.maximum(ua, ub)
        u = self._u[:, None]
        inv = (ia - slope * ua)[None, :] + slope[None, :] * u  # (W, K) inverse depth
        inv = np.where((u >= lo[None, :]) & (u < hi[None, :]), inv, 0.0)  # 0 where the column misses the segment
        cols = np.arange(w)
        best = np.argmax(inv[:, :n_walls], axis=1) if n_walls else np.zeros(w, np.int64)
        z_wall = 1.0 / (inv[cols, best] if n_walls else np.zeros(w, np.float32))  # inf where no wall
        z_ledge = 1.0 / (inv[:, n_walls:].max(axis=1) if n_walls < len(k) else np.zeros(w, np.float32))
        return z_wall, self._seg_colour[k[best]] if n_walls else np.full(w, CEILING, np.uint8), z_ledge

    def _visible_objects(self, p, fwd, right, monsters, z_wall):
        """Barrels and monsters in view and not wholly behind walls, far first, as
        (forward, lateral, radius, height, colour, first column, last column + 1)."""
        centres = np.concatenate([self.world.barrels, monsters]) if len(monsters) else self.world.barrels
        if len(centres) == 0:
            return []
        rel = centres - p
        f, lat = rel @ fwd, rel @ right
        # in the view cone, and nearer than the farthest wall in view (anything farther is hidden)
        vis = np.flatnonzero((f > 0.15) & (np.abs(lat) < self._tmax * f + MONSTER_RADIUS) & (f < min(self.max_depth, float(z_wall.max()) + MONSTER_RADIUS)))
        if len(vis) == 0:
            return []
        n_b = len(self.world.barrels)
        f, lat = f[vis], lat[vis]
        radius = np.where(vis < n_b, BARREL_RADIUS, MONSTER_RADIUS)
        cam = self.camera
        zn = np.maximum(f - radius, NEAR)  # each object's nearest surface
        uc = cam.cx + cam.fx * lat / f
        half = cam.fx * radius / zn
        c0 = np.clip(np.floor(uc - half + 0.5), 0, cam.width).astype(np.int64)
        c1 = np.clip(np.floor(uc + half + 0.5), 0, cam.width).astype(np.int64)
        cols = np.arange(cam.width)
        covers = (cols[None, :] >= c0[:, None]) & (cols[None, :] < c1[:, None])  # (K, W)
        farthest_wall = np.where(covers, z_wall[None, :], 0.0).max(axis=1)
        drawn = np.flatnonzero(zn < farthest_wall)  # some column of it is in front of the walls
        out = []
        for k in drawn[np.argsort(-f[drawn])]:
            barrel = vis[k] < n_b
            out.append((float(f[k]), float(lat[k]), float(radius[k]), BARREL_HEIGHT if barrel else MONSTER_HEIGHT, BARREL if barrel else MONSTER, int(c0[k]), int(c1[k])))
        return out

    def _draw_billboard(self, zimg, colour, nav, f, lat, radius, height, body, c0, c1):
        """An upright cylinder of ``radius`` and ``height`` standing on the floor, seen at
        forward distance f and lateral offset lat (right positive) from the camera,
        covering image columns [c0, c1)."""
        cam = self.camera
        zn = max(f - radius, NEAR)
        uc = cam.cx + cam.fx * lat / f
        half = cam.fx * radius / zn
        top = cam.cy + cam.fy * (cam.mount_height - height) / zn
        bottom = cam.cy + cam.fy * cam.mount_height / zn
        r0, r1 = max(int(math.floor(top + 0.5)), 0), min(int(math.floor(bottom + 0.5)), cam.height)
        if r0 >= r1:
            return
        # Surface depth across the cylinder: nearest in the middle, f at the rims.
        x = np.clip(((np.arange(c0, c1) + 0.5) - uc) / half, -1.0, 1.0)
        zc = (f - radius * np.sqrt(1.0 - x * x)).astype(np.float32)  # (C,)
        block = np.s_[r0:r1, c0:c1]
        front = zc[None, :] < zimg[block]
        np.copyto(zimg[block], zc[None, :], where=front)
        # A band of the second colour: a barrel's hoop, a monster's eyes.
        band_top, band_bottom = (0.55, 0.7) if body == BARREL else (0.12, 0.22)
        rel_rows = (np.arange(r0, r1) + 0.5 - top) / max(bottom - top, 1e-3)
        in_band = (rel_rows >= band_top) & (rel_rows < band_bottom)
        body_colour = np.where(in_band[:, None], np.uint8(body + 1), np.uint8(body))
        np.copyto(colour[block], body_colour, where=front)
        nav[block] &= ~front
