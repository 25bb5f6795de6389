"""Evaluation replays' size: bytes of MCAP per step of an episode.

    .venv/bin/python benchmarks/bench_replay.py [--model CKPT] [--maps 1004] [--every 1,10]

For each map, agent (``nav``, ``nav+affordance``; ``frontier`` and
``frontier+affordance`` for 600 exploration steps) and ``--replay-every`` value,
one protocol episode with its replay on; ``bytes_per_step`` = the replay's size
over the episode's steps, ``per_topic`` = each topic's share of the messages'
bytes after zstd, topic by topic (an estimate: the file compresses topics
interleaved). Target: <= 2.2 kB a step on average (issue 25: with every step's action,
feedback and events; issue 11's 2 kB was for those on camera frames only). One JSON line each.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from collections import defaultdict
from pathlib import Path

import zstandard
from l2m.pipeline.evaluate import EvalConfig, run_unit
from l2m.pipeline.evaluation.units import Unit
from mcap.reader import make_reader

EPISODES = (("navigation", "nav"), ("navigation", "nav+affordance"), ("exploration", "frontier"), ("exploration", "frontier+affordance"))


def topic_bytes(path: Path, steps: int) -> dict[str, int]:
    """Bytes per step of each topic's messages, zstd level 1 in 512 kB blocks of that topic alone."""
    data: dict[str, list[bytes]] = defaultdict(list)
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            data[channel.topic].append(message.data)
    zstd = zstandard.ZstdCompressor(level=1)
    out = {}
    for topic, messages in data.items():
        blob, size = b"".join(messages), 0
        for k in range(0, len(blob), 1 << 19):
            size += len(zstd.compress(blob[k : k + (1 << 19)]))
        out[topic] = round(size / steps)
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def bench_replay(task: str, agent: str, map_seed: int, every: int, model: str | None, out: str) -> dict:
    config = EvalConfig(maps=str(map_seed), tasks=(task,), runs=1, exploration_steps=600, replay_every=every)
    unit = Unit(task, map_seed, agent=agent, out_dir=out, model_path=model if agent.endswith("+affordance") else None, config=config)
    result = run_unit(unit)
    size = unit.replay_path().stat().st_size
    return {
        "bench": "replay", "task": task, "agent": agent, "map": map_seed, "replay_every": every, "steps": result["steps"],
        "bytes": size, "bytes_per_step": round(size / result["steps"]), "per_topic": topic_bytes(unit.replay_path(), result["steps"]),
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=None, help="checkpoint for the +affordance agents (train's best.pt; without one, only nav and frontier run)")
    parser.add_argument("--maps", default="1004", help="test maps, comma-separated")
    parser.add_argument("--every", default=f"1,{EvalConfig().replay_every}", help="--replay-every values, comma-separated")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for map_seed in (int(m) for m in args.maps.split(",")):
            for every in (int(k) for k in args.every.split(",")):
                for task, agent in EPISODES:
                    if agent.endswith("+affordance") and args.model is None:
                        continue
                    print(json.dumps(bench_replay(task, agent, map_seed, every, args.model, f"{tmp}/{every}")), flush=True)


if __name__ == "__main__":
    main()
