"""Stage 1, collect: self-supervised walks in the sim, logged to Foxglove-ready MCAP (docs/design.md §4, §5, §12).

    report = collect(CollectConfig(maps="0-3", walks_per_map=8), "runs/collect")

Work unit = one map and a block of ``walks_per_file`` walks = one MCAP file,
``m{map:04d}-w{first:04d}-{last:04d}.mcap``, written under a temporary name and
renamed when complete. A re-run skips the finished files and redoes the rest.
Every walk's randomness derives from (seed, map, walk index) and Env.reset
forgets the previous episode, so a resumed run, or one with more workers, writes
the same bytes. ``DIR/collect.json`` is the stage report.

``policy="active"`` walks along the minimum-entropy-cost path of a seed model's
prediction (``nav/active_walk.py``, paper §3.1); its recipe holds the model's
sha256, so resuming a collect with another model is refused, and its logs carry
``/walk/costmap`` and ``/walk/plan`` besides the topics every walk log has.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from l2m.datasets.errors import DatasetError
from l2m.datasets.files import write_json_atomic
from l2m.datasets.manifest import sha256_file
from l2m.datasets.mcap.reader import read_metadata
from l2m.datasets.replay_log import PlanLogWriter
from l2m.errors import L2MError, invalid
from l2m.datasets.walk_log import COUNTS_NAME, METADATA_NAME, WalkEvent, WalkLogWriter, step_events
from l2m.sim.camera import PinholeCamera
from l2m.sim.env import Env
from l2m.sim.mapgen import generate_map
from l2m.sim.maps import parse_map_spec
from l2m.sim.types import EnvConfig, Feedback
from l2m.sim.world import WorldMap

from .executor import UnitFailure, ray_address_problem
from .nav.active_walk import ActiveEntropyWalk, ActiveWalkConfig
from .nav.walk_policy import POLICIES, WalkConfig, make_policy
from .progress import stage_progress
from .stage import execution, failure_line, is_done, recipe_of, run_stage, unit_output

REPORT_NAME = "collect.json"
START_TRIES = 20  # random starts tried per walk before logging it as stuck where it stands
ACTIVE = "active"  # the policy that needs a model (nav/active_walk.py); the others are walk_policy.POLICIES
WALK_POLICIES = (*POLICIES, ACTIVE)
MAX_WALKS = 10_000_000  # walks of one collect (maps x walks_per_map): the work units are listed up front


class CollectError(L2MError):
    """The output directory holds logs that this configuration would not write."""


@dataclass(frozen=True)
class CollectConfig:
    """What to collect. What shapes a log's bytes is recorded in its metadata (:attr:`CollectUnit.recipe`)."""

    maps: str = "train"  # map seeds: "train" (0-59), "test" (1000-1014), "A-B" or "A,B,C"
    walks_per_map: int = 20  # walks on each map (a walk is ~19 frames at the default WalkConfig)
    walks_per_file: int = 20  # walks per work unit, i.e. per MCAP file
    resolution: str = "96x72"  # camera image WxH [px]
    seed: int = 0  # base seed: starts, goals and sensor noise derive from (seed, map, walk)
    policy: str = "random"  # walk policy, one of WALK_POLICIES
    model: str = ""  # seed model checkpoint, for policy active only (its sha256 is in the recipe)
    walk: WalkConfig = field(default_factory=WalkConfig)
    active: ActiveWalkConfig = field(default_factory=ActiveWalkConfig)  # policy "active" only
    flush_every: int = 8  # frames per MCAP chunk: a killed collect loses at most these of a file
    workers: int = execution(1)
    ray: str = execution("")
    overwrite: bool = execution(False)

    def __post_init__(self) -> None:
        problems = []
        try:
            parse_map_spec(self.maps)
        except ValueError as exc:
            problems.append(str(exc))
        try:
            self.env_config
        except ValueError as exc:
            problems.append(str(exc))
        if self.walks_per_map < 1 or self.walks_per_file < 1:
            problems.append(f"walks_per_map and walks_per_file must be >= 1, got {self.walks_per_map}, {self.walks_per_file}")
        elif not problems and len(self.map_seeds) * self.walks_per_map > MAX_WALKS:
            problems.append(f"{len(self.map_seeds)} maps x {self.walks_per_map} walks is more than {MAX_WALKS:,} walks")
        if self.seed < 0:
            problems.append(f"seed must be >= 0, got {self.seed}")
        if self.policy not in WALK_POLICIES:
            problems.append(f"unknown policy {self.policy!r}: expected one of {', '.join(WALK_POLICIES)}")
        elif (self.policy == ACTIVE) != bool(self.model):
            problems.append(f"policy {self.policy!r} " + ("takes no model" if self.model else "needs a model checkpoint (--model)"))
        if self.flush_every < 1 or self.workers < 1:
            problems.append(f"flush_every and workers must be >= 1, got {self.flush_every}, {self.workers}")
        if ray_address_problem(self.ray):
            problems.append(ray_address_problem(self.ray))
        invalid("collect config", problems)

    @property
    def map_seeds(self) -> list[int]:
        return parse_map_spec(self.maps)

    @property
    def env_config(self) -> EnvConfig:
        camera = PinholeCamera.from_resolution(self.resolution)
        return EnvConfig(width=camera.width, height=camera.height)


