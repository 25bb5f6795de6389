"""compare-sampling's replicates: the pooled evaluation and the per-replicate tables of its report."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
from l2m.errors import ConfigError
from l2m.pipeline.compare_sampling import CompareConfig, CompareError, compare_sampling, pool_replicates, pooled, replicate_dir
from l2m.pipeline.evaluate import EvalConfig, EvaluateError, Evaluation
from l2m.pipeline.train_config import TrainConfig
from l2m.pipeline.evaluation.markdown import write_markdown
from l2m.pipeline.evaluation.report import aggregate

ROOT = Path(__file__).resolve().parents[1]

CONFIG = EvalConfig(maps="1000-1001", tasks=("navigation", "segmentation"), navigation_agents=("nav", "nav+affordance[a]", "nav+affordance[b]"),
                    compare=("a/b",))  # fmt: skip


def nav(agent, map_seed, reached, run=0):
    return {"task": "navigation", "agent": agent, "map_seed": map_seed, "run": run, "split": "dense", "steps": 100, "damage": 0.0,
            "reached": reached, "damage_at_goal": 0.0 if reached else None, "travelled": 10.0, "shortest_path": 10.0}  # fmt: skip


def seg(model, map_seed, tp):
    return {"task": "segmentation", "agent": model, "model": model, "map_seed": map_seed, "split": "dense", "frames": 4,
            "tp": tp, "fp": 10, "fn": 10, "tn": 100, "lava_tp": 1, "lava_fn": 1, "monster_tp": 1, "monster_fn": 1}  # fmt: skip


def replicate(a_reaches: bool, seed: int) -> Evaluation:
    results = [seg("a", m, 80 if seed == 0 else 30) for m in (1000, 1001)] + [seg("b", m, 50) for m in (1000, 1001)]
    results += [nav("nav", m, False) for m in (1000, 1001)]  # the twin: the same episodes in every replicate
    results += [nav("nav+affordance[a]", m, a_reaches) for m in (1000, 1001)] + [nav("nav+affordance[b]", m, True) for m in (1000, 1001)]
    samples = {"nav+affordance[a]": {"learned": "affordance model", "samples": 100 + seed, "unit": "labelled frames"}}
    return Evaluation(CONFIG, results, {"a": f"r{seed}/a.pt", "b": f"r{seed}/b.pt"}, {"a": f"sha-a{seed}", "b": f"sha-b{seed}"}, {}, samples)


def test_pooled_counts_every_replicate_of_the_models_and_the_model_free_twin_once():
    both = pooled([replicate(True, 0), replicate(False, 1)])
    agents = [r["agent"] for r in both.results if r["task"] == "navigation"]
    assert agents.count("nav") == 2  # one per map, not one per map and replicate
    assert agents.count("nav+affordance[a]") == 4 and agents.count("nav+affordance[b]") == 4
    assert sum(r["task"] == "segmentation" for r in both.results) == 8
    assert both.model == {"a": ["r0/a.pt", "r1/a.pt"], "b": ["r0/b.pt", "r1/b.pt"]}
    assert both.samples["nav+affordance[a]"]["samples"] == 100  # the mean of 100 and 101, rounded half to even
    report = aggregate(both.results, both.config)
    assert report["navigation"]["all"]["nav+affordance[a]"]["success_rate"] == 0.5  # reached in replicate 0 only
    assert report["comparisons"]["a/b"]["navigation_success_ratio"] == 0.5
    # Segmentation pools both replicates' pixels on each map: a (80 + 30 hits of 100 and 50) against b (50 of 70, twice).
    assert report["segmentation_by_model"]["a"]["all"]["maps"] == 2
    assert report["segmentation_by_model"]["a"]["all"]["iou"] == pytest.approx(220 / 300, abs=1e-4)
    assert report["comparisons"]["a/b"]["iou_difference"] == pytest.approx(220 / 300 - 50 / 70, abs=1e-4)


def test_the_pooled_report_shows_each_replicate_beside_the_pooled_figures():
    from l2m.pipeline.compare_sampling import replicate_summary

    reports = [aggregate(replicate(reaches, seed).results, CONFIG) for seed, reaches in enumerate((True, False))]
    loops = {"active": {"rounds": [{"hazard_walk_fraction": 0.1}, {"hazard_walk_fraction": 0.25}]}, "random": {"rounds": [{"hazard_walk_fraction": 0.125}]}}
    summary = [replicate_summary(r, 7 + r, report, loops) for r, report in enumerate(reports)]
    assert summary[0]["models"]["a"]["success_rate"] == 1.0 and summary[1]["models"]["a"]["success_rate"] == 0.0
    md = write_markdown(aggregate(pooled([replicate(True, 0), replicate(False, 1)]).results, CONFIG) | {"replicates": summary, "config": {}})
    assert "## Replicates" in md and "replicate 1 (seed 8)" in md
    assert "| 0 | a / b | 1.00 " in md and "| 1 | a / b | 0.00 " in md  # each replicate's own ratio
    assert "| 1 | 0.25 | 0.12 |" in md  # the active rounds' hazard-walk fraction, round 0 (random) left out


def test_replicates_live_beside_the_first_and_must_be_at_least_one(tmp_path):
    assert replicate_dir(tmp_path, 0) == tmp_path and replicate_dir(tmp_path, 2) == tmp_path / "replicate-2"
    config = CompareConfig(scale=0.01, replicates=2)
    first, second = config.loops(0)["active"], config.loops(1)["active"]
    assert second.seed == first.seed + 1 and second.train.seed == first.train.seed + 1
    with pytest.raises(ConfigError, match="replicates"):
        CompareConfig(replicates=0)


TINY = CompareConfig(
    scale=0.0004, maps="0,1", resolution="64x48", replicates=2,
    train=TrainConfig(epochs=1, batch_size=8, threads=1),  # one thread: on 2 busy cores more ran several times slower
    eval=replace(CompareConfig().eval, maps="1000,1001", runs=1, navigation_steps=25, segmentation_frames=3, success_radius=200.0),
)  # fmt: skip
RESULTS = ("*/loop.json", "eval/report.json", "eval/episodes/**/*.json")  # what pooling reads of a replicate


def results_only(replicate: Path, to: Path) -> Path:
    """A copy of a finished replicate's results, without its logs, shards and models (what one would keep or send)."""
    for pattern in RESULTS:
        for path in replicate.glob(pattern):
            target = to / path.relative_to(replicate)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(path, target)
    return to


