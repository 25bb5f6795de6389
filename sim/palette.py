"""Colour indices and the per-map palette, shaded by distance.

The renderer draws integer colour indices and turns them into RGB with one
lookup into a (N_SHADES, N_COLOURS, 3) table, the way Doom's COLORMAP works.
"""

from __future__ import annotations

import colorsys

import numpy as np

from .world import N_DECOR, N_FLOOR_COLOURS, N_WALL_COLOURS

N_SHADES = 8  # distance shading levels: 8 shades x 32 colours index one 256-entry table
SHADE_DISTANCE = 24.0  # m at which shading reaches its darkest level

CEILING = 0
WALL = 1  # WALL + 2 * slot + side
FLOOR = WALL + 2 * N_WALL_COLOURS  # FLOOR + 2 * k + tile parity
LAVA = FLOOR + 2 * N_FLOOR_COLOURS  # LAVA + tile parity
DECOR = LAVA + 2  # DECOR + 2 * k + tile parity
BARREL = DECOR + 2 * N_DECOR  # BARREL body, BARREL + 1 band
MONSTER = BARREL + 2  # MONSTER body, MONSTER + 1 eyes
LEDGE = MONSTER + 2
N_COLOURS = LEDGE + 1
assert N_SHADES * N_COLOURS <= 256, "colour index must fit in one byte"


def _hsv(h: float, s: float, v: float) -> tuple[int, int, int]:
    r, g, b = colorsys.hsv_to_rgb(h % 1.0, min(max(s, 0.0), 1.0), min(max(v, 0.0), 1.0))
    return int(r * 255), int(g * 255), int(b * 255)


def make_palette(rng: np.random.Generator) -> np.ndarray:
    """Draw a map's colours: walls, floors, ceiling and decor vary per map; lava,
    barrels and monsters keep their identity (bright orange-red, brown-green, and
    purple-grey) with small per-map variation, so they can be learned across maps."""
    base = np.zeros((N_COLOURS, 3), dtype=np.float64)
    base[CEILING] = _hsv(rng.uniform(), rng.uniform(0.0, 0.3), rng.uniform(0.25, 0.45))
    for k in range(N_WALL_COLOURS):
        c = np.array(_hsv(rng.uniform(), rng.uniform(0.1, 0.5), rng.uniform(0.45, 0.8)), dtype=np.float64)
        base[WALL + 2 * k] = c
        base[WALL + 2 * k + 1] = c * 0.8  # walls facing along y are a shade darker
    for k in range(N_FLOOR_COLOURS):
        c = np.array(_hsv(rng.uniform(), rng.uniform(0.05, 0.35), rng.uniform(0.3, 0.6)), dtype=np.float64)
        base[FLOOR + 2 * k] = c
        base[FLOOR + 2 * k + 1] = c * 0.88  # 0.5 m floor tiles
    lava = np.array(_hsv(rng.uniform(0.01, 0.07), rng.uniform(0.85, 1.0), rng.uniform(0.85, 1.0)), dtype=np.float64)
    base[LAVA], base[LAVA + 1] = lava, lava * 0.85
    for k in range(N_DECOR):
        # Decor is as saturated as lava but never in lava's hue band: unusual is not dangerous.
        c = np.array(_hsv(rng.uniform(0.15, 0.92), rng.uniform(0.6, 1.0), rng.uniform(0.6, 0.95)), dtype=np.float64)
        base[DECOR + 2 * k] = c
        base[DECOR + 2 * k + 1] = c * 0.9
    base[BARREL] = _hsv(rng.uniform(0.22, 0.3), rng.uniform(0.5, 0.7), rng.uniform(0.35, 0.5))
    base[BARREL + 1] = _hsv(0.12, 0.8, 0.85)
    base[MONSTER] = _hsv(rng.uniform(0.75, 0.82), rng.uniform(0.25, 0.45), rng.uniform(0.5, 0.65))
    base[MONSTER + 1] = (250, 240, 60)
    base[LEDGE] = _hsv(rng.uniform(), rng.uniform(0.0, 0.2), rng.uniform(0.6, 0.8))
    shade = 1.0 - 0.75 * np.arange(N_SHADES) / (N_SHADES - 1)  # nearest = full brightness
    return np.clip(shade[:, None, None] * base[None], 0, 255).astype(np.uint8)
