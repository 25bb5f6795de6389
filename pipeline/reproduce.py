"""reproduce: the paper's experiments at a fraction ``scale`` of its sizes, in one resumable run, and one report.

    paper = reproduce(ReproduceConfig(scale=0.05), "runs/reproduce")

Stages, each a sub-folder of ``DIR`` and each resuming as it does on its own
(finished units whose recipe matches are skipped):

- ``logs/``, ``dataset/``, ``model/``: collect random walks on the train maps,
  label them, train the main model (:func:`l2m.pipeline.demo.build_model`, the
  chain the demo runs). Its frames are about ``scale`` x 100k, the paper's
  navigability model (walks per map = the frames asked over ~19 frames a walk;
  the frames it got are in paper.md).
- ``eval/``: the full protocol on the main model (:mod:`l2m.pipeline.evaluate`):
  exploration and navigation, every affordance agent with its geometric twin and
  the depth-image agent, segmentation; ``ppo`` / ``ppo-nav`` rows for the
  ``rl_models`` given, the ``human`` row for a ``play --out`` folder given.
- ``compare/``: compare-sampling at the same ``scale`` (its budget is
  ``scale`` x 100k frames: random 20 %, 40 %, 100 %, active 40 %, 100 %;
  :mod:`l2m.pipeline.compare_sampling`), with ``replicates``.
- ``paper.md``: each of the paper's figures beside ours, read from the
  sub-stages' report.json files (every interval and p-value is theirs:
  :mod:`l2m.pipeline.evaluation.report`); a figure that was not run says so.
- ``reproduce.json``: the recipe (the config but its execution fields), written
  before any stage runs; a run with another recipe into the same ``DIR`` is
  refused in one line.

One ``scale`` means what it means for compare-sampling: 1.0 is the paper's 100k
frames (its seed model, random-20, is then 20k). The paper's PPO models trained
2M samples each; PPO is not trained here: give ``train-rl`` models.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from l2m.datasets.files import atomic_path, write_json_atomic
from l2m.errors import L2MError, invalid
from l2m.sim.maps import parse_map_spec

from .collect import CollectConfig
from .compare_sampling import PAPER_BUDGET, CompareConfig, compare_sampling
from .demo import build_model
from .evaluate import EvalConfig, Evaluation, run_evaluation
from .evaluation.human import human_results
from .evaluation.markdown import figure_cell
from .evaluation.report import paired_ratio
from .labels.backproject import LabelConfig
from .nav.agents import RL_AGENT_NAMES
from .stage import execution, locks_output, mismatch_message, recipe_of
from .train_config import TrainConfig

RECIPE_NAME, PAPER_NAME = "reproduce.json", "paper.md"
FRAMES_PER_WALK = 19  # a random walk's mean frames at the default WalkConfig: 23,184 frames in 1,200 walks on the 60 train maps (19.3)


class ReproduceError(L2MError):
    """The reproduction cannot start (a bad setting, a folder of another recipe)."""


@dataclass(frozen=True)
class ReproduceConfig:
    """The paper's experiments at ``scale`` times its sizes. ``workers`` and ``ray`` never change the output."""

    scale: float = 0.05  # the paper's sizes times this: the main model's frames and compare-sampling's budget are scale x 100k (1.0: the paper's)
    seed: int = 0  # base seed of every walk: collect's and compare-sampling's loops'
    maps: str = "train"  # maps the walks sample
    resolution: str = "96x72"  # camera image WxH [px] of the walks and of both evaluations (it replaces theirs)
    label: LabelConfig = field(default_factory=LabelConfig)  # the main model's labels
    train: TrainConfig = field(default_factory=lambda: CompareConfig().train)  # every model's training: the main model's and compare-sampling's
    evaluate: EvalConfig = field(default_factory=EvalConfig)  # the full protocol on the main model
    sampling_eval: EvalConfig = field(default_factory=lambda: CompareConfig().eval)  # compare-sampling's evaluation of its five models
    replicates: int = 1  # compare-sampling's replicates (> 1: its pooled report is the one paper.md reads)
    human: str = ""  # a `play --out` folder: its episodes join the full protocol as the human row ("" = none)
    rl_models: tuple[str, ...] = ()  # train-rl ppo.zip files, one per task: the ppo and ppo-nav rows (none = not run)
    workers: int = execution(1)  # processes for every stage's units (the nested --*-workers are replaced by it)
    ray: str = execution("")  # collect's, label's and the full protocol's units as Ray tasks: local, auto or an address

    def __post_init__(self) -> None:
        problems = []
        try:
            self.compare_config, self.collect_config  # noqa: B018 (building the sub-stages' configs validates them)
        except L2MError as exc:
            problems.append(str(exc))
        invalid("reproduce config", problems)

    @property
    def budget(self) -> int:
        """Frames of the main model and of compare-sampling's budget [frames]."""
        return round(self.scale * PAPER_BUDGET)

    @property
    def collect_config(self) -> CollectConfig:
        """The main model's random walks: enough walks per map for about :attr:`budget` frames (one at least)."""
        walks = max(1, math.ceil(self.budget / (len(parse_map_spec(self.maps)) * FRAMES_PER_WALK)))
        return CollectConfig(maps=self.maps, walks_per_map=walks, resolution=self.resolution, seed=self.seed)

    @property
    def eval_config(self) -> EvalConfig:
        return replace(self.evaluate, resolution=self.resolution, workers=self.workers, ray=self.ray)

    @property
    def compare_config(self) -> CompareConfig:
        return CompareConfig(scale=self.scale, maps=self.maps, resolution=self.resolution, seed=self.seed,
                             replicates=self.replicates, train=self.train, eval=self.sampling_eval, workers=self.workers)


