"""The sample/train loop: two tiny rounds end to end, the frame budget, and resume after a kill (same bytes)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from l2m.datasets.mcap.reader import read_metadata
from l2m.datasets.walk_log import COUNTS_NAME
from l2m.errors import ConfigError
from l2m.pipeline.loop import LoopConfig, LoopError, loop
from l2m.pipeline.train_config import TrainConfig

REPO = Path(__file__).resolve().parents[1]
ARGS = ["--rounds", "2", "--frames-per-round", "30", "--seed-frames", "30", "--maps", "0-2", "--resolution", "64x48",
        "--walks-per-file", "1", "--train-epochs", "1", "--train-batch-size", "8", "--train-threads", "1", "--quiet"]
TINY = LoopConfig(rounds=2, frames_per_round=30, seed_frames=30, maps="0-2", resolution="64x48", walks_per_file=1,
                  train=TrainConfig(epochs=1, batch_size=8, threads=1))


def outputs(out: Path) -> dict[str, bytes]:
    """Every file that must come out the same: logs, shards, checkpoints (reports hold timings)."""
    files = [*out.glob("round-*/logs/*.mcap"), *out.glob("round-*/dataset/data/*.parquet"), *out.glob("round-*/model/*.pt")]
    return {str(p.relative_to(out)): p.read_bytes() for p in files}


def test_a_tiny_loop_runs_and_resumes_after_a_kill_to_the_same_bytes(tmp_path):
    whole = tmp_path / "whole"
    report = loop(TINY, whole, quiet=True)
    rows = report["rounds"]
    assert [r["policy"] for r in rows] == ["random", "active", "active"]
    for r in rows:
        assert r["frames"] >= 30 and r["walks"] >= 1 and 0.0 <= r["hazard_walk_fraction"] <= 1.0
        assert r["val_iou_gt"] is not None and r["seconds"] > 0
        assert (whole / r["checkpoint"]).is_file()
    # Each round trains on everything so far.
    assert [r["dataset_frames"] for r in rows] == [sum(r["frames"] for r in rows[: k + 1]) for k in range(3)]
    # A round is the shortest prefix of units reaching the budget on two maps or more.
    for k, r in enumerate(rows):
        logs = sorted((whole / f"round-{k}" / "logs").glob("*.mcap"), key=lambda p: (p.name[6:], p.name[:5]))  # walk, then map
        frames = [int(read_metadata(p)[COUNTS_NAME]["frames"]) for p in logs]
        assert len(logs) == r["walks"] and sum(frames) == r["frames"] >= 30 and len({p.name[:5] for p in logs}) >= 2
        assert sum(frames[:-1]) < 30 or len({p.name[:5] for p in logs[:-1]}) < 2  # one unit less falls short
    assert rows[1]["sampled_with"] == "round-0/model/best.pt"
    assert json.loads((whole / "loop.json").read_text())["rounds"] == rows
    expected = outputs(whole)

    # Kill a CLI run once round 0 is done and round 1 under way, then resume.
    resumed = tmp_path / "resumed"
    proc = subprocess.Popen([sys.executable, str(REPO / "cli.py"), "loop", "--out", str(resumed), *ARGS], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not list(resumed.glob("round-1/logs/*.mcap*")) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert (resumed / "round-0" / "round.json").is_file() and not (resumed / "round-2" / "round.json").exists()
    round0 = {p: p.stat().st_mtime_ns for p in (resumed / "round-0").rglob("*") if p.is_file()}

    done = subprocess.run([sys.executable, str(REPO / "cli.py"), "loop", "--out", str(resumed), *ARGS], cwd=REPO,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "| 2 | active |" in done.stdout
    assert outputs(resumed) == expected
    assert {p: p.stat().st_mtime_ns for p in round0} == round0  # the finished round was not redone
    assert not list(resumed.rglob("*.tmp"))


def test_a_loop_directory_is_refused_to_another_configuration_and_bad_settings_in_one_line(tmp_path):
    with pytest.raises(ConfigError, match="frames_per_round must be >= 1.*at least 2"):
        LoopConfig(frames_per_round=0, maps="3")
    (tmp_path / "loop.json").write_text(json.dumps({"config": {"other": 1}, "rounds": []}))
    with pytest.raises(LoopError, match="loop.json: recorded with .*use another --out"):
        loop(TINY, tmp_path, quiet=True)


def test_the_comparison_builds_the_papers_four_budgets_and_random_at_40_percent():
    from l2m.pipeline.compare_sampling import CompareConfig

    loops = CompareConfig(scale=0.01).loops()  # 1k frames
    active, random = loops["active"], loops["random"]
    assert [active.budget(k) for k in range(active.rounds + 1)] == [200] * 5  # random 20 %, then 4 x 20 % active
    assert random.rounds == 0 and random.budget(0) == 1000  # random 100 %
    assert loops["random-40"].rounds == 0 and loops["random-40"].budget(0) == 400  # active-40's equal-frames control
    for other in (random, loops["random-40"]):
        assert other.seed == active.seed and other.maps == active.maps and other.train == active.train
    with pytest.raises(ConfigError, match="scale"):
        CompareConfig(scale=0.0)


def test_a_rounds_logs_do_not_depend_on_the_worker_count_or_the_block_sizes(tmp_path):
    """Blocks grow to the frames still missing: the kept prefix, and its bytes, must not depend on them."""
    from l2m.pipeline.loop import block_size, collect_budget

    assert block_size(2, 1000.0, 0.0) == 2 and block_size(2, 95.0, 19.0) == 6 and block_size(2, 1e9, 19.0) == 64
    assert block_size(3, 0.0, 19.0) == 3  # budget met, but a second map still missing
    logs = {}
    for workers in (1, 2):
        config = LoopConfig(frames_per_round=120, seed_frames=120, maps="0-2", resolution="64x48", walks_per_file=1, workers=workers)
        kept = collect_budget(config, tmp_path / f"w{workers}", 0, quiet=True)
        assert sum(c["frames"] for _, c in kept) >= 120 > sum(c["frames"] for _, c in kept[:-1])
        logs[workers] = {p.name: p.read_bytes() for p in (tmp_path / f"w{workers}" / "round-0" / "logs").glob("*.mcap")}
    assert logs[1] == logs[2] and len(logs[1]) == len(kept)
