"""reproduce: the whole chain at a tiny scale, paper.md against the sub-stages' own reports, resume, refusal.

The chain is the real one (collect, label, train, the protocol, compare-sampling's three loops and seven
trainings, its evaluation) on 2 train maps at 64x48, 40 frames (scale 0.0004), one epoch, 25-step
episodes on 2 test maps: ~40 s here. A 200 m success radius makes every navigation trial succeed at
once, so the navigation rows have figures to check (at 25 steps no trial would reach its goal).
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
from l2m.errors import ConfigError, L2MError
from l2m.pipeline.compare_sampling import CompareConfig
from l2m.pipeline.evaluate import EvalConfig, Evaluation
from l2m.pipeline.reproduce import ReproduceConfig, paper_markdown, reading, reproduce, versus
from l2m.pipeline.train_config import TrainConfig

ROOT = Path(__file__).resolve().parents[1]

TINY = ReproduceConfig(
    scale=0.0004,
    maps="0,1",
    resolution="64x48",
    train=TrainConfig(epochs=1, batch_size=8, threads=1),  # one thread: on 2 busy cores more ran several times slower
    evaluate=EvalConfig(maps="1000,1001", runs=1, exploration_steps=25, navigation_steps=25, segmentation_frames=3,
                        coverage_every=5, success_radius=200.0),
    sampling_eval=replace(CompareConfig().eval, maps="1000,1001", runs=1, navigation_steps=25, segmentation_frames=3, success_radius=200.0),
)
# What collect.json and label.json record of the run that wrote them: its wall time and the work it did.
RUN_RECORD = {"seconds", "frames_per_s", "files_written", "files_skipped", "shards_written", "shards_skipped", "frames_labelled_now"}
UNIT_OUTPUTS = (".mcap", ".parquet", ".pt")


def table(text: str) -> dict[str, list[str]]:
    """paper.md's rows: figure -> its other cells."""
    rows = [line.strip("|").split(" | ") for line in text.splitlines() if line.startswith("| ") and not line.startswith("| figure")]
    return {cells[0].strip(): [c.strip() for c in cells[1:]] for cells in rows}


def cell(value: float, interval: list, p: float) -> str:
    low, high = ("∞" if v is None else f"{v:.2f}" for v in interval)
    return f"{value:.2f} [{low}, {high}], p " + ("< 0.001" if p < 0.001 else f"= {p:.3f}")


def snapshot(root: Path) -> dict[str, object]:
    """Every file's bytes (collect.json and label.json without their run's record; no lock files)."""
    out: dict[str, object] = {}
    for path in sorted(root.rglob("*")):
        if not path.is_file() or path.name == ".lock":
            continue
        key = str(path.relative_to(root))
        if path.name in ("collect.json", "label.json"):
            out[key] = {k: v for k, v in json.loads(path.read_text()).items() if k not in RUN_RECORD}
        else:
            out[key] = path.read_bytes()
    return out


