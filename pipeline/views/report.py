"""The evaluation's figures: aggregation of episode results, report.md, and the plots.

Keys of the report (all numbers are plain JSON):

- ``exploration[split][agent]``: runs, explored area at the end (mean, min, max)
  [m²], damage and steps (mean), deaths (episodes ended by damage), and the
  coverage curve (``steps``, ``mean``, ``min``, ``max``); split is ``dense``,
  ``sparse`` or ``all``.
- ``navigation[split][agent]``: trials, success rate and SPL at the headline
  damage budget, mean damage, and ``success_vs_damage`` (budgets, rates).
- ``segmentation[split]``: IoU, precision, recall of the non-navigable class, frames.
- ``ratios``: each affordance agent over its geometric twin; the headline ratios
  ``exploration_dense_ratio``, ``exploration_sparse_ratio`` (``frontier+affordance``
  over ``frontier``, explored area) and ``navigation_success_ratio``
  (``nav+affordance`` over ``nav``, success rate over all maps) at the top level.
  A ratio over a baseline of 0 is ``null``.
- Several models (agents named ``agent[model]``): ratios are per named agent, the
  headline ratios and ``segmentation`` are the first model's, and
  ``segmentation_by_model[model][split]`` holds every model's.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

SPLITS = ("dense", "sparse", "all")


def _base(agent: str) -> str:
    """``frontier+affordance[active-40]`` -> ``frontier+affordance``: the agent without its model's name."""
    return agent.split("[", 1)[0]


def _twin(agent: str) -> str:
    return _base(agent).removesuffix("+affordance")


def _first(agents, base: str) -> str:
    """The first model's name of agent ``base`` (the headline's), ``base`` itself with one unnamed model."""
    return next((a for a in agents if _base(a) == base), base)


def _ratio(num: float | None, den: float | None) -> float | None:
    if num is None or den is None or den == 0:
        return None
    return round(num / den, 4)


def _in(result: dict, split: str) -> bool:
    return split == "all" or result["split"] == split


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
            area = np.array([r["explored_area"] for r in rs])
            curves = np.array([(r["coverage_curve"] + [r["explored_area"]] * samples)[:samples] for r in rs])
            out[split][agent] = {
                "runs": len(rs),
                "maps": len({r["map_seed"] for r in rs}),
                "area_mean": round(float(area.mean()), 3),
                "area_min": round(float(area.min()), 3),
                "area_max": round(float(area.max()), 3),
                "damage_mean": round(float(np.mean([r["damage"] for r in rs])), 3),
                "steps_mean": round(float(np.mean([r["steps"] for r in rs])), 1),
                "deaths": sum(r["damage"] >= config.exploration_max_damage for r in rs),
                "curve": {
                    "steps": [k * config.coverage_every for k in range(samples)],
                    "mean": np.round(curves.mean(axis=0), 3).tolist(),
                    "min": np.round(curves.min(axis=0), 3).tolist(),
                    "max": np.round(curves.max(axis=0), 3).tolist(),
                },
            }
    return out


def _success(r: dict, budget: float) -> bool:
    return bool(r["reached"]) and r["damage_at_goal"] <= budget


def _navigation(results: list[dict], config) -> dict:
    out: dict[str, dict] = {}
    budgets = list(config.damage_budgets)
    for split in SPLITS:
        out[split] = {}
        for agent in _agents(results, "navigation", config.navigation_agents):
            rs = [r for r in results if r["task"] == "navigation" and r["agent"] == agent and _in(r, split)]
            if not rs:
                continue
            ok = [_success(r, config.navigation_max_damage) for r in rs]
            # SPL (Anderson et al. 2018): mean over trials of S_i * l_i / max(p_i, l_i).
            spl = [s * r["shortest_path"] / max(r["travelled"], r["shortest_path"], 1e-9) for s, r in zip(ok, rs)]
            out[split][agent] = {
                "trials": len(rs),
                "success_rate": round(float(np.mean(ok)), 4),
                "spl": round(float(np.mean(spl)), 4),
                "damage_mean": round(float(np.mean([r["damage"] for r in rs])), 3),
                "reached_any_damage": round(float(np.mean([bool(r["reached"]) for r in rs])), 4),
                "success_vs_damage": {
                    "budgets": [b if math.isfinite(b) else "inf" for b in budgets],
                    "rate": [round(float(np.mean([_success(r, b) for r in rs])), 4) for b in budgets],
                },
            }
    return out


