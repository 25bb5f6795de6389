"""PPO training throughput on this machine, and what the paper's 2M samples would cost at that rate.

    .venv/bin/python benchmarks/bench_rl.py [--steps 4096] [--n-envs 8] [--n-workers 2]

Two JSON lines:

- ``rl-env``: env steps/s of one ``l2m/Explore-v0`` environment in this process
  (sim, render, the agent's map and both crops), random actions, CPU time.
- ``rl-train``: env steps/s of ``train_rl`` with the default PPO settings,
  ``--n-envs`` environments in ``--n-workers`` processes (one batched policy call
  per vector step), wall time over the learning call (rollouts and updates), and
  ``hours_per_2M_samples`` at that rate. Start-up (process spawn, model build) is
  outside the window.

Wall time on a shared 2-core machine moves with the neighbours: read the
figures with the load average printed beside them.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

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


def bench_train(steps: int, n_envs: int, n_workers: int) -> dict:
    with tempfile.TemporaryDirectory() as out:
        config = RLTrainConfig(steps=steps, n_envs=n_envs, n_workers=n_workers, checkpoint_every=10 * steps)
        report = train_rl(config, out, quiet=True)
    return {
        "bench": "rl-train",
        "n_envs": n_envs,
        "n_workers": n_workers,
        "samples": report["samples"],
        "wall_s": report["wall_s"],
        "env_steps_per_s": report["env_steps_per_s"],
        "hours_per_2M_samples": report.get("hours_per_2M_samples"),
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
