"""PPO training throughput on this machine, and what the paper's 2M samples would cost at that rate.

    .venv/bin/python benchmarks/bench_rl.py [--steps 4096] [--n-envs 8] [--n-workers 2]

Two JSON lines:

- ``rl-env``: env steps/s of one ``l2m/Explore-v0`` environment in this process
  (sim, render, the agent's map and both crops), random actions, CPU time.
- ``rl-train``: env steps/s of ``train_rl`` with the default PPO settings,
  ``--n-envs`` environments in ``--n-workers`` processes (one batched policy call
  per vector step), wall time over the learning call (rollouts and updates), and
  ``hours_per_2M_samples`` at that rate. Start-up (process spawn, model build) is
  outside the window. ``cpu_ms_per_sample`` is the CPU time of this process and
  every process under it (the environment workers), start-up included, per
  sample: on shared cores it moves less than the wall rate.

Wall time on a shared 2-core machine moves with the neighbours: read the
figures with the load average printed beside them.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from l2m.pipeline.rl.config import RLEnvConfig, RLTrainConfig
from l2m.pipeline.rl.envs import L2MEnv
from l2m.pipeline.train_rl import train_rl


def bench_env(steps: int) -> dict:
    env = L2MEnv(RLEnvConfig())
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    t0 = time.process_time()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(int(rng.integers(3)))
        if terminated or truncated:
            env.reset()
    cpu = time.process_time() - t0
    return {"bench": "rl-env", "steps": steps, "env_steps_per_cpu_s": round(steps / cpu, 1), "load_avg": round(os.getloadavg()[0], 2)}


def _tree_cpu_ticks() -> dict[int, int]:
    """utime + stime [clock ticks] of this process and of every live process under it, by pid (Linux /proc)."""
    parent, ticks = {}, {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields_ = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # the process ended while we looked
        pid = int(stat.parent.name)
        parent[pid], ticks[pid] = int(fields_[1]), int(fields_[11]) + int(fields_[12])
    mine, frontier = {os.getpid()}, [os.getpid()]
    while frontier:
        children = [pid for pid, ppid in parent.items() if ppid in frontier and pid not in mine]
        mine.update(children)
        frontier = children
    return {pid: ticks[pid] for pid in mine if pid in ticks}


def tree_cpu_s(fn):
    """``fn()``'s result and the CPU seconds it cost in this process tree, sampled every 0.2 s
    (a child that ends loses at most its last 0.2 s)."""
    start, last, done = _tree_cpu_ticks(), {}, threading.Event()

    def sample() -> None:
        while not done.wait(0.2):
            last.update(_tree_cpu_ticks())

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    try:
        result = fn()
    finally:
        done.set()
        sampler.join()
    last.update(_tree_cpu_ticks())
    return result, sum(t - start.get(pid, 0) for pid, t in last.items()) / os.sysconf("SC_CLK_TCK")


def bench_train(steps: int, n_envs: int, n_workers: int) -> dict:
    with tempfile.TemporaryDirectory() as out:
        config = RLTrainConfig(steps=steps, n_envs=n_envs, n_workers=n_workers, checkpoint_every=10 * steps)
        report, cpu_s = tree_cpu_s(lambda: train_rl(config, out, quiet=True))
    return {
        "bench": "rl-train",
        "n_envs": n_envs,
        "n_workers": n_workers,
        "samples": report["samples"],
        "wall_s": report["wall_s"],
        "env_steps_per_s": report["env_steps_per_s"],
        "hours_per_2M_samples": report.get("hours_per_2M_samples"),
        "cpu_ms_per_sample": round(cpu_s / report["samples_this_run"] * 1e3, 2),
        "load_avg": round(os.getloadavg()[0], 2),
    }


if __name__ == "__main__":  # the environment processes re-import this file: keep the work behind the guard
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=4096, help="env steps of the training window")
    parser.add_argument("--n-envs", type=int, default=RLTrainConfig.n_envs, help="environments (one policy batch)")
    parser.add_argument("--n-workers", type=int, default=RLTrainConfig.n_workers, help="processes that step them (0: this one)")
    args = parser.parse_args()
    print(json.dumps(bench_env(1000)), flush=True)
    print(json.dumps(bench_train(args.steps, args.n_envs, args.n_workers)), flush=True)
