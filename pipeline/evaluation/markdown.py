"""report.md from an evaluation report (:mod:`.report` lists its keys): the headline ratios with their
intervals and p-values, then a table per task, the samples the learned parts consumed, segmentation, model
comparisons and, for compare-sampling's pooled report, the replicates."""

from __future__ import annotations

from typing import Any

from l2m.sim.world import HAZARDS

from .report import HEADLINES


def _p(p: float | None) -> str:
    """A p-value for the tables: "0.031", or "< 0.001" (a permutation test's p is never 0)."""
    if p is None:
        return "n/a"
    return "< 0.001" if p < 0.001 else f"{p:.3f}"


def _fmt(x: Any, digits: int = 2) -> str:
    if x is None:
        return "n/a"
    if isinstance(x, float):
        return f"{x:.{digits}f}"
    return str(x)


def _ci(interval: list | None, digits: int = 2) -> str:
    """``[low, high]`` for a table cell; an unbounded end reads as ∞."""
    if interval is None:
        return "n/a"
    low, high = (_fmt(v, digits) if v is not None else "∞" for v in interval)
    return f"[{low}, {high}]"


def _with_ci(row: dict, key: str, digits: int = 2) -> str:
    return f"{_fmt(row[key], digits)} {_ci(row.get(key + '_ci95'), digits)}"


def figure_cell(row: dict, key: str, digits: int = 2) -> str:
    """``value [low, high], p = ...`` of a figure with its ``_ci95`` and ``_p_value`` beside it; "n/a" without it."""
    if row.get(key) is None:
        return "n/a"
    p = _p(row.get(key + "_p_value"))
    return f"{_fmt(row[key], digits)} {_ci(row.get(key + '_ci95'), digits)}, p {p if p.startswith('<') else '= ' + p}"


def _ratio_cell(ratios: dict, split: str, agent: str) -> str:
    return figure_cell(ratios[split], agent) if agent in ratios.get(split, {}) else ""


