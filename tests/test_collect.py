"""The collect stage: walks in the real sim, resumable files, the walk policy, and ``cli.py inspect``."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from l2m.datasets import topics as T
from l2m.datasets.mcap.reader import read_metadata
from l2m.datasets.walk_log import read_walks
from l2m.pipeline.collect import CollectConfig, CollectError, collect, plan_units
from l2m.pipeline.stage import RecipeMismatch
from l2m.pipeline.nav.walk_policy import RandomGoalWalk, WalkConfig, floor_points
from l2m.pipeline.views.inspect_log import inspect_log
from l2m.sim.camera import PinholeCamera, world_to_camera
from l2m.sim.types import FORWARD, LEFT, RIGHT, Feedback, Observation

REPO = Path(__file__).resolve().parents[1]
SMALL = dict(maps="0", walks_per_map=4, walks_per_file=2, resolution="64x48")


def run_cli(*args: str, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(REPO / "cli.py"), *args], cwd=REPO, capture_output=True, text=True, timeout=120, **kwargs)


def test_collect_writes_walks_that_follow_the_protocol(tmp_path):
    report = collect(CollectConfig(**SMALL), tmp_path, quiet=True)
    assert report["files"] == ["m0000-w0000-0001.mcap", "m0000-w0002-0003.mcap"]
    assert (report["walks"], report["files_written"], report["files_skipped"]) == (4, 2, 0)
    assert (tmp_path / "collect.json").is_file() and not list(tmp_path.glob("*.tmp"))
    frames = damage = bumps = 0
    for name in report["files"]:
        meta = read_metadata(tmp_path / name)["l2m"]
        assert meta["map_seed"] == "0" and meta["code_version"]
        for walk in read_walks(tmp_path / name, ground_truth=True):
            assert walk.camera == PinholeCamera(64, 48)
            steps = [f.step for f in walk.frames]
            assert steps == list(range(len(steps)))
            assert [f.action is None for f in walk.frames] == [False] * (len(steps) - 1) + [True]
            assert walk.frames[0].feedback.damage == 0 and walk.frames[0].pose == walk.frames[0].true_pose
            (end,) = [e for e in walk.events if e.kind in T.END_KINDS]
            assert end.step == steps[-1]
            assert [e.step for e in walk.events if e.kind == "damage"] == [f.step for f in walk.frames if f.feedback.damage > 0]
            assert [e.step for e in walk.events if e.kind == "bump"] == [f.step for f in walk.frames if f.feedback.bump]
            frames += len(steps)
            damage += sum(e.kind == "damage" for e in walk.events)
            bumps += sum(e.kind == "bump" for e in walk.events)
    assert (report["frames"], report["damage_events"], report["bumps"]) == (frames, damage, bumps)

    again = collect(CollectConfig(**SMALL), tmp_path, quiet=True)
    assert (again["files_written"], again["files_skipped"], again["frames"]) == (0, 2, frames)
    log = tmp_path / "m0000-w0000-0001.mcap"
    first = log.read_bytes()
    with pytest.raises(RecipeMismatch, match=r"m0000-w0000-0001.mcap: recorded with seed 0, this run has 1; use --overwrite or another --out$"):
        collect(CollectConfig(**(SMALL | {"seed": 1})), tmp_path, quiet=True)
    assert log.read_bytes() == first
    with pytest.raises(RecipeMismatch, match=r"recorded with walk.max_steps 80, this run has 40;"):
        collect(CollectConfig(**(SMALL | {"walk": WalkConfig(max_steps=40)})), tmp_path, quiet=True)
    redone = collect(CollectConfig(**(SMALL | {"seed": 1, "overwrite": True})), tmp_path, quiet=True)
    assert (redone["files_written"], redone["files_skipped"]) == (2, 0) and log.read_bytes() != first
    assert collect(CollectConfig(**(SMALL | {"seed": 1})), tmp_path, quiet=True)["files_skipped"] == 2


def test_walks_grouped_into_other_files_are_refused_other_maps_are_not(tmp_path):
    collect(CollectConfig(**SMALL), tmp_path, quiet=True)
    before = sorted(p.name for p in tmp_path.iterdir())
    # the same walks, grouped four to a file, would put each walk in the dataset twice
    with pytest.raises(CollectError, match="m0000-w0000-0001.mcap: holds walks of this run grouped into other files"):
        collect(CollectConfig(**(SMALL | {"walks_per_file": 4})), tmp_path, quiet=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    # more walks of the same grouping, and another map, join the directory
    report = collect(CollectConfig(**(SMALL | {"maps": "0,1", "walks_per_map": 6})), tmp_path, quiet=True)
    assert (report["files_skipped"], report["files_written"]) == (2, 4)


def test_units_split_maps_into_blocks_of_walks(tmp_path):
    units = plan_units(CollectConfig(maps="3,5", walks_per_map=5, walks_per_file=2), tmp_path)
    assert [(u.map_seed, u.first_walk, u.num_walks, Path(u.path).name) for u in units] == [
        (3, 0, 2, "m0003-w0000-0001.mcap"), (3, 2, 2, "m0003-w0002-0003.mcap"), (3, 4, 1, "m0003-w0004-0004.mcap"),
        (5, 0, 2, "m0005-w0000-0001.mcap"), (5, 2, 2, "m0005-w0002-0003.mcap"), (5, 4, 1, "m0005-w0004-0004.mcap"),
    ]


def test_a_killed_collect_resumes_to_the_bytes_of_an_uninterrupted_run(tmp_path):
    args = ["collect", "--maps", "0-1", "--walks-per-map", "6", "--walks-per-file", "2", "--resolution", "64x48", "--quiet"]
    whole, resumed = tmp_path / "whole", tmp_path / "resumed"
    assert run_cli(*args, "--out", str(whole), "--workers", "2").returncode == 0
    expected = {p.name: p.read_bytes() for p in whole.glob("*.mcap")}
    assert len(expected) == 6

    proc = subprocess.Popen([sys.executable, str(REPO / "cli.py"), *args, "--out", str(resumed)], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while not list(resumed.glob("*.mcap")) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    finished = list(resumed.glob("*.mcap"))
    assert 1 <= len(finished) < 6, "the kill must land mid-way"

    assert run_cli(*args, "--out", str(resumed)).returncode == 0
    assert {p.name: p.read_bytes() for p in resumed.glob("*.mcap")} == expected
    assert sorted(p.name for p in resumed.iterdir()) == sorted(p.name for p in whole.iterdir())  # no .tmp left


def test_inspect_reports_a_log_and_fails_in_one_line_on_bad_ones(tmp_path):
    report = collect(CollectConfig(**(SMALL | {"walks_per_map": 2})), tmp_path, quiet=True)
    log = tmp_path / report["files"][0]
    summary = inspect_log(log)
    assert summary.complete and summary.walks == 2 and summary.frames == report["frames"]
    assert {t.topic: t.schema for t in summary.topics}[T.RGB] == "foxglove.RawImage"
    counts = {t.topic: t.messages for t in summary.topics}
    assert counts[T.SCENE] == 1 and counts[T.CALIBRATION] == 2 and counts[T.MONSTERS] == summary.frames
    ok = run_cli("inspect", str(log))
    assert ok.returncode == 0 and "/camera/rgb" in ok.stdout and "2 walks" in ok.stdout

    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(os.urandom(4096))
    bad = run_cli("inspect", str(garbage))
    assert bad.returncode != 0 and bad.stderr.count("\n") == 1 and "not an MCAP file" in bad.stderr

    truncated = tmp_path / "truncated.mcap"
    data = log.read_bytes()
    truncated.write_bytes(data[: int(len(data) * 0.6)])
    cut = run_cli("inspect", str(truncated))
    assert cut.returncode != 0 and cut.stderr.count("\n") == 1
    assert "truncated MCAP" in cut.stderr and "readable: " in cut.stderr and "walks" in cut.stderr


# The walk policy, on an analytic scene: an empty floor seen from (0, 0, 0).


def floor_depth(camera: PinholeCamera) -> np.ndarray:
    """Depth of an infinite floor (rows below the horizon) and 0 = no reading above it."""
    ty = camera.row_tangents()[:, None]
    tx = camera.column_tangents()[None, :]
    with np.errstate(divide="ignore"):
        z = np.where(ty > 0, camera.mount_height / np.maximum(ty, 1e-9), 0.0)
    return (z * np.sqrt(1.0 + tx**2)).astype(np.float32) * (z < 50)


def test_goals_lie_on_visible_floor_within_range():
    camera = PinholeCamera(64, 48)
    depth = floor_depth(camera)
    pts = floor_points(depth, (0.0, 0.0, 0.0), camera, tolerance=0.05)
    assert len(pts) > 500 and np.all(pts[:, 0] > 0)
    config = WalkConfig()
    policy = RandomGoalWalk(camera, config, np.random.default_rng(0))
    obs = Observation(rgb=np.zeros((48, 64, 3), np.uint8), depth=depth, odometry=(2.0, 1.0, math.pi / 2))
    for _ in range(20):
        gx, gy, bearing = policy.reset(obs)
        d = math.hypot(gx - 2.0, gy - 1.0)
        assert config.goal_min_distance - 0.01 <= d <= config.goal_max_distance + 0.01
        u, v, _ = camera.project(world_to_camera(np.array([gx, gy, 0.0]), obs.odometry, camera.mount_height))
        assert 0 <= u <= camera.width and camera.height / 2 <= v <= camera.height  # inside the view, below the horizon
        assert bearing == pytest.approx(math.atan2(gy - 1.0, gx - 2.0))
    blind = Observation(rgb=obs.rgb, depth=np.full_like(depth, 0.5), odometry=(0.0, 0.0, 0.0))  # a wall in the face
    assert policy.reset(blind) is None


def test_policy_turns_then_drives_and_ends_on_arrival_bumps_or_time():
    camera = PinholeCamera(64, 48)
    policy = RandomGoalWalk(camera, WalkConfig(max_steps=5, stuck_bumps=2), np.random.default_rng(0))
    policy.goal = (0.0, 3.0)  # straight left of an agent facing +x
    still = Feedback(0.0, False, 100.0)

    def obs(x, y, th):
        return Observation(rgb=None, depth=None, odometry=(x, y, th))

    assert policy.act(obs(0, 0, 0.0), still) == (LEFT, "")
    assert policy.act(obs(0, 0, math.pi), still) == (RIGHT, "")
    assert policy.act(obs(0, 0, math.pi / 2), still) == (FORWARD, "")
    bump = Feedback(0.0, True, 100.0)
    assert policy.act(obs(0, 0, math.pi / 2), bump) == (FORWARD, "")
    assert policy.act(obs(0, 0, math.pi / 2), bump) == (None, "stuck")
    assert policy.act(obs(0, 2.8, math.pi / 2), still) == (None, "reached")
    assert policy.act(obs(0, 1, math.pi / 2), still) == (FORWARD, "")
    assert policy.act(obs(0, 1, math.pi / 2), still) == (None, "timeout")