# The PPO and human figures the paper states, as (task, split, agent, baseline): agent over baseline, paired over maps.
VERSUS = (
    ("exploration", "dense", "frontier+affordance", "ppo"),
    ("navigation", "all", "nav+affordance", "ppo-nav"),
    ("exploration", "sparse", "human", "frontier+affordance"),
    ("navigation", "all", "human", "nav+affordance"),
)


def versus(evaluation: Evaluation) -> dict[str, dict]:
    """The :data:`VERSUS` figures whose two agents both ran, by ``task/split/agent/baseline``."""
    ran = {(r["task"], r.get("agent")) for r in evaluation.results}
    return {
        "/".join(pair): paired_ratio(evaluation.results, evaluation.config, *pair)
        for pair in VERSUS
        if {(pair[0], pair[2]), (pair[0], pair[3])} <= ran
    }


@locks_output("out_dir")
def reproduce(config: ReproduceConfig, out_dir: str | Path, *, quiet: bool = False, say=print) -> str:
    """Run (or resume) every stage under ``out_dir`` and write ``paper.md``; returns its text.

    ``say`` receives one line per stage as it finishes.
    """
    out = Path(out_dir)
    recipe_path = out / RECIPE_NAME
    recipe = {"stage": "reproduce", "config": recipe_of(config)}
    if recipe_path.is_file():
        message = mismatch_message(recipe_path, json.loads(recipe_path.read_text()).get("config"), recipe["config"])
        if message is not None:
            raise ReproduceError(message.replace("use --overwrite or another --out", "use another --out"))
    check_inputs(config)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(recipe_path, recipe)  # claims the folder for this recipe before any stage writes

    run_on = {"workers": config.workers, "ray": config.ray}
    built = build_model(config.collect_config, config.label, config.train, out, run_on, quiet=quiet, say=say)

    t0 = time.perf_counter()
    evaluation = run_evaluation(config.eval_config, built["model"], out / "eval", quiet=quiet, human=config.human or None,
                                rl_models=config.rl_models, extra_report=lambda done: {"versus": versus(done)})
    say(f"evaluate: {len(evaluation.results)} results, report {out / 'eval' / 'report.md'} ({time.perf_counter() - t0:.0f} s)")

    t0 = time.perf_counter()
    compare_sampling(config.compare_config, out / "compare", quiet=quiet)
    say(f"compare-sampling: report {compare_report(out, config) / 'report.md'} ({time.perf_counter() - t0:.0f} s)")

    main = json.loads((out / "eval" / "report.json").read_text())
    sampling = json.loads((compare_report(out, config) / "report.json").read_text())
    text = paper_markdown(config, built, main, sampling)
    with atomic_path(out / PAPER_NAME) as tmp:
        tmp.write_text(text)
    say(f"paper: {out / PAPER_NAME}")
    return text


def check_inputs(config: ReproduceConfig) -> None:
    """Read the PPO models and the human folder before any stage runs: the protocol reads them only after
    collect, label and train, an hour in at scale 0.2, and a wrong path would stop the run there."""
    if config.rl_models:
        from .rl.agent import with_rl_agents

        with_rl_agents(config.eval_config, list(config.rl_models))
    if config.human:
        human_results(config.eval_config, config.human)


def compare_report(out: Path, config: ReproduceConfig) -> Path:
    """The folder of the compare-sampling report paper.md reads: the pooled one with replicates."""
    return out / "compare" / ("eval" if config.replicates == 1 else "pooled")


