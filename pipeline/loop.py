"""Stage: the active sample/train loop (paper §3.1 and appendix "Active Trajectory Sampling").

    report = loop(LoopConfig(rounds=2, frames_per_round=2000), "runs/loop")

Round 0 collects ``seed_frames`` frames of random walks and trains the seed
model; each round k >= 1 collects ``frames_per_round`` frames of active walks
(``collect --policy active``) with round k-1's model, then trains a new model on
*every* frame collected so far. Each round's model is trained from scratch
(same TrainConfig and seed), not warm-started: the model of round k then
depends on its data alone, so rounds compare with each other and with a random
model trained on as many frames, and every round gets the full learning-rate
schedule instead of a cosine tail restarted on a model fitted to less data.

    DIR/loop.png               the rounds plotted (views/loop_plot.py)
    DIR/loop.json              config and one row per finished round (frames, walks, label
                               precision, hazard-walk fraction, validation IoU, wall time)
    DIR/round-K/logs/          the round's MCAP walk logs (collect's units)
    DIR/round-K/logs-so-far/   symlinks r<j>-<log> to the logs of rounds 0..K: what label reads
    DIR/round-K/dataset/       label of logs-so-far (shards of earlier rounds' logs are relabelled,
                               the same bytes: one dataset directory per round stays self-contained)
    DIR/round-K/model/         train's best.pt, last.pt, train.json
    DIR/round-K/round.json     the round's row and recipe: written last, the round's completion mark

Frame budget: the round's collect units (one map, ``walks_per_file`` walks) are
taken in a fixed order, the first block of every map, then the second block of
every map, and so on; the round is the shortest prefix of that order whose
frames reach the budget and that walks at least two maps (training holds out
whole maps for validation). Units run in blocks sized to the frames still missing
(:func:`block_size`) and any beyond the prefix are deleted, so the round's logs do
not depend on the worker count, the block sizes or where a run was killed. Walk seeds are ``seed + K`` (each round walks from new
starts). Resuming reuses collect's, label's and train's own resume: finished
logs and shards are skipped, training continues from ``last.pt``, and a
finished round (``round.json`` with this recipe) is skipped whole.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from l2m.datasets import topics as T
from l2m.datasets.files import TMP_SUFFIX, write_json_atomic
from l2m.datasets.manifest import sha256_file
from l2m.datasets.mcap.reader import open_stream
from l2m.datasets.shards import label_quality, read_counts, shard_name
from l2m.errors import L2MError, invalid
from l2m.sim.maps import parse_map_spec

from .collect import ACTIVE, CollectConfig, CollectUnit, collect_unit, finished_counts, plan_units
from .label import label
from .labels.backproject import LabelConfig
from .nav.active_walk import ActiveWalkConfig
from .progress import stage_progress
from .stage import check_unchanged, execution, failure_line, locks_output, mismatch_message, recipe_of, run_stage, selection
from .train import train
from .train_config import TrainConfig
from .views.loop_plot import write_loop_plot

LOOP_NAME, ROUND_NAME = "loop.json", "round.json"
BLOCK_ROUNDS = 32  # a collect block is at most this many units per worker


class LoopError(L2MError):
    """The loop cannot start or go on (a bad setting, another loop's directory, a stage that failed)."""


@dataclass(frozen=True)
class LoopConfig:
    """The sample/train loop. ``workers`` never changes the output; ``rounds`` may grow on a resume."""

    rounds: int = selection(4)  # active rounds after the seed round (the paper: 4); may grow on a resume
    frames_per_round: int = 20_000  # frames of active walks per round (the paper: 20k)
    seed_frames: int = 0  # frames of random walks of the seed round; 0 = frames_per_round
    maps: str = "train"  # map seeds every round walks on
    resolution: str = "96x72"  # camera image WxH [px]
    walks_per_file: int = 2  # walks per collect unit: the step in which a round approaches its frame budget
    seed: int = 0  # round K walks with collect seed ``seed + K``
    train: TrainConfig = field(default_factory=TrainConfig)  # every round's training (from scratch)
    active: ActiveWalkConfig = field(default_factory=ActiveWalkConfig)  # the active rounds' walks
    workers: int = execution(1)

    def __post_init__(self) -> None:
        problems = []
        for name in ("rounds", "seed_frames", "seed"):
            if getattr(self, name) < 0:
                problems.append(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("frames_per_round", "walks_per_file", "workers"):
            if getattr(self, name) < 1:
                problems.append(f"{name} must be >= 1, got {getattr(self, name)}")
        try:
            if len(parse_map_spec(self.maps)) < 2:
                problems.append(f"maps {self.maps!r}: training holds out whole maps for validation, so it needs at least 2")
        except (ValueError, L2MError) as exc:
            problems.append(str(exc))
        if not problems:  # the seed round's collect: resolution and sizes, checked before anything is written
            try:
                _collect_config(self, Path(), 0)
            except L2MError as exc:
                problems.append(str(exc))
        invalid("loop config", problems)

    def budget(self, round_index: int) -> int:
        """Frames to collect in round ``round_index`` (0 = the seed round) [frames]."""
        return (self.seed_frames or self.frames_per_round) if round_index == 0 else self.frames_per_round

    @property
    def recipe(self) -> dict:
        """What shapes every round's bytes: not ``rounds`` (a selection), not the execution fields."""
        return recipe_of(self, per_unit=True)


def round_dir(out: Path, k: int) -> Path:
    return out / f"round-{k}"


def checkpoint(out: Path, k: int) -> Path:
    """Round ``k``'s model, the one round k+1 samples with."""
    return round_dir(out, k) / "model" / "best.pt"


def _collect_config(config: LoopConfig, out: Path, k: int) -> CollectConfig:
    # Every walk logs at least one frame, so this many walks per map always reach the budget.
    n_maps = len(parse_map_spec(config.maps))
    cap = math.ceil(math.ceil(config.budget(k) / n_maps) / config.walks_per_file) * config.walks_per_file
    return CollectConfig(
        maps=config.maps,
        walks_per_map=cap,
        walks_per_file=config.walks_per_file,
        resolution=config.resolution,
        seed=config.seed + k,
        policy="random" if k == 0 else ACTIVE,
        model="" if k == 0 else str(checkpoint(out, k - 1)),
        active=config.active,
        workers=config.workers,
    )


def collect_budget(config: LoopConfig, out: Path, k: int, quiet: bool) -> list[tuple[CollectUnit, dict]]:
    """Collect round ``k`` up to its frame budget (the module docstring); returns the kept units and counts."""
    logs = round_dir(out, k) / "logs"
    units = sorted(plan_units(_collect_config(config, out, k), logs), key=lambda u: u.first_walk)  # stable: block, then map
    budget, frames, kept, i = config.budget(k), 0, [], 0

    def short() -> bool:  # of frames, or of maps to hold one out
        return frames < budget or len({u.map_seed for u, _ in kept}) < 2

    with stage_progress(quiet=quiet) as progress:
        task = progress.add_task(f"round {k}: collect frames", total=budget, rate="")
        while short():
            block = units[i : i + block_size(config.workers, budget - frames, frames / len(kept) if kept else 0.0)]
            i += len(block)
            with run_stage(collect_unit, block, out_dir=logs, stored=finished_counts, workers=config.workers) as done:
                if done.failed:
                    raise LoopError(failure_line([(u.path, f.error) for u, f in done.failed], len(block), "logs"))
            counts = {u.path: c for u, c in done.skipped + done.ran}
            for unit in block:
                if short():
                    kept.append((unit, counts[unit.path]))
                    frames += counts[unit.path]["frames"]
            progress.update(task, completed=min(frames, budget))
    names = {Path(u.path).name for u, _ in kept}
    for path in logs.iterdir():  # units past the prefix (a wider batch, a killed run) and leftover temp files
        if path.name not in names and (path.suffix == ".mcap" or path.name.endswith(TMP_SUFFIX)):
            path.unlink()
    return kept


def block_size(workers: int, missing: float, frames_per_unit: float) -> int:
    """How many units to run next: enough for the ``missing`` frames at the mean so far, in whole rounds of
    ``workers``, at most ``BLOCK_ROUNDS`` of them (the progress bar moves once a block). Each block starts a
    pool (~1 s), so running ``workers`` units at a time cost a 20k-frame round 9 minutes; the first block,
    with no mean yet, is one round."""
    if missing <= 0 or frames_per_unit <= 0:
        return workers
    return workers * min(BLOCK_ROUNDS, max(1, math.ceil(missing / frames_per_unit / workers)))


def walk_outcomes(log: Path) -> dict[str, int]:
    """Of one log's walks: how many, how many took damage (a hazard: lava, a monster), how many bumped."""
    walks: dict[str, set[str]] = {}  # walk id -> kinds of its events
    with open_stream(log) as stream:
        for topic, _, data in stream.messages():
            if topic == T.EVENTS:
                event = json.loads(data)
                walks.setdefault(event["walk_id"], set()).add(event["kind"])
    kinds = list(walks.values())
    return {"walks": len(kinds), "hazard_walks": sum("damage" in k for k in kinds), "bump_walks": sum("bump" in k for k in kinds)}


def link_logs(out: Path, k: int) -> Path:
    """``round-K/logs-so-far``: relative symlinks ``r<j>-<name>`` to every log of rounds 0..K (stale ones removed)."""
    union = round_dir(out, k) / "logs-so-far"
    union.mkdir(parents=True, exist_ok=True)
    wanted = {}
    for j in range(k + 1):
        for log in sorted((round_dir(out, j) / "logs").glob("*.mcap")):
            wanted[f"r{j}-{log.name}"] = Path("..", "..", f"round-{j}", "logs", log.name)
    for link in union.iterdir():
        if link.name not in wanted or not link.is_symlink() or Path(os.readlink(link)) != wanted[link.name]:
            link.unlink()
    for name, target in wanted.items():
        if not (union / name).is_symlink():
            (union / name).symlink_to(target)
    return union


def run_round(config: LoopConfig, out: Path, k: int, *, quiet: bool = False) -> dict:
    """Collect, label and train round ``k`` (or read it back if finished); returns its loop.json row."""
    rdir = round_dir(out, k)
    recipe = {"round": k, "loop": config.recipe}
    done = rdir / ROUND_NAME
    if done.is_file():
        stored = json.loads(done.read_text())
        if stored.get("recipe") == recipe:
            return stored["row"]
    start = time.perf_counter()
    import torch  # an active collect in this process sets torch to one thread (evaluate's model loader)

    threads = torch.get_num_threads()
    try:
        kept = collect_budget(config, out, k, quiet)
    finally:
        torch.set_num_threads(threads)
    outcomes = [walk_outcomes(Path(u.path)) for u, _ in kept]
    walks = sum(o["walks"] for o in outcomes)

    dataset = rdir / "dataset"
    labelled = label(LabelConfig(workers=config.workers), link_logs(out, k), dataset, quiet=quiet)
    if labelled["failed"]:
        raise LoopError(f"{dataset}: label failed on {labelled['failed'][0]['log']}: {labelled['failed'][0]['error']}")
    # This round's label quality, from its own shards' ground-truth counts.
    pixels = [0, 0, 0]
    truly = [0, 0, 0]
    for unit, _ in kept:
        counts = read_counts(dataset / shard_name(f"r{k}-{Path(unit.path).name}"))
        pixels = [a + b for a, b in zip(pixels, counts["label_pixels"])]
        truly = [a + b for a, b in zip(truly, counts["label_gt_navigable_pixels"])]
    quality = label_quality(pixels, truly)

    trained = train(dataclasses.replace(config.train, resume=True), dataset, rdir / "model", quiet=quiet)
    best = trained["best"]
    row = {
        "round": k,
        "policy": "random" if k == 0 else ACTIVE,
        "sampled_with": None if k == 0 else str(checkpoint(out, k - 1).relative_to(out)),
        "frames": sum(c["frames"] for _, c in kept),
        "walks": walks,
        "damage_events": sum(c.get("damage", 0) for _, c in kept),
        "hazard_walk_fraction": round(sum(o["hazard_walks"] for o in outcomes) / max(walks, 1), 4),
        "bump_walk_fraction": round(sum(o["bump_walks"] for o in outcomes) / max(walks, 1), 4),
        "label_precision_navigable": quality["precision_navigable"],
        "label_precision_non_navigable": quality["precision_non_navigable"],
        "label_fraction_non_navigable": round(pixels[2] / max(sum(pixels), 1), 6),
        "dataset_frames": labelled["frames"],
        "val_iou_gt": best["val_iou_gt"],
        "val_maps": trained["val_maps"],
        "best_epoch": trained["best_epoch"],
        "checkpoint": str(checkpoint(out, k).relative_to(out)),
        "checkpoint_sha256": sha256_file(checkpoint(out, k)),
        "seconds": round(time.perf_counter() - start, 1),  # of the run that finished the round
    }
    check_unchanged(done, _stored_round_recipe, recipe, overwrite=False)
    write_json_atomic(done, {"recipe": recipe, "row": row})
    return row


def _stored_round_recipe(path: Path) -> dict | None:
    """The recipe of a finished round's ``round.json``, None if unreadable."""
    try:
        return json.loads(path.read_text()).get("recipe")
    except (OSError, ValueError, AttributeError):
        return None


@locks_output("out_dir")
def loop(config: LoopConfig, out_dir: str | Path, *, quiet: bool = False) -> dict:
    """Run (or resume) the seed round and ``config.rounds`` active rounds; returns loop.json's content."""
    out = Path(out_dir)
    report_path = out / LOOP_NAME
    if report_path.is_file():
        message = mismatch_message(report_path, json.loads(report_path.read_text()).get("config"), config.recipe)
        if message is not None:
            raise LoopError(message.replace("use --overwrite or another --out", "use another --out"))
    out.mkdir(parents=True, exist_ok=True)
    report = {"stage": "loop", "config": config.recipe, "rounds": []}
    write_json_atomic(report_path, report)  # claims the directory for this configuration
    for k in range(config.rounds + 1):
        report["rounds"].append(run_round(config, out, k, quiet=quiet))
        report["seconds"] = round(sum(r["seconds"] for r in report["rounds"]), 1)
        write_json_atomic(report_path, report)
        write_loop_plot(report, out)
    return report


def round_table(report: dict) -> str:
    """loop.json's rounds as a Markdown table."""
    head = "| round | policy | frames | walks | hazard walks | label precision nav / non-nav | val IoU (gt) | seconds |"
    lines = [head, "|" + "---|" * 8]
    for r in report["rounds"]:
        prec = " / ".join("-" if v is None else f"{v:.3f}" for v in (r["label_precision_navigable"], r["label_precision_non_navigable"]))
        iou = "-" if r["val_iou_gt"] is None else f"{r['val_iou_gt']:.3f}"
        lines.append(f"| {r['round']} | {r['policy']} | {r['frames']} | {r['walks']} | {100 * r['hazard_walk_fraction']:.1f}% | {prec} | {iou} | {r['seconds']:.0f} |")
    return "\n".join(lines)