def test_the_chain_end_to_end_its_paper_md_resume_and_refusal(tmp_path):
    lines: list[str] = []
    text = reproduce(TINY, tmp_path, quiet=True, say=lines.append)
    assert [line.split(":")[0] for line in lines] == ["collect", "label", "train", "evaluate", "compare-sampling", "paper"]
    assert (tmp_path / "paper.md").read_text() == text

    main = json.loads((tmp_path / "eval" / "report.json").read_text())
    sampling = json.loads((tmp_path / "compare" / "eval" / "report.json").read_text())
    agents = set(main["navigation"]["all"]) | set(main["exploration"]["all"])
    assert {"frontier", "frontier+affordance", "frontier-depth", "random", "nav", "nav+affordance", "nav-depth", "nav-replan1"} <= agents
    rows = table(text)

    def ours(figure: str) -> str:
        return next(cells[1] for name, cells in rows.items() if name.startswith(figure))

    key = "exploration_dense_ratio"
    assert ours("exploration, hazard-dense maps: explored area") == cell(main[key], main[key + "_ci95"], main[key + "_p_value"])
    key = "navigation_success_ratio"
    assert main[key] == 1.0  # every trial reached its goal (the 200 m radius)
    assert ours("navigation success, model on 100k frames (ours: the main model)") == cell(main[key], main[key + "_ci95"], main[key + "_p_value"])
    nav = sampling["ratios"]["navigation"]["all"]
    for model, figure in (("random-20", "model on 20k"), ("random-100", "model on 100k frames (ours: random-100)")):
        agent = f"nav+affordance[{model}]"
        assert ours(f"navigation success, {figure}") == cell(nav[agent], nav[agent + "_ci95"], nav[agent + "_p_value"])
    for pair, figure in (("active-40/random-100", "active 40 % / random 100 %"), ("active-100/random-100", "active 100 % / random 100 %"),
                         ("active-40/random-40", "active 40 % / random 40 %")):
        row = sampling["comparisons"][pair]
        assert ours(figure) == cell(row["navigation_success_ratio"], row["navigation_success_ratio_ci95"], row["navigation_success_ratio_p_value"])
    for figure in ("exploration, hazard-dense maps: frontier+affordance / ppo", "navigation success: nav+affordance / ppo-nav"):
        assert ours(figure).startswith("not run: no PPO model")
    for figure in ("exploration, hazard-sparse maps: human", "navigation success: human"):
        assert ours(figure).startswith("not run: no human episodes")
    assert main["versus"] == {}  # no PPO model, no human episodes
    frames = main["samples"]["nav+affordance"]["samples"]  # the main model's training frames, from its checkpoint
    assert f"trained on {frames:,} of" in text
    assert "PPO policies" not in text
    # With PPO agents in the protocol, paper.md says what each policy trained on (the paper's are 2M samples).
    ppo = {"ppo": {"learned": "PPO policy", "samples": 1_000_448, "unit": "env steps"},
           "ppo-nav": {"learned": "PPO policy", "samples": 2_000_896, "unit": "env steps"}}
    built = {"collect": {"walks": 2}, "label": {"frames": 40}, "train": {"train_frames": 32}}  # what paper.md reads of the chain
    with_ppo = paper_markdown(TINY, built, main | {"samples": main["samples"] | ppo}, sampling)
    assert "PPO policies (`--rl-models`): `ppo` 1,000,448, `ppo-nav` 2,000,896 env steps (the paper: the best of 3 runs of 2M)" in with_ppo

    # A second run does no work (no unit output written again) and leaves the same bytes.
    before = snapshot(tmp_path)
    stamps = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*") if p.suffix in UNIT_OUTPUTS or p.parent.parent.name == "episodes"}
    assert len(stamps) > 20
    assert reproduce(TINY, tmp_path, quiet=True, say=lambda line: None) == text
    assert snapshot(tmp_path) == before
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    collected, labelled = (json.loads((tmp_path / f).read_text()) for f in ("logs/collect.json", "dataset/label.json"))
    assert collected["files_written"] == 0 and labelled["shards_written"] == 0 and labelled["frames_labelled_now"] == 0

    # Another recipe into the same folder: one line, before any stage runs.
    res = subprocess.run([sys.executable, str(ROOT / "cli.py"), "reproduce", "--out", str(tmp_path), "--scale", "0.0005", "--quiet"],
                         capture_output=True, text=True)
    assert res.returncode == 2 and res.stdout == ""
    assert res.stderr.count("\n") == 1 and "reproduce.json: recorded with scale 0.0004, this run has 0.0005; use another --out" in res.stderr
    assert snapshot(tmp_path) == before


def nav_result(agent: str, map_seed: int, reached: bool) -> dict:
    return {"task": "navigation", "agent": agent, "map_seed": map_seed, "run": 0, "split": "dense", "reached": reached,
            "damage_at_goal": 0.0 if reached else None}


def test_versus_pairs_an_affordance_agent_with_ppo_only_where_both_ran():
    config = EvalConfig(maps="1000-1003", tasks=("navigation",), navigation_agents=("nav+affordance", "ppo-nav"))
    results = [nav_result("nav+affordance", m, True) for m in range(1000, 1004)]
    results += [nav_result("ppo-nav", m, m == 1000) for m in range(1000, 1004)]
    figures = versus(Evaluation(config, results, None, None, {}, {}))
    assert list(figures) == ["navigation/all/nav+affordance/ppo-nav"]  # no exploration, no human: not computed
    row = figures["navigation/all/nav+affordance/ppo-nav"]
    assert row["ratio"] == 4.0 and row["ci95"][0] >= 1.0 and 0 < row["p_value"] <= 1


def test_reading_says_how_our_interval_stands_to_the_papers_claim():
    figure = {"x": 1.3, "x_ci95": [1.1, 1.5], "x_p_value": 0.01}
    assert reading(("about", 1.45), figure) == "the paper's value is inside our interval"
    assert reading(("about", 1.6), figure) == "ours is smaller"
    assert reading(("above", 1.0), figure) == "holds (interval above 1, p < 0.05)"
    assert reading(("above", 1.1), figure) == "not shown (interval contains 1.1)"
    assert reading(("above", 1.0), figure | {"x_p_value": 0.125}) == "not shown (p ≥ 0.05)"  # the interval alone is not enough
    assert reading(("above", 1.0), {"x": 0.5, "x_ci95": [0.2, 0.9], "x_p_value": 0.01}) == "fails (interval below 1, p < 0.05)"
    assert reading(("above", 1.0), {"x": 3.0, "x_ci95": [0.8, None], "x_p_value": 0.5}) == "not shown (interval contains 1)"  # an open end
    assert reading(None, figure) == "-"


def test_a_bad_scale_is_refused_in_the_config():
    for scale in (2.0, 0.00001):  # above the paper's sizes; under 5 frames of budget
        with pytest.raises(ConfigError, match="scale"):
            ReproduceConfig(scale=scale)


def test_a_missing_ppo_model_or_human_folder_is_refused_before_any_stage_writes(tmp_path):
    out = tmp_path / "repro"
    with pytest.raises(L2MError, match=r"nowhere\.zip: no such PPO model"):
        reproduce(replace(TINY, rl_models=(str(tmp_path / "nowhere.zip"),)), out, quiet=True)
    with pytest.raises(L2MError, match="no episodes/ folder"):
        reproduce(replace(TINY, human=str(tmp_path / "no-play")), out, quiet=True)
    assert not out.exists()