def _figure(ran: bool, value: Any = None, ci: Any = None, p: Any = None) -> dict:
    """A figure as :func:`~l2m.pipeline.evaluation.markdown.figure_cell` reads it (key ``x``); ``ran``: whether its report has it."""
    return {"ran": ran, "x": value, "x_ci95": ci, "x_p_value": p}


def _ratio_of(report: dict, table: str, split: str, agent: str) -> dict:
    row = report.get("ratios", {}).get(table, {}).get(split, {})
    return _figure(agent in row, row.get(agent), row.get(f"{agent}_ci95"), row.get(f"{agent}_p_value"))


def _headline(report: dict, key: str) -> dict:
    return _figure(key in report, report.get(key), report.get(f"{key}_ci95"), report.get(f"{key}_p_value"))


def _comparison(report: dict, pair: str) -> dict:
    row = report.get("comparisons", {}).get(pair)
    key = "navigation_success_ratio"
    return _figure(False) if row is None else _figure(True, row.get(key), row.get(f"{key}_ci95"), row.get(f"{key}_p_value"))


def _versus(report: dict, key: str) -> dict:
    row = report.get("versus", {}).get(key)
    return _figure(False) if row is None else _figure(True, row["ratio"], row["ci95"], row["p_value"])


SIGNIFICANT = 0.05  # a bound holds (or fails) only where the paired test also rejects "no difference" at this p


def reading(claim: tuple[str, float] | None, figure: dict) -> str:
    """How our figure stands to the paper's claim: ``("about", v)`` a value (our interval against it),
    ``("above", v)`` a bound (our interval beyond it and p < :data:`SIGNIFICANT`; with few maps a
    percentile interval can clear the bound while the permutation test does not)."""
    if claim is None or figure["x"] is None:
        return "-"
    kind, v = claim
    low, high = figure["x_ci95"] or (None, None)
    low = -math.inf if low is None else low  # an open end of the interval
    high = math.inf if high is None else high
    if kind == "about":
        return "the paper's value is inside our interval" if low <= v <= high else "ours is larger" if low > v else "ours is smaller"
    significant = figure["x_p_value"] is not None and figure["x_p_value"] < SIGNIFICANT
    if significant and low > v:
        return f"holds (interval above {v:g}, p < {SIGNIFICANT:g})"
    if significant and high < v:
        return f"fails (interval below {v:g}, p < {SIGNIFICANT:g})"
    return f"not shown (interval contains {v:g})" if low <= v <= high else f"not shown (p ≥ {SIGNIFICANT:g})"


def paper_rows(main: dict, sampling: dict) -> list[tuple[str, str, tuple[str, float] | None, dict, str, str]]:
    """paper.md's rows: (figure, the paper's, its claim for :func:`reading`, our figure, where it is from, what is missing if not run)."""
    no_ppo = "not run: no PPO model of this task (--rl-models, a train-rl ppo.zip)"
    no_human = "not run: no human episodes of this task (--human, a play --out folder)"
    return [
        ("exploration, hazard-dense maps: explored area, frontier+affordance / frontier", "1.60 (+60 %)", ("about", 1.6),
         _headline(main, "exploration_dense_ratio"), "eval: exploration_dense_ratio", "not run"),
        ("exploration, hazard-sparse maps: the same ratio", "≈ 1 (no significant improvement)", ("about", 1.0),
         _headline(main, "exploration_sparse_ratio"), "eval: exploration_sparse_ratio", "not run"),
        ("navigation success, model on 100k frames (ours: the main model): nav+affordance / nav", "1.45 (+45 %)", ("about", 1.45),
         _headline(main, "navigation_success_ratio"), "eval: navigation_success_ratio", "not run"),
        ("navigation success, model on 20k frames (ours: random-20): nav+affordance / nav", "1.25 (+25 %)", ("about", 1.25),
         _ratio_of(sampling, "navigation", "all", "nav+affordance[random-20]"), "compare: ratios.navigation.all[nav+affordance[random-20]]", "not run"),
        ("navigation success, model on 100k frames (ours: random-100): nav+affordance / nav", "1.45 (+45 %)", ("about", 1.45),
         _ratio_of(sampling, "navigation", "all", "nav+affordance[random-100]"), "compare: ratios.navigation.all[nav+affordance[random-100]]", "not run"),
        ("active 40 % / random 100 %: navigation success", "> 1 (active beats random with 40 % of the data)", ("above", 1.0),
         _comparison(sampling, "active-40/random-100"), "compare: comparisons[active-40/random-100]", "not run"),
        ("active 100 % / random 100 %: navigation success", "> 1.10 (more than 10 % at 100k)", ("above", 1.1),
         _comparison(sampling, "active-100/random-100"), "compare: comparisons[active-100/random-100]", "not run"),
        ("active 40 % / random 40 %: navigation success (equal frames; not in the paper)", "-", None,
         _comparison(sampling, "active-40/random-40"), "compare: comparisons[active-40/random-40]", "not run"),
        ("exploration, hazard-dense maps: frontier+affordance / ppo", "≈ 1.70 (+70 % over RL, exploration)", ("about", 1.7),
         _versus(main, "exploration/dense/frontier+affordance/ppo"), "eval: versus[exploration/dense/frontier+affordance/ppo]", no_ppo),
        ("navigation success: nav+affordance / ppo-nav", "> 1 (PPO beats no affordance agent)", ("above", 1.0),
         _versus(main, "navigation/all/nav+affordance/ppo-nav"), "eval: versus[navigation/all/nav+affordance/ppo-nav]", no_ppo),
        ("exploration, hazard-sparse maps: human / frontier+affordance", "≈ 3 (humans explore upwards of 3× the closest agent)", ("about", 3.0),
         _versus(main, "exploration/sparse/human/frontier+affordance"), "eval: versus[exploration/sparse/human/frontier+affordance]", no_human),
        ("navigation success: human / nav+affordance", "no figure (no participant finished all 15 trials without damage)", None,
         _versus(main, "navigation/all/human/nav+affordance"), "eval: versus[navigation/all/human/nav+affordance]", no_human),
    ]


