"""demo: the whole pipeline on small defaults, start to finish, resumable.

    report = demo(DemoConfig(), "runs/demo")

collect (train maps) -> label -> train ``unet-small`` -> evaluate (test maps), each
stage writing into its own folder under ``out``: ``logs/``, ``dataset/``,
``model/``, ``eval/``. Every stage skips what it finished before, so running the
demo again after an interruption picks up where it stopped. The defaults are
sized to finish in under 10 minutes on a 2-core laptop; the full protocol of the
paper is ``cli.py evaluate`` with its own defaults.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from l2m.errors import L2MError, invalid

from .collect import CollectConfig, collect
from .evaluate import EvalConfig, evaluate
from .label import label
from .labels.backproject import LabelConfig
from .stage import execution
from .train_config import TrainConfig


class DemoError(L2MError):
    """A stage of the demo's (or reproduce's) chain failed; the message names the stage and the problem."""


@dataclass(frozen=True)
class DemoConfig:
    """Small defaults for every stage. Each stage's own config can be swapped in whole."""

    collect: CollectConfig = field(default_factory=lambda: CollectConfig(maps="0-23", walks_per_map=22, walks_per_file=22))
    label: LabelConfig = field(default_factory=LabelConfig)
    train: TrainConfig = field(default_factory=lambda: TrainConfig(epochs=4))  # always resumed: see demo()
    # The protocol's navigation length (1000 steps); one run per map and no random / nav-replan1 agents,
    # so the demo keeps to about 10 minutes (the full protocol: `cli.py evaluate` with its defaults).
    evaluate: EvalConfig = field(
        default_factory=lambda: EvalConfig(
            maps="test",
            runs=1,
            exploration_agents=("frontier", "frontier+affordance", "frontier-depth"),
            navigation_agents=("nav", "nav+affordance", "nav-depth"),
            exploration_steps=500,
            navigation_steps=1000,
            segmentation_frames=20,
        )
    )
    workers: int = execution(2)  # processes for collect, label and evaluate
    ray: str = execution("")  # or their units as Ray tasks: local, auto or a cluster address
    overwrite: bool = execution(False)  # every stage recomputes what an earlier demo recorded with another recipe

    def __post_init__(self) -> None:
        invalid("DemoConfig", [f"workers must be >= 1, got {self.workers}"] if self.workers < 1 else [])


def demo(config: DemoConfig, out_dir: str | Path, *, quiet: bool = False, say=print) -> dict[str, Any]:
    """Run (or resume) the four stages under ``out_dir``; return the evaluation report plus timings.

    ``say`` receives one line per stage as it finishes (``print`` by default).
    """
    out = Path(out_dir)
    run_on = {"workers": config.workers, "ray": config.ray, "overwrite": config.overwrite}  # the units' stages
    built = build_model(config.collect, config.label, config.train, out, run_on, quiet=quiet, say=say)
    seconds, evaluation = built["seconds"], out / "eval"
    t0 = time.perf_counter()
    report = evaluate(replace(config.evaluate, **run_on), built["model"], evaluation, quiet=quiet)
    seconds["evaluate"] = time.perf_counter() - t0
    say(f"evaluate: {evaluation} ({seconds['evaluate']:.0f} s)")
    return {"report": report, "report_md": str(evaluation / "report.md"), "seconds": seconds}


def build_model(
    collect_config: CollectConfig, label_config: LabelConfig, train_config: TrainConfig, out: Path, run_on: dict[str, Any],
    *, quiet: bool = False, say=print,
) -> dict[str, Any]:
    """collect -> label -> train into ``out/logs``, ``out/dataset``, ``out/model`` (each resumes); the chain
    that demo and reproduce share. ``run_on``: the execution fields (workers, ray, overwrite) of the stages.

    Returns ``model`` (best.pt), the stages' reports (``collect``, ``label``, ``train``) and ``seconds`` per stage.
    """
    from .train import train  # torch, only once the chain runs

    logs, dataset, model = out / "logs", out / "dataset", out / "model"
    seconds: dict[str, float] = {}

    t0 = time.perf_counter()
    collected = collect(replace(collect_config, **run_on), logs, quiet=quiet)
    seconds["collect"] = time.perf_counter() - t0
    say(f"collect: {collected['walks']} walks, {collected['frames']} frames in {logs} ({seconds['collect']:.0f} s)")

    t0 = time.perf_counter()
    labelled = label(replace(label_config, **run_on), logs, dataset, quiet=quiet)
    seconds["label"] = time.perf_counter() - t0
    if labelled.get("failed"):
        raise DemoError(f"label: {len(labelled['failed'])} log(s) failed: {', '.join(f['log'] for f in labelled['failed'])}")
    say(f"label: {labelled['frames']} frames into {dataset} ({seconds['label']:.0f} s)")

    t0 = time.perf_counter()
    trained = train(replace(train_config, resume=True, overwrite=run_on.get("overwrite", False)), dataset, model, quiet=quiet)
    seconds["train"] = time.perf_counter() - t0
    say(f"train: {train_config.arch}, {trained['epochs']} epochs into {model} ({seconds['train']:.0f} s)")
    return {"model": model / "best.pt", "collect": collected, "label": labelled, "train": trained, "seconds": seconds}


def headline_table(report_md: str | Path) -> str:
    """The "Headline" section of a report.md, as printed at the end of the demo."""
    lines = Path(report_md).read_text().splitlines()
    start = lines.index("## Headline")
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
    return "\n".join(line for line in lines[start + 1 : end] if line.strip())
