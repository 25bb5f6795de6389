"""The paper's sample-efficiency comparison (§4.2, Fig. 5 and 8): random vs active sampling at a budget.

    report = compare_sampling(CompareConfig(scale=0.05), "runs/compare")

The paper's budget is 100k frames: a seed model on 20k random frames, then 4
active rounds of 20k, against a model on 100k random frames. At ``scale`` S the
budget is ``S * 100_000`` frames and five models are built from three loops
(:mod:`l2m.pipeline.loop`):

- ``DIR/active``: the seed round (random, 20 %) and 4 active rounds of 20 % each;
  its round 0 is ``random-20``, round 1 ``active-40``, round 4 ``active-100``.
- ``DIR/random``: one round of random walks with the whole budget, ``random-100``
  (the same walk seeds as the seed round, so its first 20 % are those walks).
- ``DIR/random-40``: one round of random walks with 40 %, ``random-40``. The paper
  has no such model; it is the equal-frames control of ``active-40``, without
  which "active at 40 % beats random" cannot be told from "more frames help".

Every model is trained with the same TrainConfig, from scratch. Then
:func:`l2m.pipeline.evaluate.evaluate` runs the full navigation protocol and the
segmentation task on the test maps (``nav+affordance`` once per model, its twin
``nav`` once; no replays unless asked) into ``DIR/eval`` (report.md, report.json, the plots), with
``random-20`` first (the headline ratios are its). Everything resumes: the loops
and the evaluation skip what is finished.

One such comparison trains each model once, and at a small budget a model's
quality swings from one training run to the next (docs/design.md §10). With
``replicates`` R > 1 the whole comparison is repeated R times, replicate r
walking with ``seed + r`` and training with ``train.seed + r``: replicate 0 in
``DIR`` itself, replicate r in ``DIR/replicate-r``, and ``DIR/pooled`` holds one
report over every replicate's episodes (the agents that use no model, the same
episodes in every replicate, counted once) with a table per replicate, so the
spread between replicates, which the pooled intervals (over trials and maps)
leave out, is in view.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

from l2m.errors import L2MError, invalid

from .evaluate import EvalConfig, Evaluation, read_evaluation, run_evaluation, write_report
from .evaluation.protocol import uses_model
from .loop import LOOP_NAME, LoopConfig, checkpoint, loop
from .stage import execution, first_difference, locks_output, selection
from .train_config import TrainConfig

PAPER_BUDGET = 100_000  # frames of the paper's comparison
ROUNDS = 4  # active rounds after the seed round: 20 % + 4 x 20 %
LOOP_NAMES = ("active", "random", "random-40")  # one comparison's loops, by folder: the seed and active rounds, random-100, random-40


class CompareError(L2MError):
    """Folders that cannot be pooled into one comparison."""


@dataclass(frozen=True)
class CompareConfig:
    """The comparison at a fraction ``scale`` of the paper's budget."""

    scale: float = 0.05  # budget = scale * 100k frames (0.05: 5k frames; see the README for the time it takes)
    maps: str = "train"  # maps the walks sample
    resolution: str = "96x72"  # camera image WxH [px], of the walks and of the evaluation
    seed: int = 0  # base seed of the loops' walks
    replicates: int = selection(1)  # whole comparisons, replicate r with walk seed + r and train seed + r; > 1 adds DIR/pooled
    train: TrainConfig = field(default_factory=lambda: TrainConfig(epochs=5))  # every model's training, from scratch
    # The paper compares the models on navigation success and segmentation: the geometric twin runs once,
    # the affordance agent once per model; exploration would double the time and is left to --eval-tasks.
    # The report pairs active and random at equal frames (40 %, 100 %) and the paper's claim, active at 40 % against random at 100 %.
    eval: EvalConfig = field(default_factory=lambda: EvalConfig(
        tasks=("navigation", "segmentation"), navigation_agents=("nav", "nav+affordance"), replays=False,
        compare=("active-40/random-40", "active-100/random-100", "active-40/random-100")))  # its resolution is ours
    workers: int = execution(1)

    def __post_init__(self) -> None:
        problems = []
        if not 0 < self.scale <= 1 or round(self.scale * PAPER_BUDGET) < 5:
            problems.append(f"scale must be in (0, 1] and give >= 5 frames, got {self.scale}")
        if self.replicates < 1:
            problems.append(f"replicates must be >= 1, got {self.replicates}")
        invalid("compare config", problems)

    @property
    def budget(self) -> int:
        """The whole budget [frames]; a fifth of it per round."""
        return round(self.scale * PAPER_BUDGET)

    def loops(self, replicate: int = 0) -> dict[str, LoopConfig]:
        """The loops of one replicate, by directory name."""
        fifth = max(1, self.budget // 5)
        train = replace(self.train, seed=self.train.seed + replicate)
        base = LoopConfig(maps=self.maps, resolution=self.resolution, seed=self.seed + replicate, train=train, workers=self.workers,
                          frames_per_round=fifth, seed_frames=fifth, rounds=ROUNDS)
        return dict(zip(LOOP_NAMES, (base, replace(base, rounds=0, seed_frames=5 * fifth), replace(base, rounds=0, seed_frames=2 * fifth))))


def replicate_dir(out: Path, replicate: int) -> Path:
    """Replicate 0 is ``DIR`` itself (the layout of a single comparison), replicate r >= 1 ``DIR/replicate-r``."""
    return out if replicate == 0 else out / f"replicate-{replicate}"


@locks_output("out_dir")
def compare_sampling(config: CompareConfig, out_dir: str | Path, *, quiet: bool = False) -> dict:
    """Build the five models and evaluate them in one report, per replicate, and pool the replicates;
    returns the last report written (with ``loops``: every replicate's loop.json, by loop name)."""
    out = Path(out_dir)
    eval_config = replace(config.eval, resolution=config.resolution, workers=config.workers)
    evaluations, loops = [], []
    for r in range(config.replicates):
        where = replicate_dir(out, r)
        loops.append({name: loop(cfg, where / name, quiet=quiet) for name, cfg in config.loops(r).items()})
        models = {
            "random-20": str(checkpoint(where / "active", 0)),
            "random-40": str(checkpoint(where / "random-40", 0)),
            "active-40": str(checkpoint(where / "active", 1)),
            "random-100": str(checkpoint(where / "random", 0)),
            "active-100": str(checkpoint(where / "active", ROUNDS)),
        }
        evaluations.append(run_evaluation(eval_config, models, where / "eval", quiet=quiet))
    if config.replicates == 1:
        return evaluations[0].report | {"loops": loops}
    return write_pooled(evaluations, loops, out / "pooled") | {"loops": loops}


def write_pooled(evaluations: list[Evaluation], loops: list[dict[str, dict]], out_dir: Path) -> dict:
    """The pooled report of the replicates' evaluations (each with its report) and loops into ``out_dir``."""
    summary = [replicate_summary(r, loop_seeds(loops[r]["active"])[0], e.report, loops[r]) for r, e in enumerate(evaluations)]
    return write_report(pooled(evaluations), out_dir, extra={"replicates": summary})


@locks_output("out_dir")
def pool_replicates(dirs: list[str | Path], out_dir: str | Path) -> dict:
    """The pooled report of comparisons run apart, one replicate a folder, from their results alone.

    Replicate r of ``--replicates R`` is ``compare-sampling --seed S+r --train-seed T+r`` on its own, so the
    replicates can run on several machines or in several sessions. Each folder needs only what
    :func:`~l2m.pipeline.evaluate.read_evaluation` reads (``eval/report.json``, ``eval/episodes/``) and its
    loops' ``loop.json``: no logs, shards or models. The folders must hold one comparison (the same
    recipes but for the two seeds), distinct seeds, and the same episodes of the agent that uses no model:
    different episodes there mean different code, whose replicates do not pool.
    """
    where = [Path(d) for d in dirs]
    if len(where) < 2:
        raise CompareError(f"pooling needs at least two replicate folders, got {len(where)}")
    evaluations = [read_evaluation(d / "eval") for d in where]
    loops = [{name: read_loop(d / name) for name in LOOP_NAMES} for d in where]
    check_replicates(where, evaluations, loops)
    return write_pooled(evaluations, loops, Path(out_dir))


def read_loop(loop_dir: Path) -> dict:
    """A loop's loop.json, checked for what pooling reads: its recipe's two seeds and its rounds."""
    path = loop_dir / LOOP_NAME
    try:
        report = json.loads(path.read_text())
        seeds = (report["config"]["seed"], report["config"]["train"]["seed"])
        rounds = report["rounds"]
    except FileNotFoundError:
        raise CompareError(f"{loop_dir}: no {LOOP_NAME}; is the folder above it a compare-sampling --out?") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise CompareError(f"{path}: not a loop.json ({type(exc).__name__}: {exc})") from None
    if not all(isinstance(s, int) for s in seeds) or not isinstance(rounds, list):
        raise CompareError(f"{path}: not a loop.json (seeds {seeds}, rounds of type {type(rounds).__name__})")
    return report


def loop_seeds(loop_report: dict) -> tuple[int, int]:
    """(walk seed, train seed) of a loop: what tells one replicate from another."""
    return loop_report["config"]["seed"], loop_report["config"]["train"]["seed"]


def check_replicates(dirs: list[Path], evaluations: list[Evaluation], loops: list[dict[str, dict]]) -> None:
    """Refuse, naming the folder, replicates of different comparisons (:func:`pool_replicates`)."""

    def seedless(recipe: dict) -> dict:
        return recipe | {"seed": None, "train": recipe["train"] | {"seed": None}}

    def model_free(e: Evaluation) -> list[dict]:
        return [r for r in e.results if r["task"] != "segmentation" and not uses_model(r["agent"])]

    seen: dict[tuple[int, int], Path] = {}
    for d, e, loop_reports in zip(dirs, evaluations, loops):
        pairs = [(d / "eval", evaluations[0].report["config"], e.report["config"])]
        pairs += [(d / name, seedless(loops[0][name]["config"]), seedless(loop_reports[name]["config"])) for name in LOOP_NAMES]
        for where, first, this in pairs:
            if (found := first_difference(first, this)) is not None:
                field_name, was, now = found
                raise CompareError(f"{where}: not a replicate of {dirs[0]}: its {field_name} is {now!r}, there {was!r}")
        seeds = loop_seeds(loop_reports["active"])
        if any(loop_seeds(loop_reports[name]) != seeds for name in LOOP_NAMES):
            raise CompareError(f"{d}: its loops have different seeds, so they are not one comparison")
        if seeds in seen:
            raise CompareError(f"{d} and {seen[seeds]} are the same replicate (walk seed {seeds[0]}, train seed {seeds[1]})")
        seen[seeds] = d
        if model_free(e) != model_free(evaluations[0]):
            raise CompareError(f"{d / 'eval'}: its model-free episodes differ from {dirs[0]}'s: another version of the code made them")


def pooled(evaluations: list[Evaluation]) -> Evaluation:
    """One evaluation of every replicate's episodes. An agent that uses no model ran the same episodes (seeds,
    maps, config) in every replicate: its results are taken once, from the first, not counted R times."""
    first = evaluations[0]

    def from_model(result: dict) -> bool:
        return result["task"] == "segmentation" or uses_model(result.get("agent", ""))

    def by_name(attribute: str) -> dict[str, list]:  # {model name: its value in each replicate}
        return {name: [getattr(e, attribute)[name] for e in evaluations] for name in getattr(first, attribute)}

    results = list(first.results) + [r for e in evaluations[1:] for r in e.results if from_model(r)]
    samples = {  # each replicate trained its own model of each name: the mean of theirs
        agent: row | {"samples": round(sum(e.samples[agent]["samples"] or 0 for e in evaluations) / len(evaluations)),
                      "unit": f"{row['unit']} (mean of {len(evaluations)} replicates' models)"}
        for agent, row in first.samples.items()
    }
    return Evaluation(first.config, results, by_name("model"), by_name("model_sha256"), first.rl_paths, samples)


def replicate_summary(replicate: int, seed: int, report: dict, loops: dict[str, dict]) -> dict:
    """One replicate's figures for the pooled report: each model's navigation success and IoU, its
    comparisons, and the active loop's hazard-walk fraction per round."""
    navigation = report["navigation"].get("all", {})
    segmentation = report.get("segmentation_by_model", {})
    models = {}
    for name, rows in segmentation.items():
        nav = navigation.get(f"nav+affordance[{name}]", {})
        seg = rows.get("all", {})
        models[name] = {"success_rate": nav.get("success_rate"), "success_rate_ci95": nav.get("success_rate_ci95"),
                        "iou": seg.get("iou"), "iou_ci95": seg.get("iou_ci95")} | {
                        f"iou_{k}": seg.get(f"iou_{k}") for k in ("lava", "monster")}
    hazard = [row["hazard_walk_fraction"] for row in loops["active"]["rounds"]]
    return {"replicate": replicate, "seed": seed, "models": models, "comparisons": report.get("comparisons", {}),
            "active_hazard_walk_fraction": hazard, "random_hazard_walk_fraction": loops["random"]["rounds"][0]["hazard_walk_fraction"]}
