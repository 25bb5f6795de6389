"""The evaluation's figures: the aggregation of episode results into one report (:mod:`.markdown` writes
it as report.md, :mod:`.plots` draws it).

Keys of the report (all numbers are plain JSON):

- ``exploration[split][agent]``: maps, runs, explored area at the end (mean,
  min, max) [m²], damage and steps (mean), deaths (episodes ended by damage) and
  the death rate, and the coverage curve (``steps``, ``mean``, ``min``, ``max``,
  ``ci95_low``, ``ci95_high``); split is ``dense``, ``sparse`` or ``all``.
- ``navigation[split][agent]``: maps, trials, success rate and SPL at the
  headline damage budget, mean damage, reached at any damage,
  ``success_vs_damage`` (budgets, rates, ``rate_ci95``) and ``failures`` (trials
  per cause, :func:`failure_cause`).
- ``segmentation[split]``: IoU, precision, recall of the non-navigable class, frames; and per hazard
  (lava, monster) ``iou_<kind>`` (its pixels' hits over hits, misses and every false alarm), ``recall_<kind>``
  and ``<kind>_pixels``. An IoU is pooled over the maps' pixels; its interval resamples maps.
- ``ratios[task][split]``: each affordance agent over its geometric twin
  (``ratios[task + "_vs_depth"]``: over the depth-image geometric agent); the
  headline ratios ``exploration_dense_ratio``, ``exploration_sparse_ratio``
  (``frontier+affordance`` over ``frontier``, explored area) and
  ``navigation_success_ratio`` (``nav+affordance`` over ``nav``, success rate
  over all maps), and the same three ``*_vs_depth``, at the top level. A ratio
  over a baseline of 0 is ``null``, and so is its interval.
- Several models (agents named ``agent[model]``): ratios are per named agent, the
  headline ratios and ``segmentation`` are the first model's, and
  ``segmentation_by_model[model][split]`` holds every model's.
- ``comparisons["A/B"]`` (one per ``compare`` pair of the config): model A against
  model B on the maps both ran, ``navigation_success_ratio`` (``nav+affordance[A]``
  over ``nav+affordance[B]``, all maps) and ``iou_difference``,
  ``iou_<kind>_difference`` (A's segmentation IoU minus B's), each with its
  interval and p-value (for an IoU, the permutation swaps the two models' counts
  on each map).

Beside every mean and rate ``<figure>`` sits ``<figure>_ci95: [low, high]``, its
95% interval (:mod:`~l2m.pipeline.evaluation.stats`: Wilson for rates, a percentile
bootstrap over maps for means and ratios; an unbounded end is ``null``), and
beside every ratio ``<ratio>_p_value``, the paired sign-flip permutation test
over maps of the per-map difference behind it. Resamples are seeded per figure,
so the report is the same bytes for the same results.

- ``samples[agent]`` (added by evaluate): what an agent's learned part consumed,
  ``learned``, ``samples`` and their ``unit`` (the affordance model's labelled
  training frames, a PPO policy's env steps).
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

import numpy as np

from l2m.sim.world import HAZARDS

from . import stats
from .protocol import base_agent, uses_model

SPLITS = ("dense", "sparse", "all")
DEPTH = "-depth"  # the suffix of the depth-image geometric agents, the stronger baseline


def _twin(agent: str) -> str:
    return base_agent(agent).removesuffix("+affordance")


def _first(agents, base: str) -> str:
    """The first model's name of agent ``base`` (the headline's), ``base`` itself with one unnamed model."""
    return next((a for a in agents if base_agent(a) == base), base)


def _ratio(num: float | None, den: float | None) -> float | None:
    if num is None or den is None or den == 0:
        return None
    return round(num / den, 4)


def _in(result: dict, split: str) -> bool:
    return split == "all" or result["split"] == split


def _maps(rs: list[dict]) -> list[int]:
    return sorted({r["map_seed"] for r in rs})


def _per_map(rs: list[dict], value, maps: list[int] | None = None) -> list[np.ndarray]:
    """``value(r)`` of the runs on each map (of ``maps``, default every map of ``rs``), one array per map."""
    return [np.array([value(r) for r in rs if r["map_seed"] == m], dtype=np.float64) for m in (maps or _maps(rs))]


def _round_interval(interval, digits: int = 4) -> list[float | None] | None:
    if interval is None:
        return None
    return [None if v is None else round(float(v), digits) for v in interval]


def _mean_ci(rs: list[dict], value, key: str, digits: int) -> list[float | None] | None:
    return _round_interval(stats.bootstrap_mean_interval(_per_map(rs, value), stats.seed_of(key)), digits)


def _rate_ci(successes: list[bool]) -> list[float | None] | None:
    return _round_interval(stats.wilson_interval(int(sum(successes)), len(successes)))


def _agents(results: list[dict], task: str, configured: tuple[str, ...]) -> list[str]:
    """The configured agents, then any other agent with results (the ``human`` rows of ``evaluate --human``)."""
    return list(configured) + sorted({r["agent"] for r in results if r["task"] == task} - set(configured))


def _exploration(results: list[dict], config) -> dict:
    samples = math.ceil(config.exploration_steps / config.coverage_every)
    out: dict[str, dict] = {}
    for split in SPLITS:
        out[split] = {}
        for agent in _agents(results, "exploration", config.exploration_agents):
            rs = [r for r in results if r["task"] == "exploration" and r["agent"] == agent and _in(r, split)]
            if not rs:
                continue
            key = f"exploration/{split}/{agent}"
            area = np.array([r["explored_area"] for r in rs])
            curve_of = {id(r): (r["coverage_curve"] + [r["explored_area"]] * samples)[:samples] for r in rs}
            curves = np.array(list(curve_of.values()))
            band = stats.bootstrap_curve_interval(
                [np.array([curve_of[id(r)] for r in rs if r["map_seed"] == m]) for m in _maps(rs)], stats.seed_of(key + "/curve")
            )
            deaths = [r["damage"] >= config.exploration_max_damage for r in rs]
            out[split][agent] = {
                "runs": len(rs),
                "maps": len(_maps(rs)),
                "area_mean": round(float(area.mean()), 3),
                "area_mean_ci95": _mean_ci(rs, lambda r: r["explored_area"], key + "/area", 3),
                "area_min": round(float(area.min()), 3),
                "area_max": round(float(area.max()), 3),
                "damage_mean": round(float(np.mean([r["damage"] for r in rs])), 3),
                "damage_mean_ci95": _mean_ci(rs, lambda r: r["damage"], key + "/damage", 3),
                "steps_mean": round(float(np.mean([r["steps"] for r in rs])), 1),
                "steps_mean_ci95": _mean_ci(rs, lambda r: r["steps"], key + "/steps", 1),
                "deaths": sum(deaths),
                "death_rate": round(float(np.mean(deaths)), 4),
                "death_rate_ci95": _rate_ci(deaths),
                "curve": {
                    "steps": [k * config.coverage_every for k in range(samples)],
                    "mean": np.round(curves.mean(axis=0), 3).tolist(),
                    "min": np.round(curves.min(axis=0), 3).tolist(),
                    "max": np.round(curves.max(axis=0), 3).tolist(),
                    "ci95_low": np.round(band[0], 3).tolist(),
                    "ci95_high": np.round(band[1], 3).tolist(),
                },
            }
    return out


def _success(r: dict, budget: float) -> bool:
    return bool(r["reached"]) and r["damage_at_goal"] <= budget


def _spl(r: dict, budget: float) -> float:
    """SPL (Anderson et al. 2018) of one trial: S_i * l_i / max(p_i, l_i)."""
    return _success(r, budget) * r["shortest_path"] / max(r["travelled"], r["shortest_path"], 1e-9)


def failure_cause(r: dict, budget: float) -> str | None:
    """Why a trial failed at ``budget``, from the scorer's fields: ``None`` for a success;
    ``damage:lava`` / ``damage:monster`` (reached, but over budget; the larger source);
    ``drift`` (never reached, but the agent believed it had arrived); ``timeout`` (still going);
    ``unknown`` for results written before these fields existed."""
    if _success(r, budget):
        return None
    if r["reached"]:
        by = r.get("damage_by_source")
        return "unknown" if by is None else ("damage:lava" if by["lava"] >= by["monster"] else "damage:monster")
    if "believed_arrived" not in r:
        return "unknown"
    return "drift" if r["believed_arrived"] else "timeout"


def _navigation(results: list[dict], config) -> dict:
    out: dict[str, dict] = {}
    budgets = list(config.damage_budgets)
    headline = config.navigation_max_damage
    for split in SPLITS:
        out[split] = {}
        for agent in _agents(results, "navigation", config.navigation_agents):
            rs = [r for r in results if r["task"] == "navigation" and r["agent"] == agent and _in(r, split)]
            if not rs:
                continue
            key = f"navigation/{split}/{agent}"
            ok = [_success(r, headline) for r in rs]
            reached = [bool(r["reached"]) for r in rs]
            out[split][agent] = {
                "trials": len(rs),
                "maps": len(_maps(rs)),
                "success_rate": round(float(np.mean(ok)), 4),
                "success_rate_ci95": _rate_ci(ok),
                "spl": round(float(np.mean([_spl(r, headline) for r in rs])), 4),
                "spl_ci95": _mean_ci(rs, lambda r: _spl(r, headline), key + "/spl", 4),
                "damage_mean": round(float(np.mean([r["damage"] for r in rs])), 3),
                "damage_mean_ci95": _mean_ci(rs, lambda r: r["damage"], key + "/damage", 3),
                "reached_any_damage": round(float(np.mean(reached)), 4),
                "reached_any_damage_ci95": _rate_ci(reached),
                "failures": dict(sorted(Counter(c for r in rs if (c := failure_cause(r, headline))).items())),
                "success_vs_damage": {
                    "budgets": [b if math.isfinite(b) else "inf" for b in budgets],
                    "rate": [round(float(np.mean([_success(r, b) for r in rs])), 4) for b in budgets],
                    "rate_ci95": [_rate_ci([_success(r, b) for r in rs]) for b in budgets],
                },
            }
    return out


def _paired_ratio(results: list[dict], task: str, split: str, agent: str, baseline: str, value) -> dict[str, Any]:
    """``agent`` over ``baseline`` on the maps both ran: the ratio of means, its bootstrap interval over maps,
    and the sign-flip p-value of the per-map mean differences."""
    rs = [r for r in results if r["task"] == task and _in(r, split)]
    mine = [r for r in rs if r["agent"] == agent]
    theirs = [r for r in rs if r["agent"] == baseline]
    maps = sorted(set(_maps(mine)) & set(_maps(theirs)))
    if not maps:
        return {"ratio": None, "ci95": None, "p_value": None}
    num, den = _per_map(mine, value, maps), _per_map(theirs, value, maps)
    key = f"{task}/{split}/{agent}/{baseline}"
    ratio = _ratio(float(np.concatenate(num).mean()), float(np.concatenate(den).mean()))
    differences = np.array([a.mean() - b.mean() for a, b in zip(num, den)])
    return {
        # A ratio over a baseline of 0 is null, and so is its interval.
        "ratio": ratio,
        "ci95": None if ratio is None else _round_interval(stats.bootstrap_ratio_interval(num, den, stats.seed_of(key))),
        "p_value": _round_interval([stats.sign_flip_p_value(differences, stats.seed_of(key + "/p"))], 6)[0],
    }


def task_value(task: str, config):
    """The per-episode figure a task's ratios compare: the explored area [m²] (exploration), or success at the
    headline damage budget, 1 or 0 (navigation)."""
    budget = config.navigation_max_damage
    return (lambda r: r["explored_area"]) if task == "exploration" else (lambda r: float(_success(r, budget)))


def _result_order(r: dict) -> tuple:
    # One order for the sums: float addition is not associative, and a resumed evaluation lists its results
    # in another order (a curve point once came out 182.79 and 182.789 for the same episodes).
    return r["task"], r.get("agent", ""), r.get("model", ""), r["map_seed"], r.get("run", 0)


def paired_ratio(results: list[dict], config, task: str, split: str, agent: str, baseline: str) -> dict[str, Any]:
    """``agent`` over ``baseline`` in ``task`` (:func:`task_value`) on the maps both ran: ``ratio``, ``ci95``, ``p_value``."""
    return _paired_ratio(sorted(results, key=_result_order), task, split, agent, baseline, task_value(task, config))


def _ratios(results: list[dict], config, exploration: dict, navigation: dict) -> dict[str, Any]:
    """Each affordance agent over its geometric twin (``ratios[task]``) and over the depth-image geometric agent
    (``ratios[task + "_vs_depth"]``): per split, ``<agent>``, ``<agent>_ci95``, ``<agent>_p_value``."""
    ratios: dict[str, Any] = {}
    for task, table in (("exploration", exploration), ("navigation", navigation)):
        value = task_value(task, config)
        for suffix, baseline_of in (("", _twin), ("_vs_depth", lambda a: _twin(a) + DEPTH)):
            ratios[task + suffix] = {}
            for split, agents in table.items():
                for agent in agents:
                    if not uses_model(agent) or baseline_of(agent) not in agents:
                        continue
                    paired = _paired_ratio(results, task, split, agent, baseline_of(agent), value)
                    row = ratios[task + suffix].setdefault(split, {})
                    row[agent], row[f"{agent}_ci95"], row[f"{agent}_p_value"] = paired["ratio"], paired["ci95"], paired["p_value"]
    return ratios


HEADLINES = {  # top-level key -> (ratios table, split, agent)
    "exploration_dense_ratio": ("exploration", "dense", "frontier+affordance"),
    "exploration_sparse_ratio": ("exploration", "sparse", "frontier+affordance"),
    "navigation_success_ratio": ("navigation", "all", "nav+affordance"),
    "exploration_dense_ratio_vs_depth": ("exploration_vs_depth", "dense", "frontier+affordance"),
    "exploration_sparse_ratio_vs_depth": ("exploration_vs_depth", "sparse", "frontier+affordance"),
    "navigation_success_ratio_vs_depth": ("navigation_vs_depth", "all", "nav+affordance"),
}


def _iou_counts(rs: list[dict], kind: str = "", maps: list[int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per map of ``maps`` (default: every map of ``rs``, in order), the hits and the total of an IoU summed
    over the map's segmentation results (one, or one per replicate in a pooled report): of the
    non-navigable class (``kind`` "") or of one hazard (its own hits and misses, every false alarm)."""
    maps = _maps(rs) if maps is None else maps
    index = {m: i for i, m in enumerate(maps)}
    hits, totals = np.zeros(len(maps)), np.zeros(len(maps))
    for r in rs:
        if r["map_seed"] in index:
            hit, miss = (r["tp"], r["fn"]) if not kind else (r[f"{kind}_tp"], r[f"{kind}_fn"])
            hits[index[r["map_seed"]]] += hit
            totals[index[r["map_seed"]]] += hit + miss + r["fp"]
    return hits, totals