@pytest.fixture(scope="module")
def two_replicates(tmp_path_factory) -> tuple[Path, Path, Path]:
    """A tiny two-replicate comparison, pooled in one run, and each replicate's results copied apart."""
    out = tmp_path_factory.mktemp("compare")
    compare_sampling(TINY, out, quiet=True)
    copies = tmp_path_factory.mktemp("copies")
    return out, results_only(out, copies / "r0"), results_only(replicate_dir(out, 1), copies / "r1")


def test_replicates_run_apart_pool_from_their_results_alone_to_the_report_of_one_run(two_replicates, tmp_path):
    out, r0, r1 = two_replicates
    assert not list(r0.rglob("*.pt")) and not list(r0.rglob("*.parquet")) and not list(r0.rglob("*.mcap"))
    report = pool_replicates([r0, r1], tmp_path / "pooled")
    for name in ("report.json", "report.md"):
        assert (tmp_path / "pooled" / name).read_bytes() == (out / "pooled" / name).read_bytes()
    assert [row["seed"] for row in report["replicates"]] == [0, 1]


def test_pooling_refuses_the_same_replicate_twice_or_one_alone(two_replicates, tmp_path):
    _, r0, _ = two_replicates
    with pytest.raises(CompareError, match="are the same replicate"):
        pool_replicates([r0, r0], tmp_path / "p")
    with pytest.raises(CompareError, match="at least two"):
        pool_replicates([r0], tmp_path / "p")
    assert not (tmp_path / "p" / "report.json").exists()


def test_pooling_refuses_another_comparison_a_missing_episode_or_an_edited_one_naming_the_folder(two_replicates, tmp_path):
    _, r0, r1 = two_replicates
    other = Path(shutil.copytree(r1, tmp_path / "other"))
    loop_json = other / "random" / "loop.json"
    loop_json.write_text(loop_json.read_text().replace('"frames_per_round": 8', '"frames_per_round": 9'))
    with pytest.raises(CompareError, match=f"{other / 'random'}: not a replicate of .*frames_per_round"):
        pool_replicates([r0, other], tmp_path / "p")

    missing = Path(shutil.copytree(r1, tmp_path / "missing"))
    episode = next((missing / "eval" / "episodes" / "navigation").rglob("*.json"))
    episode.unlink()
    with pytest.raises(EvaluateError, match=f"{missing / 'eval'}: 1 of .* units have no readable result"):
        pool_replicates([r0, missing], tmp_path / "p")

    edited = Path(shutil.copytree(r1, tmp_path / "edited"))
    episode = next((edited / "eval" / "episodes" / "navigation").rglob("m1000-r00.json"))
    result = json.loads(episode.read_text())
    episode.write_text(json.dumps(result | {"reached": not result["reached"]}))
    with pytest.raises(EvaluateError, match="differ from those of its episodes"):
        pool_replicates([r0, edited], tmp_path / "p")
    assert not (tmp_path / "p").exists() or not (tmp_path / "p" / "report.json").exists()


def test_pool_sampling_on_the_command_line_exits_2_in_one_line_for_a_folder_that_is_not_a_comparison(two_replicates, tmp_path):
    _, r0, _ = two_replicates
    done = subprocess.run([sys.executable, str(ROOT / "cli.py"), "pool-sampling", str(r0), str(tmp_path), "--out", str(tmp_path / "p")],
                          capture_output=True, text=True)  # fmt: skip
    assert done.returncode == 2
    assert len(done.stderr.strip().splitlines()) == 1 and f"{tmp_path / 'eval'}: no report.json" in done.stderr