def _segmentation(results: list[dict], model: str = "") -> dict:
    out = {}
    for split in SPLITS:
        rs = [r for r in results if r["task"] == "segmentation" and r.get("model", "") == model and _in(r, split)]
        if not rs:
            continue
        tp, fp, fn = (sum(r[k] for r in rs) for k in ("tp", "fp", "fn"))
        out[split] = {
            "frames": sum(r["frames"] for r in rs),
            "maps": len(rs),
            "iou": _ratio(tp, tp + fp + fn),
            "precision": _ratio(tp, tp + fp),
            "recall": _ratio(tp, tp + fn),
        }
    return out


def aggregate(results: list[dict[str, Any]], config) -> dict[str, Any]:
    """The report dict (without model and config) from every unit's result."""
    exploration = _exploration(results, config)
    navigation = _navigation(results, config)
    ratios: dict[str, Any] = {"exploration": {}, "navigation": {}}
    for split, agents in exploration.items():
        for agent, row in agents.items():
            if _base(agent).endswith("+affordance") and _twin(agent) in agents:
                ratios["exploration"].setdefault(split, {})[agent] = _ratio(row["area_mean"], agents[_twin(agent)]["area_mean"])
    for split, agents in navigation.items():
        for agent, row in agents.items():
            if _base(agent).endswith("+affordance") and _twin(agent) in agents:
                ratios["navigation"].setdefault(split, {})[agent] = _ratio(row["success_rate"], agents[_twin(agent)]["success_rate"])
    maps: dict[str, list[int]] = {"dense": [], "sparse": []}
    for r in results:
        if r["map_seed"] not in maps[r["split"]]:
            maps[r["split"]].append(r["map_seed"])
    models = list(dict.fromkeys(r.get("model", "") for r in results if r["task"] == "segmentation"))
    explorer, navigator = _first(config.exploration_agents, "frontier+affordance"), _first(config.navigation_agents, "nav+affordance")
    report = {
        "maps": {k: sorted(v) for k, v in maps.items()},
        "exploration": exploration,
        "navigation": navigation,
        "segmentation": _segmentation(results, models[0] if models else ""),
        "ratios": ratios,
        "exploration_dense_ratio": ratios["exploration"].get("dense", {}).get(explorer),
        "exploration_sparse_ratio": ratios["exploration"].get("sparse", {}).get(explorer),
        "navigation_success_ratio": ratios["navigation"].get("all", {}).get(navigator),
    }
    if any(models):
        report["segmentation_by_model"] = {m: _segmentation(results, m) for m in models}
    return report


def _fmt(x: Any, digits: int = 2) -> str:
    if x is None:
        return "n/a"
    if isinstance(x, float):
        return f"{x:.{digits}f}"
    return str(x)


