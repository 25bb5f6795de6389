"""evaluate: the planner stack with and without affordance maps, on held-out maps (docs/design.md §9).

    report = evaluate(EvalConfig(), "runs/train/best.pt", "runs/eval")

Three tasks, each split into work units (one episode, or one map's frames,
:mod:`~l2m.pipeline.evaluation.units`) run by the stage driver
:func:`~l2m.pipeline.stage.run_stage`; a worker runs ``batch`` episodes in
lockstep, their frames through the model in one forward pass
(:func:`~l2m.pipeline.evaluation.episode.run_episodes`):

- **exploration**: each agent of ``exploration_agents``, ``runs`` episodes per
  test map from the map's start (each run with its own noise and monster seed), until ``exploration_steps`` or
  ``exploration_max_damage``. The metric is the floor area the centre scanline
  has observed [m²], measured by the scorer on a map built at the *true* pose (so
  odometry drift cannot inflate it), sampled every ``coverage_every`` steps.
- **navigation**: each agent of ``navigation_agents``, ``runs`` trials per map
  (the same start and goal, each with its own noise and monster seed) to
  ``world.nav_goal``, given to the agent relative to its start; success when the
  true pose comes within ``success_radius`` within ``navigation_steps``. Trials
  run on past any damage, so success can be read against every damage budget;
  the headline success and SPL (Anderson et al. 2018) allow
  ``navigation_max_damage``. SPL's shortest path avoids lava (the generator
  guarantees one).
- **segmentation**: IoU, precision and recall of the model's non-navigable class
  (P > 0.5) against the renderer's ground truth, on frames from random poses.

Several models in one report: pass ``{name: checkpoint}`` as the model; every
affordance agent then runs once per model, named ``agent[name]`` (e.g.
``frontier+affordance[active-40]``), and segmentation runs once per model. The
headline ratios are those of the first model.

Maps are split hazard-dense / hazard-sparse by ``l2m.sim.mapgen.hazard_split``.
This module is the stage alone; the protocol, the scorer, the episode loop, the
units and the report are the :mod:`l2m.pipeline.evaluation` package, which
``play``, ``rl`` and ``compare_sampling`` share.
Each unit writes its result JSON (and, for episodes, an MCAP replay with the
/nav/ topics) atomically; the JSON is the completion mark and holds the unit's
recipe (:attr:`Unit.recipe`: the EvalConfig but the fields that only choose
units, the checkpoint's sha256 where the unit runs the model, the result
version). A re-run skips the finished units whose recipe matches and refuses,
before running anything, a result recorded with another recipe (``overwrite``
recomputes it). The scorer reads ground truth; the agents never do.
"""

from __future__ import annotations

import contextlib
import functools
import json
import sys
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from l2m.datasets.files import atomic_path, write_json_atomic
from l2m.datasets.manifest import sha256_file

from .evaluation.episode import run_episodes
from .evaluation.protocol import EvalConfig, EvaluateError, model_agents, model_name, uses_model
from .evaluation.markdown import write_markdown
from .evaluation.plots import write_plots
from .evaluation.report import aggregate
from .evaluation.scoring import segmentation_result
from .evaluation.units import RESULT_VERSION, Unit, batches, plan_units, stored_batch, stored_recipe, stored_units
from .nav.agents import RL_AGENT_NAMES
from .progress import stage_progress
from .stage import RecipeMismatch, check_unchanged, config_from_recipe, failure_line, run_stage


def run_batch(batch: tuple[Unit, ...], live=None) -> list[dict[str, Any]]:
    """Run one work item (:func:`~.evaluation.units.batches`; the stage driver skips it when done); write the
    result JSON (the completion mark) and the replay of each unit not done yet; return every unit's result.

    live: a :class:`~l2m.pipeline.live.LiveServer` that streams the episode's replay as it is written
    """
    stored = stored_units(batch)
    if batch[0].task == "segmentation":
        unit = batch[0]
        results = [segmentation_result(unit.config, unit.map_seed, unit.model_path, unit.agent)]
    else:
        results = run_episodes(batch, live, record=[r is None for r in stored])
    for unit, result, done in zip(batch, results, stored):
        if done is None:
            result["recipe"] = unit.recipe
            check_unchanged(unit.result_path(), stored_recipe, unit.recipe, overwrite=unit.config.overwrite)
            write_json_atomic(unit.result_path(), result)
    return [result if done is None else done for result, done in zip(results, stored)]