def ppo_budget(main: dict) -> list[str]:
    """paper.md's sentence on the PPO policies the protocol ran (none: no sentence; their rows say "not run")."""
    trained = {agent: row["samples"] for agent, row in sorted(main.get("samples", {}).items()) if agent in RL_AGENT_NAMES}
    if not trained:
        return []
    budgets = ", ".join(f"`{agent}` {samples:,}" for agent, samples in trained.items())
    return [f"PPO policies (`--rl-models`): {budgets} env steps (the paper: the best of 3 runs of 2M).", ""]


def paper_markdown(config: ReproduceConfig, built: dict, main: dict, sampling: dict) -> str:
    """paper.md from the main evaluation's and compare-sampling's report.json."""
    protocol, compare = config.eval_config, config.compare_config
    maps = main["maps"]
    lines = [
        "# The paper's figures beside ours",
        "",
        f"Scale {config.scale:g} of the paper's sizes (seed {config.seed}): the main model trained on "
        f"{built['train']['train_frames']:,} of {built['label']['frames']:,} labelled frames ({built['collect']['walks']:,} random walks; the paper: ~100k); "
        f"compare-sampling's budget {compare.budget:,} frames (the paper: 100k; its random-20 seed model {compare.budget // 5:,}, the paper's 20k), "
        f"{config.replicates} replicate(s). Every model: {config.train.arch}, {config.train.epochs} epochs (the paper: a ResNet-18 UNet, 50 epochs).",
        "",
        f"Full protocol (`eval/`): test maps hazard-dense {maps['dense']}, hazard-sparse {maps['sparse']}; {protocol.runs} run(s) per map and task, "
        f"exploration {protocol.exploration_steps} steps, navigation {protocol.navigation_steps} steps (the paper: 5 runs, 2000 and 1000 steps). "
        f"compare-sampling (`compare/`): {config.sampling_eval.runs} run(s) per map, tasks {', '.join(config.sampling_eval.tasks)}.",
        "",
        *ppo_budget(main),
        "Intervals are 95 % (percentile bootstrap over maps for ratios); p: the paired sign-flip permutation test over maps "
        "of the difference behind each ratio (two-sided). All of them are the sub-stages' own, read from their report.json "
        "(the tables behind them: `eval/report.md`, `compare/.../report.md`).",
        "",
        "| figure | the paper | ours [95 % CI], p | reading | from |",
        "|---|---|---|---|---|",
    ]
    for name, paper, claim, figure, source, missing in paper_rows(main, sampling):
        ours = missing if not figure["ran"] else figure_cell(figure, "x") if figure["x"] is not None else "n/a: ran, but the baseline is 0 (or no map of this split)"
        lines.append(f"| {name} | {paper} | {ours} | {reading(claim, figure)} | {source} |")
    seg = main.get("segmentation", {}).get("all")
    if seg and seg.get("iou") is not None:
        low, high = seg.get("iou_ci95") or (math.nan, math.nan)
        lines += ["", f"Segmentation IoU of the main model (non-navigable class, test maps, against ground truth): {seg['iou']:.3f} [{low:.3f}, {high:.3f}]."]
    return "\n".join(lines) + "\n"