def _iou_kinds(rs: list[dict]) -> list[str]:
    """"" (the non-navigable class) and every hazard the results count."""
    return [""] + [kind for kind in HAZARDS if rs and all(f"{kind}_tp" in r for r in rs)]


def _segmentation_results(results: list[dict], model: str, split: str = "all") -> list[dict]:
    return [r for r in results if r["task"] == "segmentation" and r.get("model", "") == model and _in(r, split)]


def _segmentation(results: list[dict], model: str = "") -> dict:
    out = {}
    for split in SPLITS:
        rs = _segmentation_results(results, model, split)
        if not rs:
            continue
        tp, fp, fn = (sum(r[k] for r in rs) for k in ("tp", "fp", "fn"))
        out[split] = {  # and iou, iou_<kind> with their intervals, below
            "frames": sum(r["frames"] for r in rs),
            "maps": len(_maps(rs)),
            "precision": _ratio(tp, tp + fp),
            "recall": _ratio(tp, tp + fn),
        }
        for kind in _iou_kinds(rs):
            key = f"iou_{kind}" if kind else "iou"
            hits, totals = _iou_counts(rs, kind)
            out[split][key] = _ratio(hits.sum(), totals.sum())
            out[split][f"{key}_ci95"] = _round_interval(stats.bootstrap_pooled_interval(hits, totals, stats.seed_of(f"segmentation/{model}/{split}/{key}")))
            if kind:
                ktp, kfn = int(hits.sum()), sum(r[f"{kind}_fn"] for r in rs)
                out[split][f"recall_{kind}"] = _ratio(ktp, ktp + kfn)
                out[split][f"{kind}_pixels"] = ktp + kfn
    return out