@dataclass(frozen=True)
class CollectUnit:
    """One work unit: a map and a block of walks, written to ``path``. Plain and picklable."""

    config: CollectConfig
    map_seed: int
    first_walk: int
    num_walks: int
    path: str
    model_sha256: str = ""  # of config.model, for policy "active"

    @property
    def recipe(self) -> dict:
        """Everything that determines this file's bytes; stored as the log's ``config`` metadata.

        A unit's own recipe, not the whole config: the map is the file's ``map_seed``
        metadata, and ``maps`` or ``walks_per_map`` only choose which files exist.
        """
        cfg = self.config
        return {
            "stage": "collect",
            "seed": cfg.seed,
            "policy": cfg.policy,
            "walk": dataclasses.asdict(cfg.walk),
            "env": dataclasses.asdict(cfg.env_config),
            "flush_every": cfg.flush_every,
            "walks": [self.first_walk, self.first_walk + self.num_walks - 1],
        } | ({"model_sha256": self.model_sha256, "active": recipe_of(cfg.active)} if cfg.policy == ACTIVE else {})


def plan_units(config: CollectConfig, out_dir: str | Path) -> list[CollectUnit]:
    """The work units of ``config``, in map then walk order."""
    out_dir = Path(out_dir)
    model_sha256 = ""
    if config.model:
        if not Path(config.model).is_file():
            raise CollectError(f"{config.model}: no such model checkpoint")
        from l2m.models.inference import ModelError, read_checkpoint  # torch, for active walks only

        try:
            read_checkpoint(config.model)
        except ModelError as exc:
            raise CollectError(str(exc)) from None
        model_sha256 = sha256_file(config.model)
    units = []
    for map_seed in config.map_seeds:
        for first in range(0, config.walks_per_map, config.walks_per_file):
            n = min(config.walks_per_file, config.walks_per_map - first)
            name = f"m{map_seed:04d}-w{first:04d}-{first + n - 1:04d}.mcap"
            units.append(CollectUnit(config, map_seed, first, n, str(out_dir / name), model_sha256))
    return units


_LOG_NAME = re.compile(r"m(\d{4,})-w(\d{4,})-(\d{4,})\.mcap")


def _overlapping_logs(units: list[CollectUnit], out_dir: Path) -> list[str]:
    """Logs in ``out_dir`` that this plan would not write but that hold some of its walks
    (the same map, another grouping of walks into files)."""
    planned = {Path(u.path).name for u in units}
    ranges: dict[int, list[tuple[int, int]]] = {}
    for u in units:
        ranges.setdefault(u.map_seed, []).append((u.first_walk, u.first_walk + u.num_walks - 1))
    overlapping = []
    for path in sorted(out_dir.glob("*.mcap")):
        match = _LOG_NAME.fullmatch(path.name)
        if match is None or path.name in planned:
            continue
        map_seed, first, last = (int(g) for g in match.groups())
        if any(first <= b and a <= last for a, b in ranges.get(map_seed, ())):
            overlapping.append(path.name)
    return overlapping


