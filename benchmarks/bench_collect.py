"""Collect end to end (sim, render, walk policy, MCAP write) on one core: frames/s and MB per frame.

    .venv/bin/python benchmarks/bench_collect.py [--resolution 96x72] [--walks 40]

Runs the collect stage in this process (workers=1, one core) on two training
maps into a fresh temporary directory, best of a few repeats so a busy
neighbour does not decide it. Every repeat generates its maps again, as a real
run does once per map; what a process pays once (imports, loading the compiled
renderer, about 0.4 s) is left out, as a long run amortises it. For reading the number off, it also times the
bare ``env.step`` and ``env.reset`` on the same map: ``reset_share`` is the
fraction of collect's time spent in the walks' resets (one per walk, walks are
short). Target (docs/design.md §11): >= 1,500 frames/s per core at 96x72. Prints one
JSON line.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
from l2m.pipeline import collect as collect_stage
from l2m.pipeline.collect import CollectConfig, collect
from l2m.sim.camera import PinholeCamera
from l2m.sim.env import Env
from l2m.sim.mapgen import generate_map
from l2m.sim.types import EnvConfig

REPEATS = 3


def sim_timings(resolution: str, steps: int = 1000, resets: int = 10) -> tuple[float, float]:
    """(steps/s of env.step, seconds per env.reset) on map 0."""
    cam = PinholeCamera.from_resolution(resolution)
    env = Env(generate_map(0), EnvConfig(width=cam.width, height=cam.height))
    start = time.perf_counter()
    for seed in range(resets):
        env.reset(seed=seed, options={"random_start": True})
    reset_s = (time.perf_counter() - start) / resets
    actions = np.random.default_rng(0).choice(3, size=steps, p=[0.7, 0.15, 0.15]).tolist()
    start = time.perf_counter()
    for a in actions:
        env.step(a)
    return steps / (time.perf_counter() - start), reset_s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolution", default="96x72")
    parser.add_argument("--walks", type=int, default=40, help="walks per map (two maps)")
    args = parser.parse_args()
    config = CollectConfig(maps="0-1", walks_per_map=args.walks, walks_per_file=args.walks, resolution=args.resolution)
    best = None
    for _ in range(REPEATS):
        collect_stage._map.cache_clear()  # collect keeps a process's recent maps: generate them again
        with tempfile.TemporaryDirectory() as tmp:
            report = collect(config, tmp, quiet=True)
            size = sum(p.stat().st_size for p in Path(tmp).glob("*.mcap"))
        if best is None or report["seconds"] < best[0]["seconds"]:
            best = (report, size)
    report, size = best
    steps_per_s, reset_s = sim_timings(args.resolution)
    frames, seconds = report["frames"], report["seconds"]
    print(
        json.dumps(
            {
                "bench": "collect",
                "resolution": args.resolution,
                "frames": frames,
                "walks": report["walks"],
                "frames_per_walk": round(frames / report["walks"], 1),
                "frames_per_s": round(frames / seconds, 1),
                "mb_per_frame": round(size / frames / 1e6, 4),
                "sim_steps_per_s": round(steps_per_s, 1),
                "reset_ms": round(1000 * reset_s, 2),
                "reset_share": round(min(1.0, report["walks"] * reset_s / seconds), 3),
            }
        )
    )


if __name__ == "__main__":
    main()