def write_markdown(report: dict[str, Any]) -> str:
    """report.md: the headline ratios with their intervals and p-values, then a table per task."""
    lines = ["# Evaluation report", ""]
    if isinstance(report.get("model"), dict):
        paths = {n: ", ".join(f"`{q}`" for q in (p if isinstance(p, list) else [p])) for n, p in report["model"].items()}  # a list: one per replicate
        lines += ["Models (the headline is the first's): " + ", ".join(f"{n} = {p}" for n, p in paths.items()), ""]
    elif report.get("model"):
        lines += [f"Model: `{report['model']}`", ""]
    maps = report["maps"]
    lines += [f"Maps: hazard-dense {maps['dense']}, hazard-sparse {maps['sparse']}.", ""]
    lines += [
        "Intervals are 95%: Wilson for rates, percentile bootstrap over maps for means and ratios. "
        "p: paired sign-flip permutation test over maps of the difference behind each ratio (two-sided).",
        "",
    ]
    lines += ["## Headline", "", "| figure | value | 95% CI | p |", "|---|---|---|---|"]
    for key in HEADLINES:
        if key in report and (report[key] is not None or not key.endswith("_vs_depth")):
            lines.append(f"| `{key}` | {_fmt(report.get(key))} | {_ci(report.get(key + '_ci95'))} | {_p(report.get(key + '_p_value'))} |")
    seg = report["segmentation"].get("all")
    if seg:
        lines.append(f"| segmentation IoU (non-navigable) | {_fmt(seg['iou'], 3)} | {_ci(seg.get('iou_ci95'), 3)} | |")
    lines.append("")
    ratios = report["ratios"]
    if any(report["exploration"].values()):
        lines += ["## Exploration (explored area at the end, m²)", ""]
        lines += [
            "| split | agent | maps | runs | mean [95% CI] | min | max | damage [95% CI] | deaths | ratio to twin [95% CI], p | ratio to depth agent [95% CI], p |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for split, agents in report["exploration"].items():
            for agent, row in agents.items():
                lines.append(
                    f"| {split} | {agent} | {row['maps']} | {row['runs']} | {_with_ci(row, 'area_mean', 1)} | {_fmt(row['area_min'], 1)} | "
                    f"{_fmt(row['area_max'], 1)} | {_with_ci(row, 'damage_mean', 1)} | {row['deaths']} | "
                    f"{_ratio_cell(ratios['exploration'], split, agent)} | {_ratio_cell(ratios['exploration_vs_depth'], split, agent)} |"
                )
        lines += ["", "![coverage](coverage.png)", ""]
    if any(report["navigation"].values()):
        lines += ["## Navigation", ""]
        lines += [
            "| split | agent | maps | trials | success [95% CI] | SPL [95% CI] | damage [95% CI] | reached (any damage) [95% CI] | ratio to twin [95% CI], p | ratio to depth agent [95% CI], p | failures |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for split, agents in report["navigation"].items():
            for agent, row in agents.items():
                lines.append(
                    f"| {split} | {agent} | {row['maps']} | {row['trials']} | {_with_ci(row, 'success_rate')} | {_with_ci(row, 'spl')} | "
                    f"{_with_ci(row, 'damage_mean', 1)} | {_with_ci(row, 'reached_any_damage')} | "
                    f"{_ratio_cell(ratios['navigation'], split, agent)} | {_ratio_cell(ratios['navigation_vs_depth'], split, agent)} | "
                    f"{', '.join(f'{k} {v}' for k, v in row['failures'].items())} |"
                )
        lines += ["", "![success vs damage](success_vs_damage.png)", ""]
    if report.get("samples"):
        lines += ["## Samples consumed by the learned parts", "", "| agent | learned part | samples |", "|---|---|---|"]
        for agent, row in report["samples"].items():
            samples = "n/a" if row["samples"] is None else f"{row['samples']:,} {row['unit']}"
            lines.append(f"| {agent} | {row['learned']} | {samples} |")
        lines.append("")
    if report["segmentation"]:
        lines += ["## Segmentation (non-navigable class, P > 0.5, against ground truth)", ""]
        lines += [
            "IoU of one hazard counts its own pixels' hits and misses and every false alarm on navigable pixels.",
            "",
            "| model | split | maps | frames | IoU [95% CI] | precision | recall | IoU lava [95% CI] (recall) | IoU monster [95% CI] (recall) |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for model, rows in report.get("segmentation_by_model", {"": report["segmentation"]}).items():
            for split, row in rows.items():
                kinds = " | ".join(f"{_fmt(row.get(f'iou_{k}'), 3)} {_ci(row.get(f'iou_{k}_ci95'), 3)} ({_fmt(row.get(f'recall_{k}'), 3)})" for k in HAZARDS)
                lines.append(
                    f"| {model or '-'} | {split} | {row['maps']} | {row['frames']} | {_with_ci(row, 'iou', 3)} | {_fmt(row['precision'], 3)} | {_fmt(row['recall'], 3)} | {kinds} |"
                )
        lines.append("")
    if report.get("comparisons"):
        lines += ["## Models compared, paired over the same maps", ""]
        lines += [
            "A / B: navigation success (all maps, at the headline damage budget) of `nav+affordance[A]` over "
            "`nav+affordance[B]`; segmentation IoU of A minus B (all maps; p: the two models' counts swapped per map).",
            "",
            "| A / B | success ratio [95% CI], p | IoU non-navigable A − B [95% CI], p | IoU lava A − B [95% CI], p | IoU monster A − B [95% CI], p |",
            "|---|---|---|---|---|",
        ]
        lines += [_comparison_row(pair, row) for pair, row in report["comparisons"].items()] + [""]
    if report.get("replicates"):
        lines += _replicate_tables(report["replicates"])
    return "\n".join(lines)


def _comparison_row(pair: str, row: dict, first: str = "") -> str:
    cells = [figure_cell(row, "navigation_success_ratio")] + [
        figure_cell(row, f"iou_{k}_difference" if k else "iou_difference", 3) for k in ("",) + HAZARDS
    ]
    return f"| {first}{pair.replace('/', ' / ')} | " + " | ".join(cells) + " |"


def _replicate_tables(replicates: list[dict]) -> list[str]:
    """The pooled report's per-replicate tables (compare-sampling with replicates > 1)."""
    lines = ["## Replicates", ""]
    lines += [
        "The tables above pool every replicate's episodes, and their intervals (Wilson over trials, bootstrap over maps) "
        "take the replicates for more of one sample. Each replicate below walked and trained with its own seeds: the "
        "spread between them is the sampling and training noise that the pooled intervals leave out.",
        "",
    ]
    header = " | ".join(f"replicate {r['replicate']} (seed {r['seed']}): success [95% CI]; IoU, lava, monster" for r in replicates)
    lines += [f"| model | {header} |", "|---" * (len(replicates) + 1) + "|"]
    for name in replicates[0]["models"]:
        cells = []
        for r in replicates:
            m = r["models"].get(name, {})
            cells.append(f"{_with_ci(m, 'success_rate')}; {_fmt(m.get('iou'), 3)}, {_fmt(m.get('iou_lava'), 3)}, {_fmt(m.get('iou_monster'), 3)}" if m else "n/a")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "| replicate | A / B | success ratio [95% CI], p | IoU non-navigable A − B [95% CI], p | IoU lava A − B [95% CI], p | IoU monster A − B [95% CI], p |",
              "|---|---|---|---|---|---|"]
    for r in replicates:
        lines += [_comparison_row(pair, row, first=f"{r['replicate']} | ") for pair, row in r["comparisons"].items()]
    lines += ["", "| replicate | hazard-walk fraction of the active rounds | of the random-100 walks |", "|---|---|---|"]
    for r in replicates:
        active = ", ".join(f"{v:.2f}" for v in r["active_hazard_walk_fraction"][1:])  # round 0 is random
        lines.append(f"| {r['replicate']} | {active} | {r['random_hazard_walk_fraction']:.2f} |")
    return lines + [""]
