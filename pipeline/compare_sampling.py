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
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from l2m.errors import invalid

from .evaluate import EvalConfig, evaluate
from .loop import LoopConfig, checkpoint, loop
from .stage import execution
from .train_config import TrainConfig

PAPER_BUDGET = 100_000  # frames of the paper's comparison
ROUNDS = 4  # active rounds after the seed round: 20 % + 4 x 20 %


@dataclass(frozen=True)
class CompareConfig:
    """The comparison at a fraction ``scale`` of the paper's budget."""

    scale: float = 0.05  # budget = scale * 100k frames (0.05: 5k frames; see the README for the time it takes)
    maps: str = "train"  # maps the walks sample
    resolution: str = "96x72"  # camera image WxH [px], of the walks and of the evaluation
    seed: int = 0  # base seed of both loops' walks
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
        invalid("compare config", problems)

    @property
    def budget(self) -> int:
        """The whole budget [frames]; a fifth of it per round."""
        return round(self.scale * PAPER_BUDGET)

    def loops(self) -> dict[str, LoopConfig]:
        fifth = max(1, self.budget // 5)
        base = LoopConfig(maps=self.maps, resolution=self.resolution, seed=self.seed, train=self.train, workers=self.workers,
                          frames_per_round=fifth, seed_frames=fifth, rounds=ROUNDS)
        return {"active": base, "random": replace(base, rounds=0, seed_frames=5 * fifth), "random-40": replace(base, rounds=0, seed_frames=2 * fifth)}


def compare_sampling(config: CompareConfig, out_dir: str | Path, *, quiet: bool = False) -> dict:
    """Build the five models and evaluate them in one report; returns the report (with ``loops``: every loop.json)."""
    out = Path(out_dir)
    loops = {name: loop(cfg, out / name, quiet=quiet) for name, cfg in config.loops().items()}
    models = {
        "random-20": str(checkpoint(out / "active", 0)),
        "random-40": str(checkpoint(out / "random-40", 0)),
        "active-40": str(checkpoint(out / "active", 1)),
        "random-100": str(checkpoint(out / "random", 0)),
        "active-100": str(checkpoint(out / "active", ROUNDS)),
    }
    report = evaluate(replace(config.eval, resolution=config.resolution, workers=config.workers), models, out / "eval", quiet=quiet)
    return report | {"loops": loops}
