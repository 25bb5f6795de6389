"""The evaluation: the fusion is wired (oracle in the real sim), and a tiny end-to-end run that resumes."""

from __future__ import annotations

import json
import math
import os
from dataclasses import replace

import numpy as np
import pytest
import torch
from l2m.datasets import replay_log as nav_topics
from l2m.models.inference import CHECKPOINT_FORMAT
from l2m.models.unet import build_model
from l2m.datasets.manifest import sha256_file
from l2m.datasets.topics import STEP_NS
from l2m.datasets.walk_log import read_walks
from l2m.errors import ConfigError
from l2m.pipeline.evaluate import evaluate, read_evaluation, write_report
from l2m.pipeline.evaluation.protocol import EvalConfig, EvaluateError, parse_models, relative_goal
from l2m.pipeline.evaluation.scoring import hazard_pixels
from l2m.pipeline.stage import RecipeMismatch
from l2m.pipeline.nav.agents import make_agent
from l2m.sim.env import Env
from l2m.sim.rooms import build_room
from l2m.sim.types import EnvConfig
from mcap.reader import make_reader


def perfect_mask_oracle(state: dict):
    """TEST ORACLE: P(non-navigable) read from the latest StepInfo's ground truth, standing in for a
    perfect model. Only tests may do this; agents never see StepInfo."""
    return lambda rgbd: (~state["info"].navigability).astype(np.float32)


def drive(world, name: str, steps: int = 250) -> tuple[bool, float, list]:
    env = Env(world, EnvConfig(width=64, height=48, monsters=False))
    state: dict = {}
    agent = make_agent(name, affordance=perfect_mask_oracle(state), seed=0)
    obs, state["info"] = env.reset(seed=0)
    agent.reset(env.camera, obs.odometry, relative_goal(world.start, world.nav_goal))
    feedback, damage, bumps = None, 0.0, []
    for _ in range(steps):
        obs, feedback, state["info"] = env.step(agent.act(obs, feedback))
        damage += feedback.damage
        if feedback.bump:
            bumps.append(state["info"].true_pose[:2])
        x, y, _ = state["info"].true_pose
        if math.hypot(x - world.nav_goal[0], y - world.nav_goal[1]) <= 0.5:
            return True, damage, bumps
    return False, damage, bumps


def test_geometric_nav_drives_into_lava_the_affordance_agent_avoids():
    world = build_room(10, 5, start=(1.0, 2.0, 0.0), goal=(9.0, 2.0), lava=[(4.0, 0.0, 5.5, 3.4)])
    reached, damage, _ = drive(world, "nav")
    assert reached and damage >= 40.0  # straight through the lava the scanline cannot see
    reached, damage, _ = drive(world, "nav+affordance")
    assert reached and damage == 0.0


def test_geometric_nav_feels_its_way_past_barrels_the_affordance_and_depth_agents_see():
    world = build_room(10, 5, start=(1.0, 2.0, 0.0), goal=(9.0, 2.0), barrels=[(5.0, y) for y in (0.4, 1.1, 1.8, 2.5, 3.2)])
    reached, _, bumps = drive(world, "nav")
    # Barrels are below the centre scanline: it finds them by bumping, and never bumps the same one twice.
    assert reached and len(bumps) >= 1
    nearest = [int(np.argmin(np.hypot(*(world.barrels - np.asarray(b)).T))) for b in bumps]
    assert len(nearest) == len(set(nearest))
    for name in ("nav+affordance", "nav-depth"):
        reached, _, bumps = drive(world, name)
        assert reached and len(bumps) <= 1


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "tiny.pt"
    torch.manual_seed(0)
    model = build_model("unet-small")
    torch.save(
        {"format": CHECKPOINT_FORMAT, "arch": "unet-small", "input_size": [64, 48], "model": model.state_dict(), "epoch": 0},
        path,
    )
    return path


TINY = EvalConfig(
    maps="1000",
    runs=1,
    exploration_agents=("frontier", "frontier+affordance"),
    navigation_agents=("nav", "nav+affordance"),
    exploration_steps=25,
    navigation_steps=25,
    coverage_every=5,
    segmentation_frames=2,
    resolution="64x48",
    costmap_every=5,
)