def _comparisons(results: list[dict], config) -> dict[str, dict]:
    """Each ``A/B`` of ``config.compare``: model A against model B on the maps both ran (all of them).

    Navigation: the success rate (at the headline damage budget) of ``nav+affordance[A]`` over that of
    ``nav+affordance[B]``, with its bootstrap interval and sign-flip p as every ratio of the report.
    Segmentation: A's IoU minus B's, of the non-navigable class and of each hazard, with the
    bootstrap interval of the difference and the swap permutation p (:mod:`~l2m.pipeline.evaluation.stats`).
    """
    out: dict[str, dict] = {}
    for pair in config.compare:
        a, b = pair.split("/")
        nav = paired_ratio(results, config, "navigation", "all", f"nav+affordance[{a}]", f"nav+affordance[{b}]")
        row: dict[str, Any] = {"navigation_success_ratio": nav["ratio"], "navigation_success_ratio_ci95": nav["ci95"],
                               "navigation_success_ratio_p_value": nav["p_value"]}
        mine, theirs = _segmentation_results(results, a), _segmentation_results(results, b)
        maps = sorted(set(_maps(mine)) & set(_maps(theirs)))
        for kind in _iou_kinds(mine) if maps else []:
            key = f"iou_{kind}_difference" if kind else "iou_difference"
            ours, base = _iou_counts(mine, kind, maps), _iou_counts(theirs, kind, maps)
            if ours[1].sum() <= 0 or base[1].sum() <= 0:
                continue
            seed = stats.seed_of(f"compare/{pair}/{key}")
            row[key] = round(float(ours[0].sum() / ours[1].sum() - base[0].sum() / base[1].sum()), 4)
            row[f"{key}_ci95"] = _round_interval(stats.bootstrap_pooled_interval(*ours, seed, baseline=base))
            row[f"{key}_p_value"] = _round_interval([stats.swap_p_value(ours, base, seed)], 6)[0]
        out[pair] = row
    return out