def walk_seeds(seed: int, map_seed: int, walk_index: int) -> tuple[int, int]:
    """(env seed, policy seed) of one walk: independent of how walks are grouped into files."""
    env_seed, policy_seed = np.random.SeedSequence([seed, map_seed, walk_index]).generate_state(2)
    return int(env_seed), int(policy_seed)


def _policy(config: CollectConfig, camera: PinholeCamera, rng: np.random.Generator):
    if config.policy != ACTIVE:
        return make_policy(config.policy, camera, config.walk, rng)
    from .evaluation.predictor import model_affordance  # torch, loaded once per process with one thread

    return ActiveEntropyWalk(camera, config.walk, config.active, rng, model_affordance(config.model))


def _run_walk(env: Env, log: WalkLogWriter, config: CollectConfig, map_seed: int, walk_index: int) -> None:
    env_seed, policy_seed = walk_seeds(config.seed, map_seed, walk_index)
    policy = _policy(config, env.camera, np.random.default_rng(policy_seed))
    # A start facing a wall sees no floor to walk to: draw another start (env's own rng, so still seeded).
    for attempt in range(START_TRIES):
        obs, info = env.reset(seed=env_seed if attempt == 0 else None, options={"random_start": True})
        goal = policy.reset(obs)
        if goal is not None:
            break
    log.begin_walk(walk_index, goal)
    if isinstance(policy, ActiveEntropyWalk) and goal is not None:
        grid = policy.map.grid
        known = policy.map.known | policy.map.hazard_known
        log.write_plan(policy.cost_map, known, grid.origin, grid.cell_size, 1.0 + config.active.entropy_weight, policy.path)
    feedback = Feedback(damage=0.0, bump=False, health=env.config.health)
    step = 0
    while True:
        action, end = policy.act(obs, feedback) if goal is not None else (None, "stuck")
        events = step_events(step, feedback) + ([WalkEvent(step, end)] if end else [])
        log.write_frame(step, obs, feedback, info, action, events)
        if action is None:
            return
        obs, feedback, info = env.step(action)
        step += 1


@functools.lru_cache(maxsize=2)
def _map(seed: int) -> WorldMap:
    """A process's recent maps: consecutive units of one map generate it once (a WorldMap is immutable data)."""
    return generate_map(seed)


def collect_unit(unit: CollectUnit) -> dict[str, int]:
    """Collect one unit's walks into its MCAP file; returns the file's counts (walks, frames, events)."""
    cfg = unit.config
    world = _map(unit.map_seed)
    # A fresh Env per unit: physics state left over from another unit would change this file's bytes.
    env = Env(world, cfg.env_config)
    writer = PlanLogWriter if cfg.policy == ACTIVE else WalkLogWriter
    with unit_output(unit.path, stored_recipe, unit.recipe, overwrite=cfg.overwrite) as tmp:
        with writer(tmp, camera=env.camera, map_seed=unit.map_seed, config=unit.recipe, world=world, flush_every=cfg.flush_every) as log:
            for walk_index in range(unit.first_walk, unit.first_walk + unit.num_walks):
                _run_walk(env, log, cfg, unit.map_seed, walk_index)
    return dict(log.counts)


def _finished_log(path: Path) -> tuple[dict | None, dict[str, str]] | None:
    """(recipe, counts) of a complete log at ``path``; None if there is none or it is damaged (collected again)."""
    if not path.is_file():
        return None
    try:
        meta = read_metadata(path)
    except DatasetError:
        return None
    info, counts = meta.get(METADATA_NAME), meta.get(COUNTS_NAME)
    if info is None or counts is None:
        return None
    return json.loads(info.get("config", "null")), counts