def test_tiny_evaluation_writes_report_plots_replays_and_resumes(tmp_path, tiny_checkpoint):
    report = evaluate(TINY, tiny_checkpoint, tmp_path, quiet=True)
    for key in ("exploration_dense_ratio", "exploration_sparse_ratio", "navigation_success_ratio"):
        assert key in report
    assert report["maps"] == {"dense": [1000], "sparse": []}
    row = report["exploration"]["dense"]["frontier"]
    assert row["runs"] == 1 and row["area_mean"] > 0 and len(row["curve"]["mean"]) == 5
    assert set(report["navigation"]["all"]) == {"nav", "nav+affordance"}
    assert 0.0 <= report["segmentation"]["all"]["iou"] <= 1.0
    assert json.loads((tmp_path / "report.json").read_text())["exploration_dense_ratio"] == report["exploration_dense_ratio"]
    md = (tmp_path / "report.md").read_text()
    assert "frontier+affordance" in md and "IoU" in md
    assert (tmp_path / "coverage.png").stat().st_size > 0 and (tmp_path / "success_vs_damage.png").stat().st_size > 0

    replay = tmp_path / "replays" / "exploration" / "frontier+affordance" / "m1000-r00.mcap"
    with open(replay, "rb") as f:
        summary = make_reader(f).get_summary()
    counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
    # A frame at steps 0, 10, 20 and the last (25); the poses and the local cost map at every step.
    assert counts["/camera/rgb"] == counts["/camera/depth"] == counts[nav_topics.AFFORDANCE] == 4
    assert counts["/tf"] == counts[nav_topics.COSTMAP_LOCAL] == counts["/gt/monsters"] == 26
    assert 2 <= counts[nav_topics.PATH] <= 26 and counts[nav_topics.COSTMAP] == 6
    (walk,) = read_walks(replay)
    assert [f.step for f in walk.frames] == [0, 10, 20, 25]
    assert [(f.log_time_ns - walk.frames[0].log_time_ns) // STEP_NS for f in walk.frames] == [0, 10, 20, 25]  # log time is sim time
    geometric = tmp_path / "replays" / "exploration" / "frontier" / "m1000-r00.mcap"
    with open(geometric, "rb") as f:
        summary = make_reader(f).get_summary()
    assert nav_topics.AFFORDANCE not in {summary.channels[c].topic for c in summary.statistics.channel_message_counts}

    # Resume: a finished episode is skipped; a missing one is run again; the report comes out the same.
    episodes = sorted((tmp_path / "episodes").rglob("*.json"))
    kept = {p: p.stat().st_mtime_ns for p in episodes}
    redo = tmp_path / "episodes" / "navigation" / "nav" / "m1000-r00.json"
    redo.unlink()
    before = (tmp_path / "report.json").read_bytes()
    evaluate(TINY, tiny_checkpoint, tmp_path, quiet=True)
    assert redo.exists()
    assert all(p.stat().st_mtime_ns == t for p, t in kept.items() if p != redo)
    assert (tmp_path / "report.json").read_bytes() == before


def test_a_finished_evaluation_reads_back_from_its_folder_alone_to_the_same_report(tmp_path, tiny_checkpoint):
    checkpoint = tmp_path / "gone.pt"
    checkpoint.write_bytes(tiny_checkpoint.read_bytes())
    evaluate(replace(TINY, replays=False), checkpoint, tmp_path / "eval", quiet=True)
    checkpoint.unlink()  # reading back needs the results only
    evaluation = read_evaluation(tmp_path / "eval")
    write_report(evaluation, tmp_path / "again")
    for name in ("report.json", "report.md"):
        assert (tmp_path / "again" / name).read_bytes() == (tmp_path / "eval" / name).read_bytes()
    assert len(evaluation.results) == 5  # segmentation, 2 navigation and 2 exploration episodes on one map
    with pytest.raises(EvaluateError, match="no report.json"):
        read_evaluation(tmp_path / "again" / "nothing")


def test_bad_settings_are_refused_in_one_line(tmp_path):
    with pytest.raises(ConfigError, match="unknown agent"):
        EvalConfig(exploration_agents=("dqn",))
    with pytest.raises(ConfigError, match="resolution must look like 96x72, got '9x'"):
        EvalConfig(resolution="9x")
    with pytest.raises(EvaluateError, match="needs a model|need a model"):
        evaluate(EvalConfig(maps="1000"), None, tmp_path, quiet=True)
    with pytest.raises(Exception, match="no such checkpoint"):
        evaluate(EvalConfig(maps="1000"), tmp_path / "missing.pt", tmp_path, quiet=True)
    with pytest.raises(ConfigError, match="compare 'a-b': expected A/B"):
        EvalConfig(compare=("a-b",))
    with pytest.raises(EvaluateError, match="--compare names c, which no --model"):
        evaluate(EvalConfig(maps="1000", compare=("a/c",)), {"a": tmp_path / "a.pt", "b": tmp_path / "b.pt"}, tmp_path, quiet=True)
    with pytest.raises(EvaluateError, match="named models"):
        evaluate(EvalConfig(maps="1000", compare=("a/b",)), tmp_path / "a.pt", tmp_path, quiet=True)
    assert not any(tmp_path.iterdir())  # refused before anything is written


def test_two_models_run_every_affordance_agent_once_each_and_share_one_report(tmp_path, tiny_checkpoint):
    other = tmp_path / "other.pt"
    torch.manual_seed(1)
    ckpt = torch.load(tiny_checkpoint, weights_only=True)
    ckpt["model"] = build_model("unet-small").state_dict()
    torch.save(ckpt, other)
    config = replace(TINY, replays=False, compare=("active-40/random-20",))
    report = evaluate(config, parse_models([f"random-20={tiny_checkpoint}", f"active-40={other}"]), tmp_path, quiet=True)
    named = ("frontier+affordance[random-20]", "frontier+affordance[active-40]")
    assert set(report["exploration"]["all"]) == {"frontier", *named}
    assert set(report["navigation"]["all"]) == {"nav", "nav+affordance[random-20]", "nav+affordance[active-40]"}
    assert set(report["segmentation_by_model"]) == {"random-20", "active-40"}
    assert report["segmentation"] == report["segmentation_by_model"]["random-20"]  # the headline's model is the first
    assert report["segmentation_by_model"]["random-20"] != report["segmentation_by_model"]["active-40"]
    first = report["ratios"]["exploration"]["dense"]["frontier+affordance[random-20]"]
    assert report["exploration_dense_ratio"] == first
    assert report["navigation_success_ratio"] == report["ratios"]["navigation"]["all"]["nav+affordance[random-20]"]
    md = (tmp_path / "report.md").read_text()
    for name in (*named, "| random-20 | all |", "| active-40 | all |", "random-20 = `", "| active-40 / random-20 |"):
        assert name in md
    assert set(report["comparisons"]) == {"active-40/random-20"}  # the pair asked for, no other
    with pytest.raises(EvaluateError, match="NAME=CKPT"):
        parse_models([str(tiny_checkpoint), f"b={other}"])


def test_a_rerun_with_another_model_or_episode_length_is_refused_or_recomputed_with_overwrite(tmp_path, tiny_checkpoint):
    one = replace(TINY, tasks=("navigation",), navigation_agents=("nav", "nav+affordance"), navigation_steps=10, replays=False)
    evaluate(one, tiny_checkpoint, tmp_path, quiet=True)
    result = tmp_path / "episodes" / "navigation" / "nav+affordance" / "m1000-r00.json"
    baseline = tmp_path / "episodes" / "navigation" / "nav" / "m1000-r00.json"
    first = {p: p.read_bytes() for p in (result, baseline)}
    torch.manual_seed(1)
    other = tmp_path / "other.pt"
    torch.save({**torch.load(tiny_checkpoint, weights_only=False), "model": build_model("unet-small").state_dict()}, other)
    old_sha, new_sha = sha256_file(tiny_checkpoint), sha256_file(other)

    with pytest.raises(RecipeMismatch) as info:
        evaluate(one, other, tmp_path, quiet=True)
    assert str(info.value) == (
        f"{result}: recorded with model_sha256 {old_sha[:12]}…, this run has {new_sha[:12]}…; use --overwrite or another --out"
    )
    with pytest.raises(RecipeMismatch, match=r"nav/m1000-r00.json: recorded with config.navigation_steps 10, this run has 30; use --overwrite"):
        evaluate(replace(one, navigation_steps=30), tiny_checkpoint, tmp_path, quiet=True)
    assert {p: p.read_bytes() for p in first} == first  # refused before anything ran
    assert json.loads((tmp_path / "report.json").read_text())["recipe"]["model_sha256"] == old_sha

    # --overwrite recomputes what the new model changes; the geometric baseline never read the model and is kept.
    report = evaluate(replace(one, overwrite=True), other, tmp_path, quiet=True)
    assert json.loads(result.read_text())["recipe"]["model_sha256"] == new_sha and baseline.read_bytes() == first[baseline]
    assert report["recipe"]["model_sha256"] == new_sha
    assert json.loads((tmp_path / "report.json").read_text())["recipe"]["config"]["navigation_steps"] == 10
    # A subset of the units (fewer agents) reuses them: which units run is not part of a unit's recipe.
    kept = result.stat().st_mtime_ns
    evaluate(replace(one, navigation_agents=("nav+affordance",)), other, tmp_path, quiet=True)
    assert result.stat().st_mtime_ns == kept


def test_a_checkpoint_rewritten_at_the_same_path_is_loaded_again(tmp_path):
    from l2m.pipeline.evaluation.predictor import model_affordance

    path = tmp_path / "model.pt"
    frame = np.random.default_rng(0).random((48, 64, 4), dtype=np.float32)
    predictions = []
    for seed in (0, 1):
        torch.manual_seed(seed)
        torch.save({"format": CHECKPOINT_FORMAT, "arch": "unet-small", "input_size": [64, 48], "model": build_model("unet-small").state_dict(), "epoch": 0}, path)
        os.utime(path, ns=(seed * 10**9, seed * 10**9))  # two writes within one clock tick would share an mtime
        predictions.append(model_affordance(str(path), device="cpu")(frame))
    assert not np.array_equal(predictions[0], predictions[1]), "the first checkpoint's network was reused"


def test_hazard_pixels_find_the_lava_and_the_monster_in_view():
    # Lava 2-3 m ahead, a monster 5 m ahead behind it; the agent looks down the room.
    world = build_room(8, 4, start=(0.5, 2.0, 0.0), lava=[(2.5, 1.0, 3.5, 3.0)], monsters=[(5.5, 2.0)])
    env = Env(world, EnvConfig(width=64, height=48, monsters=True, depth_noise=0.0))
    obs, info = env.reset(seed=0)
    masks = hazard_pixels(world, env.camera, obs.depth, info.true_pose, info.monsters)
    lava, monster = masks["lava"], masks["monster"]
    assert lava.sum() > 20 and monster.sum() > 20 and not (lava & monster).any()
    assert not (lava & info.navigability).any() and not (monster & info.navigability).any()
    rows = np.nonzero(lava)[0]
    assert rows.min() > env.camera.cy  # lava is floor: below the horizon
    # Without the monster's position nothing is a monster; a room without lava has no lava pixels.
    assert not hazard_pixels(world, env.camera, obs.depth, info.true_pose, np.zeros((0, 2)))["monster"].any()
    plain = build_room(8, 4, start=(0.5, 2.0, 0.0))
    env = Env(plain, EnvConfig(width=64, height=48, monsters=False, depth_noise=0.0))
    obs, info = env.reset(seed=0)
    assert not hazard_pixels(plain, env.camera, obs.depth, info.true_pose, info.monsters)["lava"].any()


def _outputs(root) -> dict[str, bytes]:
    """Every episode result and replay under ``root``, by relative path."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.suffix in (".json", ".mcap") and p.parent != root}


def test_batched_episodes_give_the_same_bytes_for_the_same_batch_and_resume_whole_batches(tmp_path, tiny_checkpoint):
    config = replace(TINY, runs=2, tasks=("exploration", "navigation"), batch=3)
    evaluate(config, tiny_checkpoint, tmp_path / "a", quiet=True)
    evaluate(config, tiny_checkpoint, tmp_path / "b", quiet=True)
    first = _outputs(tmp_path / "a")
    assert len(first) == 16 and first == _outputs(tmp_path / "b")  # 8 episodes: results and replays
    # A kill after some episodes of a batch: the batch runs whole again, so the redone episode shares its ticks
    # with the same others as before (the same bytes), and the finished ones are not rewritten.
    redo = tmp_path / "a" / "episodes" / "navigation" / "nav+affordance" / "m1000-r00.json"
    redo.unlink()
    kept = {p: p.stat().st_mtime_ns for p in (tmp_path / "a" / "episodes").rglob("*.json")}
    evaluate(config, tiny_checkpoint, tmp_path / "a", quiet=True)
    assert _outputs(tmp_path / "a") == first
    assert all(p.stat().st_mtime_ns == t for p, t in kept.items())
    # Batching changes only the model's predictions: the agents that use no model give the same bytes at batch 1.
    evaluate(replace(config, batch=1), tiny_checkpoint, tmp_path / "k1", quiet=True)
    alone = _outputs(tmp_path / "k1")
    geometric = [k for k in first if "affordance" not in k]
    assert len(geometric) == 8 and all(alone[k] == first[k] for k in geometric)


def test_an_agent_step_is_perceive_predict_decide():
    world = build_room(10, 5, start=(1.0, 2.0, 0.0), goal=(9.0, 2.0), lava=[(4.0, 0.0, 5.5, 3.4)])
    actions = []
    for split in (False, True):
        env = Env(world, EnvConfig(width=64, height=48))
        state: dict = {}
        obs, state["info"] = env.reset(seed=0)
        agent = make_agent("frontier+affordance", affordance=perfect_mask_oracle(state), seed=0)
        agent.reset(env.camera, obs.odometry)
        feedback, taken = None, []
        for _ in range(30):
            if split:  # as the lockstep loop runs it: the prediction made outside the agent
                rgbd = agent.perceive(obs)
                action = agent.decide(obs, feedback, agent.affordance(rgbd))
            else:
                action = agent.act(obs, feedback)
            taken.append(action)
            obs, feedback, state["info"] = env.step(action)
        actions.append(taken)
    assert actions[0] == actions[1] and len(set(actions[0])) > 1


def test_coverage_plot_titles_each_split_with_its_own_runs_and_maps(tmp_path, monkeypatch):
    """The two panels share one legend: the counts behind each panel's means must be the panel's own."""
    from l2m.pipeline.evaluation import plots

    figures = []
    monkeypatch.setattr(plots, "save_figure", lambda fig, path: figures.append(fig) or path)
    curve = {"steps": [0, 10], "mean": [1.0, 2.0], "ci95_low": [0.5, 1.5], "ci95_high": [1.5, 2.5]}
    row = lambda runs, maps: {"runs": runs, "maps": maps, "curve": curve}  # noqa: E731
    report = {"exploration": {"all": {}, "dense": {"frontier": row(40, 8), "ppo": row(40, 8)},
                              "sparse": {"frontier": row(35, 7), "ppo": row(30, 6)}},
              "navigation": {}}
    plots.write_plots(report, tmp_path)
    dense, sparse = figures[0].axes[:2]
    assert dense.get_title() == "hazard-dense test maps (8 maps, 40 runs per agent)"
    assert sparse.get_title() == "hazard-sparse test maps (7 maps, 35 runs per agent)"
    assert [line.get_label() for line in dense.get_lines()] == ["frontier", "ppo"]
    assert [line.get_label() for line in sparse.get_lines()] == ["frontier", "ppo (sparse: 30 runs on 6 maps)"]