def aggregate(results: list[dict[str, Any]], config) -> dict[str, Any]:
    """The report dict (without model and config) from every unit's result. Only the order of the models
    (the first model's segmentation is the headline's) is taken from the order of ``results``."""
    models = list(dict.fromkeys(r.get("model", "") for r in results if r["task"] == "segmentation"))
    results = sorted(results, key=_result_order)  # one order for the sums (_result_order)
    exploration = _exploration(results, config)
    navigation = _navigation(results, config)
    ratios = _ratios(results, config, exploration, navigation)
    maps: dict[str, list[int]] = {"dense": [], "sparse": []}
    for r in results:
        if r["map_seed"] not in maps[r["split"]]:
            maps[r["split"]].append(r["map_seed"])
    explorer, navigator = _first(config.exploration_agents, "frontier+affordance"), _first(config.navigation_agents, "nav+affordance")
    report = {
        "maps": {k: sorted(v) for k, v in maps.items()},
        "exploration": exploration,
        "navigation": navigation,
        "segmentation": _segmentation(results, models[0] if models else ""),
        "ratios": ratios,
    }
    for key, (table, split, agent) in HEADLINES.items():
        agent = explorer if agent == "frontier+affordance" else navigator  # the first model's
        row = ratios.get(table, {}).get(split, {})
        report[key], report[f"{key}_ci95"], report[f"{key}_p_value"] = (row.get(agent), row.get(f"{agent}_ci95"), row.get(f"{agent}_p_value"))
    if any(models):
        report["segmentation_by_model"] = {m: _segmentation(results, m) for m in models}
    if config.compare:
        report["comparisons"] = _comparisons(results, config)
    return report
