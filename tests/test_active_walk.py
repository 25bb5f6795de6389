"""Active trajectory sampling: the entropy cost, the plan it gives on a hand-built room, and active collect logs."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from l2m.datasets import topics as T
from l2m.datasets.mcap.reader import read_metadata
from l2m.datasets.walk_log import METADATA_NAME, read_walks
from l2m.models.inference import CHECKPOINT_FORMAT
from l2m.models.unet import build_model
from l2m.pipeline.collect import CollectConfig, CollectError, collect
from l2m.pipeline.nav.active_walk import ActiveEntropyWalk, ActiveWalkConfig, binary_entropy, entropy_cost
from l2m.pipeline.nav.walk_policy import WalkConfig
from l2m.pipeline.stage import RecipeMismatch
from l2m.sim.camera import camera_to_world
from l2m.sim.types import Feedback
from mcap.reader import make_reader

from synthetic_room import SyntheticRoom


def test_entropy_cost_is_lowest_at_one_half_and_highest_at_certainty():
    p = np.array([0.0, 0.1, 0.3, 0.5, 0.7, 0.9, 1.0])
    cost = entropy_cost(p, entropy_weight=10.0)
    assert cost.dtype == np.float32
    assert cost[3] == pytest.approx(1.0) and cost[0] == pytest.approx(11.0) and cost[-1] == pytest.approx(11.0)
    assert np.argmin(cost) == 3 and set(np.flatnonzero(cost == cost.max())) == {0, 6}
    assert np.all(np.diff(cost[:4]) < 0) and np.all(np.diff(cost[3:]) > 0)  # falls as entropy rises
    np.testing.assert_allclose(cost[[1, 2]], cost[[5, 4]], rtol=1e-6)  # symmetric in P <-> 1 - P
    assert binary_entropy(np.array([0.5]))[0] == pytest.approx(1.0)


def uncertain_above(room: SyntheticRoom, y_split: float):
    """TEST ORACLE: the 'model' is unsure (P = 0.5) of floor with y > y_split and sure (P = 0) below it,
    read off the room's exact geometry at its current pose."""

    def affordance(rgbd: np.ndarray) -> np.ndarray:
        pts = camera_to_world(room.camera.lift_image(rgbd[..., 3].astype(np.float64)), room.pose, room.camera.mount_height)
        return np.where(pts[..., 1] > y_split, 0.5, 0.0).astype(np.float32)

    return affordance


def test_the_plan_goes_round_a_box_on_the_uncertain_side_and_the_walk_follows_it():
    # A tall box straight between start and goal: two routes of equal length, one over floor
    # the model is unsure of (y > 3), one over floor it is sure of. Either way round, mirrored.
    for uncertain_side in (+1, -1):
        room = SyntheticRoom(size=(8.0, 6.0), boxes=((3.0, 2.6, 3.8, 3.4),), start=(1.0, 3.0, 0.0))
        oracle = uncertain_above(room, 3.0)
        affordance = oracle if uncertain_side > 0 else (lambda rgbd: 0.5 - oracle(rgbd))  # P = 0.5 below instead
        walk = ActiveEntropyWalk(room.camera, WalkConfig(max_steps=80), ActiveWalkConfig(), np.random.default_rng(0), affordance)
        obs = room.reset()
        walk.map_first_view(obs)
        assert walk.plan_to(obs.odometry, (5.5, 3.0))
        beside_box = walk.path[(walk.path[:, 0] > 3.0) & (walk.path[:, 0] < 3.8)]
        assert len(beside_box) and np.all(np.sign(beside_box[:, 1] - 3.0) == uncertain_side)
        # ... and the walk drives it to the goal.
        feedback, end = Feedback(0.0, False, 100.0), ""
        for _ in range(80):
            action, end = walk.act(obs, feedback)
            if action is None:
                break
            obs, feedback = room.step(action)
        assert end == "reached" and np.hypot(room.pose[0] - 5.5, room.pose[1] - 3.0) <= 0.35


@pytest.fixture(scope="module")
def seed_checkpoints(tmp_path_factory):
    """Two untrained 'seed models' (different weights): the walk only needs some prediction to plan on."""
    paths = []
    for seed in (0, 1):
        path = tmp_path_factory.mktemp("model") / f"seed{seed}.pt"
        torch.manual_seed(seed)
        model = build_model("unet-small")
        torch.save({"format": CHECKPOINT_FORMAT, "arch": "unet-small", "input_size": [64, 48], "model": model.state_dict(), "epoch": 0}, path)
        paths.append(path)
    return paths


def active_config(model) -> CollectConfig:
    return CollectConfig(maps="0", walks_per_map=3, walks_per_file=3, resolution="64x48", policy="active", model=str(model))


def test_active_collect_logs_label_like_random_ones_plus_the_costmap_and_plan(tmp_path, seed_checkpoints):
    report = collect(active_config(seed_checkpoints[0]), tmp_path, quiet=True)
    assert report["walks"] == 3 and report["frames"] > 3
    log = tmp_path / report["files"][0]
    walks = list(read_walks(log, ground_truth=True))  # the walk reader takes it as any walk log
    assert len(walks) == 3 and sum(len(w.frames) for w in walks) == report["frames"]
    with open(log, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
        assert counts[T.WALK_COSTMAP] == 3 and counts[T.WALK_PLAN] == 3  # once per walk
        assert {s.topic for s in T.TOPICS} <= set(counts)
    recipe = json.loads(read_metadata(log)[METADATA_NAME]["config"])
    assert recipe["policy"] == "active" and len(recipe["model_sha256"]) == 64

    # Same model: skipped; another model: refused, naming the file.
    again = collect(active_config(seed_checkpoints[0]), tmp_path, quiet=True)
    assert again["files_skipped"] == 1
    with pytest.raises(RecipeMismatch, match=r"m0000-w0000-0002.mcap: recorded with model_sha256 "):
        collect(active_config(seed_checkpoints[1]), tmp_path, quiet=True)


def test_active_policy_needs_a_readable_model_and_random_takes_none(tmp_path, seed_checkpoints):
    with pytest.raises(ValueError, match="needs a model"):
        CollectConfig(policy="active")
    with pytest.raises(ValueError, match="takes no model"):
        CollectConfig(policy="random", model=str(seed_checkpoints[0]))
    with pytest.raises(CollectError, match="no such model"):
        collect(active_config(tmp_path / "missing.pt"), tmp_path / "out", quiet=True)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CollectError, match="not a readable checkpoint"):
        collect(active_config(bad), tmp_path / "out", quiet=True)


def test_of_the_candidate_goals_the_walk_takes_the_one_whose_path_is_least_certain():
    room = SyntheticRoom(size=(8.0, 6.0), start=(1.0, 3.0, 0.0))
    walk = ActiveEntropyWalk(room.camera, WalkConfig(), ActiveWalkConfig(goal_candidates=2), np.random.default_rng(0), uncertain_above(room, 3.0))
    for draws in ([(4.5, 1.8), (4.5, 4.2)], [(4.5, 4.2), (4.5, 1.8)]):  # mirrored goals, equally far; either order
        goals = iter([(x, y, float(np.arctan2(y - 3.0, x - 1.0))) for x, y in draws])
        walk._goals.reset = lambda obs: next(goals)  # stands in for the random draw
        goal = walk.reset(room.reset())
        assert goal[:2] == (4.5, 4.2) and walk.goal == (4.5, 4.2)  # the goal on the floor the model is unsure of
