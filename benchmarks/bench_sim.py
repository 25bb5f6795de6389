"""Steps per second per core of Env.step + render, at three resolutions, monsters moving.

One JSON line per resolution. Runs on one core (single process, numpy single-threaded
work); take the best of a few repeats so a busy neighbour process does not decide it.
"""

from __future__ import annotations

import json
import time

import numpy as np
from l2m.sim.env import Env
from l2m.sim.mapgen import generate_map
from l2m.sim.types import EnvConfig

MAP_SEED = 1  # a train map with monsters
STEPS = 2000
REPEATS = 3


def bench(width: int, height: int) -> dict:
    world = generate_map(MAP_SEED)
    env = Env(world, EnvConfig(width=width, height=height))
    actions = np.random.default_rng(0).choice(3, size=STEPS, p=[0.6, 0.2, 0.2]).tolist()
    best = float("inf")
    for _ in range(REPEATS):
        env.reset(seed=0)
        t0 = time.perf_counter()
        for a in actions:
            env.step(a)
        best = min(best, time.perf_counter() - t0)
    return {
        "bench": "sim",
        "resolution": f"{width}x{height}",
        "map": MAP_SEED,
        "monsters": int(len(world.monster_spawns)),
        "steps_per_s": round(STEPS / best, 1),
        "ms_per_step": round(1000 * best / STEPS, 3),
    }


if __name__ == "__main__":
    for w, h in [(64, 48), (96, 72), (128, 96)]:
        print(json.dumps(bench(w, h)), flush=True)
