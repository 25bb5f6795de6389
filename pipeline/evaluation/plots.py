"""The evaluation report's figures: explored area over time (the paper's Fig. 4) and navigation success
within a damage budget (its Fig. 5)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..views.figures import save_figure


STEP_S = 0.1  # simulated time of one step [s] (docs/design.md §3)


def write_plots(report: dict[str, Any], out_dir: Path) -> list[Path]:
    """coverage.png (area over time per split, the mean with its 95% bootstrap interval over maps: the paper's
    Fig. 4) and success_vs_damage.png (Fig. 5, with Wilson 95% intervals). Returns the files written.

    Every axis names its unit, the legend sits outside the axes (it never covers a curve) and says what the
    shaded band is."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    written = []
    exploration = {k: v for k, v in report["exploration"].items() if k != "all" and v}
    if exploration:
        fig, axes = plt.subplots(1, len(exploration), figsize=(5.5 * len(exploration) + 2.5, 4.2), squeeze=False, sharey=True)
        for ax, (split, agents) in zip(axes[0], sorted(exploration.items())):
            # The panels share one legend, so the runs and maps behind a split's means go in its title
            # (the legend's labels would be the last panel's); an agent with fewer runs says so in its label.
            runs, maps = max(row["runs"] for row in agents.values()), max(row["maps"] for row in agents.values())
            for agent, row in agents.items():
                c = row["curve"]
                short = "" if (row["runs"], row["maps"]) == (runs, maps) else f" ({split}: {row['runs']} runs on {row['maps']} maps)"
                (line,) = ax.plot(c["steps"], c["mean"], label=agent + short)
                ax.fill_between(c["steps"], c["ci95_low"], c["ci95_high"], alpha=0.25, color=line.get_color())
            ax.set(title=f"hazard-{split} test maps ({maps} maps, {runs} runs per agent)", xlabel=f"step ({STEP_S:g} s each)")
            ax.grid(alpha=0.3)
        axes[0][0].set_ylabel("explored area [m²]")
        _legend_outside(axes[0][-1], Patch(color="grey", alpha=0.25, label="95 % bootstrap interval over maps"))
        fig.suptitle("Exploration: area observed over time")
        written.append(save_figure(fig, out_dir / "coverage.png"))
    navigation = report["navigation"].get("all")
    if navigation:
        fig, ax = plt.subplots(figsize=(8.5, 4.2))
        trials = 0
        for agent, row in navigation.items():
            budgets = row["success_vs_damage"]["budgets"]
            curve = row["success_vs_damage"]
            finite = [(b, r, ci) for b, r, ci in zip(budgets, curve["rate"], curve["rate_ci95"]) if b != "inf"]
            x = [b for b, _, _ in finite]
            (line,) = ax.step(x, [r for _, r, _ in finite], where="post", label=agent)
            ax.fill_between(x, [ci[0] for _, _, ci in finite], [ci[1] for _, _, ci in finite], step="post", alpha=0.2, color=line.get_color())
            trials = max(trials, row.get("trials", 0))
        ax.set(xlabel="maximum damage permitted [health points]", ylabel="success rate (fraction of trials)", ylim=(0, 1.05),
               title=f"Navigation: success within a damage budget (all test maps{f', {trials} trials per agent' if trials else ''})")
        ax.grid(alpha=0.3)
        _legend_outside(ax, Patch(color="grey", alpha=0.2, label="95 % Wilson interval"))
        written.append(save_figure(fig, out_dir / "success_vs_damage.png"))
    return written


def _legend_outside(ax, band) -> None:
    """The axes' legend, and what the shaded band is, to the right of the axes."""
    handles, labels = ax.get_legend_handles_labels()
    ax.legend(handles + [band], labels + [band.get_label()], loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize="small", frameon=False)