def write_markdown(report: dict[str, Any]) -> str:
    """report.md: the headline ratios, then a table per task."""
    lines = ["# Evaluation report", ""]
    if isinstance(report.get("model"), dict):
        lines += ["Models (the headline is the first's): " + ", ".join(f"{n} = `{p}`" for n, p in report["model"].items()), ""]
    elif report.get("model"):
        lines += [f"Model: `{report['model']}`", ""]
    maps = report["maps"]
    lines += [f"Maps: hazard-dense {maps['dense']}, hazard-sparse {maps['sparse']}.", ""]
    lines += ["## Headline", "", "| figure | value |", "|---|---|"]
    for key in ("exploration_dense_ratio", "exploration_sparse_ratio", "navigation_success_ratio"):
        lines.append(f"| `{key}` | {_fmt(report.get(key))} |")
    seg = report["segmentation"].get("all")
    if seg:
        lines.append(f"| segmentation IoU (non-navigable) | {_fmt(seg['iou'], 3)} |")
    lines.append("")
    if any(report["exploration"].values()):
        lines += ["## Exploration (explored area at the end, m²)", ""]
        lines += ["| split | agent | runs | mean | min | max | damage | deaths | ratio to twin |", "|---|---|---|---|---|---|---|---|---|"]
        for split, agents in report["exploration"].items():
            for agent, row in agents.items():
                ratio = report["ratios"]["exploration"].get(split, {}).get(agent, "")
                lines.append(
                    f"| {split} | {agent} | {row['runs']} | {_fmt(row['area_mean'], 1)} | {_fmt(row['area_min'], 1)} | "
                    f"{_fmt(row['area_max'], 1)} | {_fmt(row['damage_mean'], 1)} | {row['deaths']} | {_fmt(ratio) if ratio != '' else ''} |"
                )
        lines += ["", "![coverage](coverage.png)", ""]
    if any(report["navigation"].values()):
        lines += ["## Navigation", ""]
        lines += ["| split | agent | trials | success | SPL | damage | reached (any damage) | ratio to twin |", "|---|---|---|---|---|---|---|---|"]
        for split, agents in report["navigation"].items():
            for agent, row in agents.items():
                ratio = report["ratios"]["navigation"].get(split, {}).get(agent, "")
                lines.append(
                    f"| {split} | {agent} | {row['trials']} | {_fmt(row['success_rate'])} | {_fmt(row['spl'])} | "
                    f"{_fmt(row['damage_mean'], 1)} | {_fmt(row['reached_any_damage'])} | {_fmt(ratio) if ratio != '' else ''} |"
                )
        lines += ["", "![success vs damage](success_vs_damage.png)", ""]
    if report["segmentation"]:
        lines += ["## Segmentation (non-navigable class, P > 0.5, against ground truth)", ""]
        lines += ["| model | split | maps | frames | IoU | precision | recall |", "|---|---|---|---|---|---|---|"]
        for model, rows in report.get("segmentation_by_model", {"": report["segmentation"]}).items():
            for split, row in rows.items():
                lines.append(
                    f"| {model or '-'} | {split} | {row['maps']} | {row['frames']} | {_fmt(row['iou'], 3)} | {_fmt(row['precision'], 3)} | {_fmt(row['recall'], 3)} |"
                )
        lines.append("")
    return "\n".join(lines)


def write_plots(report: dict[str, Any], out_dir: Path) -> list[Path]:
    """coverage.png (area over time per split, mean with min-max band: the paper's Fig. 4) and
    success_vs_damage.png (Fig. 5). Returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from l2m.datasets.files import atomic_path

    written = []
    exploration = {k: v for k, v in report["exploration"].items() if k != "all" and v}
    if exploration:
        fig, axes = plt.subplots(1, len(exploration), figsize=(6 * len(exploration), 4), squeeze=False)
        for ax, (split, agents) in zip(axes[0], sorted(exploration.items())):
            for agent, row in agents.items():
                c = row["curve"]
                ax.plot(c["steps"], c["mean"], label=agent)
                ax.fill_between(c["steps"], c["min"], c["max"], alpha=0.2)
            ax.set(title=f"hazard-{split}", xlabel="step", ylabel="explored area [m²]")
            ax.legend(loc="upper left")
        written.append(_save(fig, out_dir / "coverage.png", atomic_path, plt))
    navigation = report["navigation"].get("all")
    if navigation:
        fig, ax = plt.subplots(figsize=(6, 4))
        for agent, row in navigation.items():
            budgets = row["success_vs_damage"]["budgets"]
            finite = [(b, r) for b, r in zip(budgets, row["success_vs_damage"]["rate"]) if b != "inf"]
            ax.step([b for b, _ in finite], [r for _, r in finite], where="post", label=agent)
        ax.set(xlabel="maximum damage permitted", ylabel="success rate", ylim=(0, 1.05), title="navigation")
        ax.legend(loc="upper left")
        written.append(_save(fig, out_dir / "success_vs_damage.png", atomic_path, plt))
    return written


def _save(fig, path: Path, atomic_path, plt) -> Path:
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100, metadata={"Software": None})
    plt.close(fig)
    return path