def stored_recipe(path: Path) -> dict | None:
    """The recipe a complete log at ``path`` was collected with, None if there is none."""
    found = _finished_log(path)
    return None if found is None else found[0]


def finished_counts(unit: CollectUnit) -> dict[str, int] | None:
    """The counts of a unit already on disk, None if it must be (re)collected."""
    found = _finished_log(Path(unit.path))
    if found is None or not is_done(unit.path, found[0], unit.recipe, overwrite=unit.config.overwrite):
        return None
    return {k: int(v) for k, v in found[1].items()}


def collect(config: CollectConfig, out_dir: str | Path, *, quiet: bool = False) -> dict:
    """Run the collect stage into ``out_dir``; returns the report also written to ``out_dir/collect.json``.

    Finished files are skipped, so calling it again resumes an interrupted run.
    Units that fail every attempt are listed under ``failed`` in the report and
    named in a :class:`CollectError` raised once the others are written; a re-run
    collects only them.
    """
    out_dir = Path(out_dir)
    units = plan_units(config, out_dir)
    totals: dict[str, int] = {}
    frames_now = 0

    def count(counts: dict[str, int]) -> None:
        for k, v in counts.items():
            totals[k] = totals.get(k, 0) + v

    start = time.perf_counter()
    with stage_progress(quiet=quiet) as progress:
        # walks already on disk start the bar without counting towards the speed, hence the ETA
        task = progress.add_task("collect walks", total=config.walks_per_map * len(config.map_seeds), rate="")

        def show(unit: CollectUnit, counts: dict[str, int] | UnitFailure) -> None:
            nonlocal frames_now
            if isinstance(counts, UnitFailure):
                if not quiet:  # as it happens; the CollectError at the end names them all
                    progress.console.print(f"error: {unit.path}: {counts.error}", markup=False, highlight=False, soft_wrap=True)
                return
            count(counts)
            frames_now += counts["frames"]
            rate = frames_now / max(time.perf_counter() - start, 1e-9)
            progress.update(task, advance=counts["walks"], rate=f"{rate:,.0f} frames/s")

        def resume(skipped: list[tuple[CollectUnit, dict[str, int]]]) -> None:  # the folder is locked, nothing run yet
            overlapping = _overlapping_logs(units, out_dir)
            if overlapping:
                # label reads every log of a directory: these walks would be in the dataset twice
                raise CollectError(
                    f"{out_dir / overlapping[0]}: holds walks of this run grouped into other files "
                    f"({len(overlapping)} such logs; another --walks-per-file?); use a new output directory or delete them"
                )
            for _, counts in skipped:
                count(counts)
            progress.update(task, completed=totals.get("walks", 0))

        with run_stage(collect_unit, units, out_dir=out_dir, stored=finished_counts, workers=config.workers, ray=config.ray,
                       on_start=resume, on_result=show) as done:
            seconds = time.perf_counter() - start
            report = {
                "stage": "collect",
                "out_dir": str(out_dir),
                "config": recipe_of(config),
                "walks": totals.get("walks", 0),
                "frames": totals.get("frames", 0),
                "damage_events": totals.get("damage", 0),
                "bumps": totals.get("bump", 0),
                "walk_ends": {k: totals.get(k, 0) for k in ("reached", "timeout", "stuck")},
                "files": sorted(Path(u.path).name for u in units),
                "files_written": len(done.ran),
                "failed": sorted(({"file": Path(u.path).name, "error": f.error, "attempts": f.attempts} for u, f in done.failed),
                                 key=lambda f: f["file"]),
                "files_skipped": len(done.skipped),
                "seconds": round(seconds, 3),
                "frames_per_s": round(frames_now / seconds, 1) if frames_now and seconds > 0 else 0.0,
            }
            write_json_atomic(out_dir / REPORT_NAME, report)
    if done.failed:
        raise CollectError(failure_line([(str(out_dir / f["file"]), f["error"]) for f in report["failed"]], len(units), "files"))
    return report
