"""Collect end to end (sim, render, walk policy, MCAP write) on one core: frames/s and MB per frame.

    .venv/bin/python benchmarks/bench_collect.py [--resolution 96x72] [--walks 60]

Runs the collect stage in this process (workers=1) on two training maps into a
temporary directory. ``frames_per_s`` is frames over wall time; ``frames_per_cpu_s``
over this process's CPU time, steadier on a shared machine. ``sim_steps_per_s``
times the bare env.step on the same map, so the logging overhead can be read off.
Target (DESIGN.md §11): >= 1,500 frames/s per core at 96x72. Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from l2m.pipeline.collect import CollectConfig, collect
from l2m.sim.env import Env
from l2m.sim.mapgen import generate_map
from l2m.sim.types import EnvConfig


def sim_steps_per_s(resolution: str, steps: int = 1000) -> float:
    w, h = (int(v) for v in resolution.split("x"))
    env = Env(generate_map(0), EnvConfig(width=w, height=h))
    env.reset(seed=0, options={"random_start": True})
    actions = np.random.default_rng(0).choice(3, size=steps, p=[0.7, 0.15, 0.15])
    start = time.process_time()
    for a in actions:
        env.step(int(a))
    return steps / (time.process_time() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolution", default="96x72")
    parser.add_argument("--walks", type=int, default=60, help="walks per map (two maps)")
    args = parser.parse_args()
    config = CollectConfig(maps="0-1", walks_per_map=args.walks, walks_per_file=args.walks, resolution=args.resolution)
    with tempfile.TemporaryDirectory() as tmp:
        cpu = time.process_time()
        report = collect(config, tmp, quiet=True)
        cpu = time.process_time() - cpu
        size = sum(os.path.getsize(p) for p in Path(tmp).glob("*.mcap"))
    frames = report["frames"]
    print(
        json.dumps(
            {
                "bench": "collect",
                "resolution": args.resolution,
                "frames": frames,
                "walks": report["walks"],
                "frames_per_s": round(frames / report["seconds"], 1),
                "frames_per_cpu_s": round(frames / cpu, 1),
                "sim_steps_per_s": round(sim_steps_per_s(args.resolution), 1),
                "mb_per_frame": round(size / frames / 1e6, 4),
            }
        )
    )


if __name__ == "__main__":
    main()