def run_unit(unit: Unit, live=None) -> dict[str, Any]:
    """Run one unit alone (a batch of one): :func:`run_batch`."""
    return run_batch((unit,), live)[0]


def _torch_threads() -> int | None:
    """torch's thread count if torch is already imported in this process, else None."""
    torch = sys.modules.get("torch")
    return None if torch is None else torch.get_num_threads()


def learned_samples(config: EvalConfig, checkpoints: dict[str, dict], rl_paths: dict[str, str]) -> dict[str, dict]:
    """What each agent's learned part consumed: the affordance model's training frames, PPO's env steps.

    ``checkpoints``: model name ("" for a single unnamed model) -> its checkpoint dict.
    """
    out: dict[str, dict] = {}
    agents = (config.exploration_agents if "exploration" in config.tasks else ()) + (
        config.navigation_agents if "navigation" in config.tasks else ()
    )
    for agent in agents:
        name = model_name(agent)
        if uses_model(agent) and name in checkpoints:
            frames = checkpoints[name].get("train_frames")  # None for a checkpoint made outside train
            out[agent] = {"learned": "affordance model", "samples": frames, "unit": "labelled frames"}
        elif agent in rl_paths:
            from .rl.agent import model_samples

            out[agent] = {"learned": "PPO policy", "samples": model_samples(rl_paths[agent]), "unit": "env steps"}
    return out


@dataclass(frozen=True)
class Evaluation:
    """A finished evaluation: every unit's result and what they ran with, what :func:`write_report` reads."""

    config: EvalConfig  # with the affordance agents named per model
    results: list[dict[str, Any]]  # the units' and the human rows
    model: Any  # the checkpoint path, {name: path}, or None
    model_sha256: Any
    rl_paths: dict[str, str]
    samples: dict[str, dict]  # what each agent's learned part consumed (:func:`learned_samples`)
    report: dict[str, Any] | None = None  # what run_evaluation wrote to report.json (None: not written)


def evaluate(config: EvalConfig, model_path: str | Path | dict[str, str | Path] | None, out_dir: str | Path, **options: Any) -> dict[str, Any]:
    """Run (or resume) the evaluation; write report.json, report.md and the plots; return the report.

    :func:`run_evaluation` (its keyword ``options``: quiet, live, human, rl_models), which writes the report.
    """
    return run_evaluation(config, model_path, out_dir, **options).report


