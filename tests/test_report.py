"""The report's figures on hand-made episode results: success vs damage, SPL, intervals, p-values, splits."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from l2m.pipeline.evaluate import EvalConfig
from l2m.pipeline.evaluation import stats
from l2m.pipeline.evaluation.markdown import write_markdown
from l2m.pipeline.evaluation.report import aggregate

CONFIG = EvalConfig(
    maps="1000-1011",
    exploration_agents=("frontier", "frontier+affordance"),
    navigation_agents=("nav", "nav+affordance"),
    exploration_steps=30,
    coverage_every=10,
)


def nav(agent, map_seed, reached, damage_at_goal=0.0, travelled=10.0, shortest=10.0, split="dense", run=0):
    return {
        "task": "navigation", "agent": agent, "map_seed": map_seed, "run": run, "split": split, "steps": 100,
        "damage": damage_at_goal if reached else 50.0, "reached": reached,
        "damage_at_goal": damage_at_goal if reached else None, "travelled": travelled, "shortest_path": shortest,
    }  # fmt: skip


def explo(agent, map_seed, area, split="dense", run=0, damage=0.0):
    return {
        "task": "exploration", "agent": agent, "map_seed": map_seed, "run": run, "split": split, "steps": 30,
        "damage": damage, "explored_area": area, "coverage_curve": [0.0, area / 2, area],
    }  # fmt: skip


@pytest.mark.parametrize(
    "k, n, low, high", [(0, 10, 0.0, 0.2775), (10, 10, 0.7225, 1.0), (5, 10, 0.2366, 0.7634), (1, 2, 0.0945, 0.9055)]
)
def test_wilson_interval_matches_the_textbook_values(k, n, low, high):
    lo, hi = stats.wilson_interval(k, n)
    assert lo == pytest.approx(low, abs=1e-4) and hi == pytest.approx(high, abs=1e-4)
    assert stats.wilson_interval(0, 0) is None
    with pytest.raises(ValueError):
        stats.wilson_interval(11, 10)


def test_success_against_every_damage_budget_and_spl():
    results = [
        nav("nav", 1000, True, 0.0, travelled=20.0),  # success, SPL 10 / 20
        nav("nav", 1001, True, 30.0),  # success up from budget 40, SPL 1
        nav("nav", 1002, True, 120.0),  # over the headline budget of 100: a failure there, SPL 0
        nav("nav", 1003, False),
    ]
    row = aggregate(results, CONFIG)["navigation"]["all"]["nav"]
    assert row["trials"] == 4 and row["maps"] == 4
    assert row["success_rate"] == 0.5 and row["reached_any_damage"] == 0.75
    assert row["spl"] == pytest.approx((0.5 + 1.0) / 4)
    curve = row["success_vs_damage"]
    assert curve["budgets"] == [0.0, 20.0, 40.0, 60.0, 80.0, 100.0, 150.0, 200.0, "inf"]
    assert curve["rate"] == [0.25, 0.25, 0.5, 0.5, 0.5, 0.5, 0.75, 0.75, 0.75]
    assert row["success_rate_ci95"] == [round(v, 4) for v in stats.wilson_interval(2, 4)]
    assert curve["rate_ci95"][0] == [round(v, 4) for v in stats.wilson_interval(1, 4)]
    assert row["reached_any_damage_ci95"] == [round(v, 4) for v in stats.wilson_interval(3, 4)]
    low, high = row["spl_ci95"]
    assert 0.0 <= low <= row["spl"] <= high <= 1.0
    assert row["failures"] == {"unknown": 2}  # hand-made results without the scorer's diagnostic fields


def test_failures_are_put_down_to_their_cause():
    base = nav("nav", 1000, False)
    results = [
        base | {"believed_arrived": True, "damage_by_source": {"lava": 0.0, "monster": 0.0}},
        base | {"map_seed": 1001, "believed_arrived": False, "damage_by_source": {"lava": 0.0, "monster": 0.0}},
        nav("nav", 1002, True, 120.0) | {"damage_by_source": {"lava": 100.0, "monster": 20.0}},
        nav("nav", 1003, True, 140.0) | {"damage_by_source": {"lava": 20.0, "monster": 120.0}},
        nav("nav", 1004, True, 10.0) | {"damage_by_source": {"lava": 0.0, "monster": 10.0}},
    ]
    row = aggregate(results, CONFIG)["navigation"]["all"]["nav"]
    assert row["failures"] == {"damage:lava": 1, "damage:monster": 1, "drift": 1, "timeout": 1}


def test_a_ratio_over_a_baseline_of_zero_is_null_with_no_interval():
    results = [nav("nav", s, False) for s in range(1000, 1004)] + [nav("nav+affordance", s, s < 1002) for s in range(1000, 1004)]
    report = aggregate(results, CONFIG)
    assert report["navigation"]["all"]["nav"]["success_rate"] == 0.0
    assert report["navigation_success_ratio"] is None and report["navigation_success_ratio_ci95"] is None
    # The paired test still says something: two of four maps better, none worse.
    assert report["navigation_success_ratio_p_value"] == pytest.approx(0.5)  # 8 of 16 sign flips reach |mean| >= 0.5
    assert report["exploration_dense_ratio"] is None  # no exploration results at all


def test_dense_and_sparse_results_are_split_and_all_is_their_union():
    results = [explo("frontier", 1000, 10.0, "dense"), explo("frontier+affordance", 1000, 30.0, "dense")]
    results += [explo("frontier", 1001, 40.0, "sparse"), explo("frontier+affordance", 1001, 40.0, "sparse")]
    report = aggregate(results, CONFIG)
    assert report["maps"] == {"dense": [1000], "sparse": [1001]}
    assert report["exploration"]["dense"]["frontier"]["area_mean"] == 10.0
    assert report["exploration"]["sparse"]["frontier"]["area_mean"] == 40.0
    assert report["exploration"]["all"]["frontier"]["area_mean"] == 25.0
    assert report["exploration_dense_ratio"] == 3.0 and report["exploration_sparse_ratio"] == 1.0
    assert report["ratios"]["exploration"]["all"]["frontier+affordance"] == pytest.approx(70 / 50)
    # One map: every bootstrap resample is that map, so the interval is the point.
    assert report["exploration_dense_ratio_ci95"] == [3.0, 3.0]
    assert report["exploration"]["dense"]["frontier"]["area_mean_ci95"] == [10.0, 10.0]


def test_sign_flip_p_value_on_constructed_cases():
    assert stats.sign_flip_p_value(np.ones(5), seed=0) == pytest.approx(2 / 32)  # only all-+ and all-- reach the mean
    assert stats.sign_flip_p_value(np.array([1.0, -1.0, 1.0, -1.0]), seed=0) == 1.0  # mean 0: every flip reaches it
    # |3 + 2 - 2| = 3 is reached by +-(3, 2, 2), +-(3, 2, -2), +-(3, -2, 2), not by +-(3, -2, -2): 6 of 8.
    assert stats.sign_flip_p_value(np.array([3.0, 2.0, -2.0]), seed=0) == pytest.approx(6 / 8)
    assert stats.sign_flip_p_value(np.zeros(0), seed=0) is None
    # 20 maps: seeded Monte Carlo. |d| = 1 everywhere with 6 negatives: exact p = P(|20 - 2K| >= 8), K ~ Bin(20, 1/2).
    d = np.array([1.0] * 14 + [-1.0] * 6)
    exact = sum(math.comb(20, k) for k in range(21) if abs(20 - 2 * k) >= 8) / 2**20
    p = stats.sign_flip_p_value(d, seed=7)
    assert p == stats.sign_flip_p_value(d, seed=7)
    assert abs(p - exact) < 0.02


def test_affordance_better_on_every_map_gives_the_exact_paired_p_value_and_an_interval_above_one():
    results = []
    for k, seed in enumerate(range(1000, 1006)):
        results += [explo("frontier", seed, 10.0 + k), explo("frontier+affordance", seed, 2 * (10.0 + k) + 1)]
    report = aggregate(results, CONFIG)
    assert report["exploration_dense_ratio_p_value"] == pytest.approx(2 / 64)
    low, high = report["exploration_dense_ratio_ci95"]
    assert 2.0 < low <= report["exploration_dense_ratio"] <= high < 2.2


def test_ratio_interval_of_a_constant_ratio_is_that_ratio_and_unbounded_ends_are_null():
    num = [np.array([2.0, 4.0]), np.array([6.0])]
    den = [np.array([1.0, 2.0]), np.array([3.0])]
    assert stats.bootstrap_ratio_interval(num, den, seed=0) == (2.0, 2.0)
    low, high = stats.bootstrap_ratio_interval([np.array([1.0]), np.array([1.0])], [np.array([0.0]), np.array([1.0])], seed=0)
    assert low == 1.0 and high is None  # resamples of the map where the baseline is 0 alone are unbounded


def test_report_is_deterministic_and_the_markdown_shows_intervals_and_p_values():
    results = []
    for seed in range(1000, 1008):
        split = "dense" if seed % 2 else "sparse"
        for run in range(2):
            results += [explo("frontier", seed, 10.0 + seed % 5 + run, split, run), explo("frontier+affordance", seed, 15.0 + seed % 3, split, run)]
            results += [nav("nav", seed, seed % 3 == 0, split=split, run=run), nav("nav+affordance", seed, seed % 4 != 0, split=split, run=run)]
    first = json.dumps(aggregate(results, CONFIG))
    assert json.dumps(aggregate(list(reversed(results)), CONFIG)) == first
    report = json.loads(first)
    row = report["exploration"]["dense"]["frontier"]
    assert row["runs"] == 8 and row["maps"] == 4
    assert row["area_mean_ci95"][0] <= row["area_mean"] <= row["area_mean_ci95"][1]
    curve = row["curve"]
    assert all(lo <= m <= hi for lo, m, hi in zip(curve["ci95_low"], curve["mean"], curve["ci95_high"]))
    for key in ("exploration_dense_ratio", "exploration_sparse_ratio", "navigation_success_ratio"):
        assert report[key] is not None and 0.0 < report[f"{key}_p_value"] <= 1.0
        low, high = report[f"{key}_ci95"]
        assert low <= report[key] <= (math.inf if high is None else high)  # None: a resample's baseline was 0
    report["config"] = {}
    md = write_markdown(report)
    ci = report["exploration_dense_ratio_ci95"]
    assert f"| `exploration_dense_ratio` | {report['exploration_dense_ratio']:.2f} | [{ci[0]:.2f}, {ci[1]:.2f}] |" in md
    assert "sign-flip" in md and "Wilson" in md
    p = report["exploration_dense_ratio_p_value"]
    assert f"[{ci[0]:.2f}, {ci[1]:.2f}] | {'< 0.001' if p < 0.001 else f'{p:.3f}'} |" in md
    report["exploration_dense_ratio_p_value"] = 0.00006  # the smallest p of 15 maps' exact test: never shown as 0
    assert "| < 0.001 |" in write_markdown(report)


def test_each_hazard_is_scored_on_its_own_pixels_against_every_false_alarm():
    seg = dict(task="segmentation", model="", frames=4, tp=60, fp=20, fn=20, tn=900)
    results = [
        {**seg, "map_seed": 1000, "split": "dense", "lava_tp": 30, "lava_fn": 10, "monster_tp": 5, "monster_fn": 5},
        {**seg, "map_seed": 1001, "split": "sparse", "lava_tp": 0, "lava_fn": 0, "monster_tp": 0, "monster_fn": 0},
    ]
    row = aggregate(results, CONFIG)["segmentation"]["dense"]
    assert row["iou"] == pytest.approx(60 / 100)
    assert row["iou_lava"] == pytest.approx(30 / (30 + 10 + 20), abs=1e-4) and row["recall_lava"] == 0.75
    assert row["iou_monster"] == pytest.approx(5 / (5 + 5 + 20), abs=1e-4) and row["lava_pixels"] == 40
    sparse = aggregate(results, CONFIG)["segmentation"]["sparse"]
    assert sparse["recall_lava"] is None and sparse["iou_lava"] == 0.0  # no lava seen: recall undefined
    old = [{k: v for k, v in results[0].items() if not k.startswith(("lava", "monster"))}]
    assert "iou_lava" not in aggregate(old, CONFIG)["segmentation"]["dense"]  # results from before the split


def test_the_report_is_the_same_bytes_whatever_the_order_of_its_results():
    # Float sums depend on their order: a resumed evaluation lists its results in another order, and one
    # curve point of the full protocol's report came out 182.79 once and 182.789 the other time. These
    # areas make the order visible in the first digit (1e16 + 1 - 1e16 is 0 or 1).
    import itertools

    results = [explo("frontier", 1001 + 2 * i, v, "dense") for i, v in enumerate([1e16, 1.0, -1e16])]
    reports = {json.dumps(aggregate([results[i] for i in order], CONFIG)) for order in itertools.permutations(range(3))}
    assert len(reports) == 1


def seg(model, map_seed, tp, fp, fn, lava=(0, 0), split="dense"):
    return {"task": "segmentation", "model": model, "map_seed": map_seed, "split": split, "frames": 4, "tp": tp, "fp": fp,
            "fn": fn, "tn": 1000, "lava_tp": lava[0], "lava_fn": lava[1], "monster_tp": 0, "monster_fn": 0}  # fmt: skip


def test_pooled_interval_of_a_constant_rate_is_that_rate_and_of_equal_models_their_difference_zero():
    hits, totals = np.array([1.0, 2.0, 3.0]), np.array([4.0, 8.0, 12.0])
    assert stats.bootstrap_pooled_interval(hits, totals, seed=0) == pytest.approx((0.25, 0.25))
    assert stats.bootstrap_pooled_interval(hits, totals, seed=0, baseline=(hits, totals)) == (0.0, 0.0)
    assert stats.bootstrap_pooled_interval(np.zeros(0), np.zeros(0), seed=0) is None
    low, high = stats.bootstrap_pooled_interval(np.array([1.0, 9.0]), np.array([10.0, 10.0]), seed=0)
    assert low < 0.5 < high and low >= 0.1 and high <= 0.9  # pooled over resampled maps: between the two maps' rates


def test_swap_p_value_on_constructed_cases():
    same = (np.array([3.0, 5.0, 2.0]), np.array([10.0, 10.0, 10.0]))
    assert stats.swap_p_value(same, same, seed=0) == 1.0  # every swap leaves the difference at 0
    better = (np.full(5, 9.0), np.full(5, 10.0))
    worse = (np.full(5, 1.0), np.full(5, 10.0))
    # Only no swap and swapping every map reach |0.9 - 0.1|: 2 of the 2**5 assignments.
    assert stats.swap_p_value(better, worse, seed=0) == pytest.approx(2 / 32)
    assert stats.swap_p_value(worse, better, seed=0) == pytest.approx(2 / 32)
    assert stats.swap_p_value((np.zeros(0), np.zeros(0)), (np.zeros(0), np.zeros(0)), seed=0) is None


def test_two_models_are_compared_on_the_maps_both_ran_with_intervals_and_p_values():
    config = replace(CONFIG, compare=("a/b",))
    results = []
    for i, map_seed in enumerate(range(1000, 1006)):
        results += [seg("a", map_seed, 80, 10, 10, lava=(40, 10)), seg("b", map_seed, 50, 25, 25, lava=(40, 10))]
        for run in range(2):  # a reaches on every map, b on none
            results += [nav("nav+affordance[a]", map_seed, True, run=run), nav("nav+affordance[b]", map_seed, False, run=run)]
    results.append(seg("a", 1009, 0, 0, 100))  # a map only a ran: left out of the paired figures
    row = aggregate(results, config)["comparisons"]["a/b"]
    assert row["navigation_success_ratio"] is None  # b succeeds nowhere: a ratio over 0 is null
    assert row["iou_difference"] == pytest.approx(0.8 - 0.5)
    assert row["iou_difference_ci95"] == pytest.approx([0.3, 0.3])  # the same counts on every map
    assert row["iou_difference_p_value"] == pytest.approx(2 / 64)
    # Lava: the same hits and misses, but b's false alarms are 2.5x a's.
    assert row["iou_lava_difference"] == pytest.approx(40 / 60 - 40 / 75, abs=1e-4)
    results += [nav("nav+affordance[b]", 1000, True, run=2)]
    row = aggregate(results, config)["comparisons"]["a/b"]
    assert row["navigation_success_ratio"] == pytest.approx(1.0 / (1 / 13))
    assert 0 < row["navigation_success_ratio_p_value"] <= 2 / 64
    md = write_markdown(aggregate(results, config) | {"config": {}})
    assert "| a / b | 13.00 " in md and "| 0.300 [0.300, 0.300], p = 0.031 |" in md