def write_report(evaluation: Evaluation, out_dir: str | Path, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """report.json (the report, :mod:`~l2m.pipeline.evaluation.report`, with ``extra`` merged in), report.md and
    the plots of ``evaluation`` into ``out_dir``; returns the report."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    config = evaluation.config
    report = aggregate(evaluation.results, config)
    report["model"] = evaluation.model
    report["rl_models"] = evaluation.rl_paths
    report["samples"] = evaluation.samples
    report["config"] = config.to_json()
    report["recipe"] = {"stage": "evaluate", "result_version": RESULT_VERSION, "model_sha256": evaluation.model_sha256, "config": config.to_json()}
    report |= extra or {}
    write_json_atomic(out / "report.json", report)
    write_plots(report, out)
    with atomic_path(out / "report.md") as tmp:
        tmp.write_text(write_markdown(report))
    return report


def read_evaluation(out_dir: str | Path) -> Evaluation:
    """A finished evaluation read back from its folder alone (report.json and the episodes its recipe names),
    without the checkpoints it ran: how results made on another machine or in another session are pooled.

    The episodes must reproduce the stored report's tables, so a folder whose report holds rows that are not
    units (the ``human`` rows, PPO agents, whose policies the recipe names by path) or whose episodes were
    changed since is refused; every refusal is an :class:`EvaluateError` naming the folder.
    """
    out = Path(out_dir)
    path = out / "report.json"
    try:
        report = json.loads(path.read_text())
        recipe = report["recipe"]
        config = config_from_recipe(EvalConfig, report["config"])
    except FileNotFoundError:
        raise EvaluateError(f"{out}: no report.json, so no finished evaluation: finish it first (the same command again)") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise EvaluateError(f"{path}: not a report.json of evaluate ({type(exc).__name__}: {exc})") from None
    except RecipeMismatch as exc:
        raise EvaluateError(f"{path}: {exc}") from None
    if report.get("rl_models"):
        raise EvaluateError(f"{path}: has PPO agents, whose policies it names by path; only evaluations without them are read back")
    model = report.get("model")
    if isinstance(model, dict):  # report.json sorts its keys: the models' order (the first is the headline's) is the agents'
        named = [model_name(a) for a in config.navigation_agents + config.exploration_agents if uses_model(a)]
        model = {name: model[name] for name in dict.fromkeys(named + sorted(model)) if name in model}
    units = plan_units(config, model, out, recipe.get("model_sha256"))
    try:
        results = stored_units(tuple(units))
    except RecipeMismatch as exc:
        raise EvaluateError(str(exc)) from None
    missing = [u for u, r in zip(units, results) if r is None]
    if missing:
        raise EvaluateError(f"{out}: {len(missing)} of {len(units)} units have no readable result, e.g. {missing[0].result_path()}")
    tables = aggregate(results, config)
    changed = sorted(key for key, value in json.loads(json.dumps(tables)).items() if report.get(key) != value)  # JSON's lists, not tuples
    if changed:
        raise EvaluateError(f"{path}: its {', '.join(changed)} differ from those of its episodes (rows that are not units, or episodes changed since)")
    # The report as run_evaluation returned it: the tables and the agents in the order the Markdown shows them.
    samples = report.get("samples", {})
    samples = {a: samples[a] for a in dict.fromkeys(config.exploration_agents + config.navigation_agents + tuple(sorted(samples))) if a in samples}
    return Evaluation(config, results, model, recipe.get("model_sha256"), {}, samples, report | tables | {"model": model, "samples": samples})


def run_evaluation(
    config: EvalConfig,
    model_path: str | Path | dict[str, str | Path] | None,
    out_dir: str | Path,
    *,
    quiet: bool = False,
    live: str | None = None,
    live_token: str | None = None,
    human: str | Path | None = None,
    rl_models: tuple[str | Path, ...] = (),
    extra_report: Callable[[Evaluation], dict[str, Any]] | None = None,
) -> Evaluation:
    """Run (or resume) every unit of the evaluation, write its report (:func:`write_report`); returns the evaluation.

    ``model_path``: one checkpoint, or ``{name: checkpoint}`` (ordered; the first gives the headline ratios).
    live: HOST:PORT to stream each episode to Foxglove as it runs (one at a time: workers 1, replays on)
    human: a ``cli.py play --out`` directory whose results join the report as ``human`` rows
    rl_models: train-rl models, at most one per task; each adds its agent (``ppo``, ``ppo-nav``)
    extra_report: figures of the finished evaluation to merge into its report (written once, while the folder is locked)

    ``config.workers`` and ``config.ray`` say where the units run (:func:`~l2m.pipeline.executor.run_units`).
    Units that fail every attempt are named in an :class:`EvaluateError` raised
    once the others have finished (and been saved); no report is written for an
    incomplete evaluation, and a re-run does only the failed units.
    """
    out = Path(out_dir)
    if live is not None and (config.workers > 1 or config.ray or not config.replays):
        raise EvaluateError("--live streams one episode's replay at a time: it needs --workers 1, no --ray, and replays on")
    rl_paths: dict[str, str] = {}
    if rl_models or set(config.exploration_agents + config.navigation_agents) & set(RL_AGENT_NAMES):
        from .rl import RLError
        from .rl.agent import with_rl_agents

        try:
            config, rl_paths = with_rl_agents(config, list(rl_models))
        except RLError as exc:
            raise EvaluateError(str(exc)) from None
    extra = []
    if human is not None:
        from .evaluation.human import human_results

        extra = human_results(config, human)
    named = isinstance(model_path, dict)
    if config.compare and not named:
        raise EvaluateError("--compare A/B compares named models: give each as --model NAME=CKPT")
    paths = [str(p) for p in model_path.values()] if named else [] if model_path is None else [str(model_path)]
    if named:
        if not model_path or any(not n or not all(c.isalnum() or c in "-_.%" for c in n) for n in model_path):
            raise EvaluateError(f"model names must be non-empty letters, digits, '-', '_', '.', '%', got {list(model_path)}")
        names = tuple(model_path)
        unknown = sorted({n for pair in config.compare for n in pair.split("/")} - set(names))
        if unknown:
            raise EvaluateError(f"--compare names {', '.join(unknown)}, which no --model NAME=CKPT gives (models: {', '.join(names)})")
        config = replace(config, exploration_agents=model_agents(config.exploration_agents, names),
                         navigation_agents=model_agents(config.navigation_agents, names))
    shas: list[str] = []
    checkpoints: dict[str, dict] = {}
    if config.needs_model():
        if not paths:
            raise EvaluateError("these tasks need a model checkpoint (--model)")
        from l2m.models.inference import read_checkpoint

        for name, path in zip(tuple(model_path) if named else ("",), paths):
            checkpoints[name] = read_checkpoint(path)  # fail now, with the checkpoint's own one-line message
        shas = [sha256_file(path) for path in paths]
        if not config.ray:  # the units run on this machine: a device it lacks fails now, not in every unit
            from l2m.models import ModelError, resolve_device

            try:
                resolve_device(config.device)
            except ModelError as exc:
                raise EvaluateError(str(exc)) from None
    model = dict(zip(model_path, paths)) if named else paths[0] if paths else None
    model_sha256 = dict(zip(model_path, shas)) if named and shas else shas[0] if shas else None
    units = plan_units(config, model, out, model_sha256, rl_paths)
    threads = _torch_threads()
    try:
        with contextlib.ExitStack() as stack, stage_progress(quiet=quiet) as progress:
            fn = run_batch
            if live is not None:
                from .live import LiveServer

                server = stack.enter_context(LiveServer(live, token=live_token))
                fn = functools.partial(run_batch, live=server)
                progress.console.print(f"live: Foxglove -> Open connection -> {server.url}")
            task = progress.add_task("evaluate", total=len(units), rate="")

            def advance(batch: tuple[Unit, ...], result) -> None:
                progress.update(task, advance=len(batch), rate=f"{batch[-1].task} {batch[-1].agent} {batch[-1].name}")

            items = batches(units, 1 if live is not None else config.batch)
            # The folder stays locked (run_stage) until the report is written.
            done = stack.enter_context(run_stage(fn, items, out_dir=out, stored=stored_batch, workers=config.workers, ray=config.ray,
                                                 on_result=advance))
            progress.update(task, completed=len(units))
            if done.failed:
                named = [(str(unit.result_path().relative_to(out)), failure.error) for batch, failure in done.failed for unit in batch]
                raise EvaluateError(failure_line(named, len(units), "units"))
            results = [r for batch_results in done.results for r in batch_results]
            evaluation = Evaluation(config, results + extra, model, model_sha256, rl_paths, learned_samples(config, checkpoints, rl_paths))
            return replace(evaluation, report=write_report(evaluation, out, extra=extra_report(evaluation) if extra_report else None))
    finally:
        if threads is not None:  # units in this process set torch to one thread: give the caller theirs back
            import torch

            torch.set_num_threads(threads)
