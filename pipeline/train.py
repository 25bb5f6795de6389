"""The ``train`` stage: Parquet shards -> navigability checkpoint, resumable bit for bit.

Reads top to bottom (the config is in ``train_config.py``, which needs no torch):
data (split by map) -> model -> optimizer and schedule -> loop -> validation ->
checkpoint. After every epoch:

- ``OUT/last.pt``: model, optimizer, scheduler, epoch, RNG states, data order,
  the weights' moving average (EMA), config, architecture, input size,
  normalisation statistics, epoch history;
- ``OUT/best.pt``: the weights the ``best`` rule keeps (``TrainConfig.best``:
  the last epoch's EMA, by default, the last epoch's weights, or the epoch with
  the lowest of a validation loss); it says which weights it holds in
  ``best_weights`` (``raw`` or ``ema``), and so does the returned report;
- ``OUT/train.json``: one JSON line per epoch (rewritten atomically from the
  history kept in ``last.pt``, so a kill never leaves a line twice or a gap).
  Its timings (``samples_per_s``, ``seconds``) are kept out of the checkpoints,
  whose bytes then depend on nothing but the inputs;
- ``OUT/curve.png`` and ``OUT/tb/``: the history as a picture and as
  TensorBoard scalars (``train_log.py``).

The checkpoints hold the run's recipe (:func:`run_recipe`: the config without
its execution fields, and the dataset manifest's sha256); ``resume`` refuses a
run whose recipe differs, naming the first differing field.

Determinism: the weights come from ``torch.manual_seed(seed)``; the order of
frames from ``ShardDataset(seed)`` shuffled per epoch; the flips from one
generator whose state is checkpointed. ``resume`` restores the epoch and all
RNG states, so a run killed at any moment and resumed ends with the same
weights as one that never stopped (same machine, same thread count).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import torch
from l2m.datasets.files import atomic_path
from l2m.datasets.manifest import MANIFEST_NAME, sha256_file
from l2m.datasets.shards import open_dataset, split_maps
from l2m.datasets.torch_data import ShardDataset
from l2m.models import (
    CHECKPOINT_FORMAT,
    IN_CHANNELS,
    ModelError,
    RGBDNet,
    SegmentationCounts,
    autocast,
    build_model,
    count_parameters,
    masked_bce_terms,
    model_from_checkpoint,
    read_checkpoint,
    resolve_device,
    resolve_dtype,
)
from torch.nn.parallel import DistributedDataParallel
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn
from torch.utils.data import DataLoader

from .progress import stage_progress
from .stage import RecipeMismatch, is_done, output_lock, recipe_of
from .train_config import BEST_RULES, TrainConfig, TrainError
from .train_ddp import Ranks, launch, leave_group, join_group, ranks_from_environment
from .train_log import CURVE, EpochScalars, write_curve_plot

LAST, BEST, LOG = "last.pt", "best.pt", "train.json"
LOCK_HELD_BY_LAUNCHER = "L2M_TRAIN_OUT_LOCKED"  # set by launch() for its ranks: the parent holds OUT's lock


def batched(frames: Iterable[dict[str, torch.Tensor]], batch_size: int) -> Iterator[dict[str, torch.Tensor]]:
    """Stack single frames into batches here, so the batches do not depend on the worker count."""
    chunk: list[dict[str, torch.Tensor]] = []
    for frame in frames:
        chunk.append(frame)
        if len(chunk) == batch_size:
            yield {k: torch.stack([f[k] for f in chunk]) for k in chunk[0]}
            chunk = []
    if chunk:
        yield {k: torch.stack([f[k] for f in chunk]) for k in chunk[0]}


def to_device(batch: dict[str, torch.Tensor], device: str) -> dict[str, torch.Tensor]:
    """A batch on ``device``; for CUDA through pinned memory, so the copy runs beside the GPU's work (``non_blocking``)."""
    if device == "cpu":
        return batch
    return {k: v.pin_memory().to(device, non_blocking=True) for k, v in batch.items()}


def frame_loader(dataset: ShardDataset, workers: int) -> DataLoader:
    """Frames one by one from ``workers`` decoding processes, or this one at ``workers=1``
    (re-created per epoch, so ``set_epoch`` reaches them)."""
    processes = workers if workers > 1 else 0
    return DataLoader(dataset, batch_size=None, num_workers=processes, prefetch_factor=64 if processes else None)


def input_statistics(dataset: ShardDataset, workers: int) -> tuple[int, torch.Tensor, torch.Tensor]:
    """One pass over the training frames: their number and per-channel mean and std of the input."""
    count, total, total_sq = 0, torch.zeros(IN_CHANNELS, dtype=torch.float64), torch.zeros(IN_CHANNELS, dtype=torch.float64)
    pixels = 0
    for batch in batched(frame_loader(dataset, workers), 256):
        x = batch["rgbd"].double()  # (B, 4, H, W)
        count += x.shape[0]
        pixels += x.shape[0] * x.shape[2] * x.shape[3]
        total += x.sum(dim=(0, 2, 3))
        total_sq += (x * x).sum(dim=(0, 2, 3))
    if count == 0:
        return 0, total.float(), torch.ones(IN_CHANNELS)
    mean = total / pixels
    std = (total_sq / pixels - mean * mean).clamp_min(0).sqrt().clamp_min(1e-3)
    return count, mean.float(), std.float()


def lr_factor(step: int, total_steps: int, warmup_fraction: float) -> float:
    """Linear warm-up over the first ``warmup_fraction`` of steps, then cosine decay to 1% of the peak."""
    warmup = max(1, round(warmup_fraction * total_steps))
    if step < warmup:
        return (step + 1) / warmup
    progress = min(1.0, (step - warmup) / max(1, total_steps - warmup))
    return 0.01 + 0.99 * 0.5 * (1.0 + math.cos(math.pi * progress))


def flip_batch(batch: dict[str, torch.Tensor], generator: torch.Generator) -> dict[str, torch.Tensor]:
    """Mirror each frame left-right with probability 1/2 (image, labels, weights and ground truth together)."""
    n = batch["rgbd"].shape[0]
    flip = torch.rand(n, generator=generator) < 0.5  # (N,)
    out = {}
    for key, value in batch.items():
        mask = flip.view((n,) + (1,) * (value.dim() - 1))
        out[key] = torch.where(mask, value.flip(-1), value)
    return out


def train_epoch(
    model: RGBDNet,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    batches: Iterable[dict[str, torch.Tensor]],
    flips: torch.Generator | None,
    dtype: str,
    on_step: Callable[[int, float], None],
    device: str = "cpu",
    ema: AveragedModel | None = None,
) -> tuple[int, float | None]:
    """One epoch of optimiser steps; returns (frames seen, weighted mean training loss).

    flips: the generator of the random mirroring (None: no augmentation; it
    runs on the CPU, so the flips are the same on every device);
    on_step(frames seen so far, batch loss) is called after every step;
    ema: the exponential moving average of the weights, updated after every step.
    """
    seen, loss_sum, weight_sum = 0, 0.0, 0.0
    for batch in batches:
        if flips is not None:
            batch = flip_batch(batch, flips)
        batch = to_device(batch, device)
        batch_loss_sum, batch_weight_sum = train_step(model, optimizer, batch, dtype, device)
        scheduler.step()
        if ema is not None:
            ema.update_parameters(model)
        seen += batch["rgbd"].shape[0]
        loss_sum += float(batch_loss_sum)
        weight_sum += float(batch_weight_sum)
        on_step(seen, float(batch_loss_sum) / max(float(batch_weight_sum), torch.finfo(torch.float32).tiny))
    return seen, (loss_sum / weight_sum if weight_sum > 0 else None)


def train_step(model: RGBDNet, optimizer: torch.optim.Optimizer, batch: dict[str, torch.Tensor], dtype: str, device: str = "cpu") -> tuple[torch.Tensor, torch.Tensor]:
    """One optimiser step on a batch already on ``device`` (``benchmarks/bench_train.py`` times this call);
    returns the batch's (sum of weight * BCE, sum of weights), detached."""
    x = batch["rgbd"].contiguous(memory_format=torch.channels_last)  # (N, 4, H, W)
    with autocast(dtype, device):
        logits = model(x)  # (N, 1, H, W)
    batch_loss_sum, batch_weight_sum = masked_bce_terms(logits, batch["label"], batch["weight"])
    loss = batch_loss_sum / batch_weight_sum.clamp_min(torch.finfo(torch.float32).tiny)  # = masked_bce
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()
    return batch_loss_sum.detach(), batch_weight_sum.detach()


def validate_model(model: RGBDNet, dataset: ShardDataset, config: TrainConfig, dtype: str, device: str = "cpu") -> dict[str, Any]:
    """Loss, masked accuracy and IoU on labels, IoU / precision / recall against ground truth."""
    return segmentation_counts(model, dataset, config, dtype, device).summary()


def segmentation_counts(model: RGBDNet, dataset: ShardDataset, config: TrainConfig, dtype: str, device: str = "cpu") -> SegmentationCounts:
    """The counts behind :func:`validate_model`'s metrics, over every frame of ``dataset``."""
    counts = SegmentationCounts()
    model.eval()
    with torch.inference_mode(), autocast(dtype, device):
        for batch in batched(frame_loader(dataset, config.workers), config.batch_size):
            batch = to_device(batch, device)
            logits = model(batch["rgbd"].contiguous(memory_format=torch.channels_last))
            counts.update(logits, batch["label"], batch["weight"], batch["gt"])
    model.train()
    return counts


def best_score(record: dict[str, Any], rule: str) -> float:
    """What ``rule`` minimises over the epochs' history records (inf where the field is undefined)."""
    field = BEST_RULES[rule][0]
    if field is None:
        return 0.0
    return math.inf if record[field] is None else float(record[field])


def summed_over_ranks(per_rank: list[tuple[int, float | None]]) -> tuple[int, float | None]:
    """(frames, mean training loss) of an epoch over every rank's (frames, mean loss), weighted by frames."""
    seen = sum(n for n, _ in per_rank)
    losses = [(n, loss) for n, loss in per_rank if loss is not None]
    return seen, (sum(n * loss for n, loss in losses) / sum(n for n, _ in losses) if losses else None)


def weight_average(model: RGBDNet, decay: float) -> AveragedModel:
    """The exponential moving average of ``model``'s weights and batch-norm statistics
    (``decay`` per optimiser step; its horizon is ``1 / (1 - decay)`` steps)."""
    return AveragedModel(model, multi_avg_fn=get_ema_multi_avg_fn(decay), use_buffers=True)


def run_recipe(config: TrainConfig, dataset_sha256: str) -> dict[str, Any]:
    """What a run's weights are made from: the dataset (its manifest's sha256, which lists every shard's) and the config."""
    return {"dataset_sha256": dataset_sha256, **recipe_of(config)}


def check_resumable(ckpt: dict[str, Any], path: Path, config: TrainConfig, input_size: list[int], maps: dict[str, list[int]], dataset_sha256: str) -> None:
    """Refuse, in one line, a checkpoint that this run cannot continue."""
    if ckpt["arch"] != config.arch:
        raise TrainError(f"{path} holds a {ckpt['arch']} model, this run asks for {config.arch}: pass --arch {ckpt['arch']} or choose another --out")
    if list(ckpt["input_size"]) != input_size:
        trained, asked = "x".join(map(str, ckpt["input_size"])), "x".join(map(str, input_size))
        raise TrainError(f"{path} was trained at {trained} px, this dataset is {asked} px: choose another --out")
    if ckpt["maps"] != maps:
        raise TrainError(f"{path} was trained on other maps ({ckpt['maps']}): resume it on the same dataset or choose another --out")
    is_done(path, {"dataset_sha256": ckpt.get("dataset_sha256"), **ckpt["config"]}, run_recipe(config, dataset_sha256), overwrite=False)


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """Write ``payload`` to ``path`` atomically; a full or read-only disk is a one-line ``WriteError`` naming ``path``."""
    # Serialised in memory, then written as plain bytes: a failed write is then an OSError (ENOSPC), where
    # torch's zip writer reports a short write as a RuntimeError ("unexpected pos").
    buffer = io.BytesIO()
    torch.save(_interned(payload), buffer)
    with atomic_path(path) as tmp:
        tmp.write_bytes(buffer.getbuffer())


def _interned(obj: Any) -> Any:
    """``obj`` with every string interned and every tensor on the CPU. Pickle writes a repeated
    object as a back-reference, keyed by identity: without this, equal strings loaded from a
    checkpoint on resume and built fresh by an uninterrupted run would give the same content in
    different bytes. CPU tensors: a checkpoint trained on CUDA loads anywhere (``.cpu()`` of a
    CPU tensor is the tensor itself, so CPU checkpoints keep their bytes)."""
    if isinstance(obj, torch.Tensor):
        return obj.cpu()
    if isinstance(obj, str):
        return sys.intern(obj)
    if isinstance(obj, dict):
        return {_interned(k): _interned(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return type(obj)(_interned(v) for v in obj)
    return obj


_TIMING_KEYS = ("samples_per_s", "seconds")  # in train.json only: checkpoints keep deterministic bytes


def _without_timings(record: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in record.items() if k not in _TIMING_KEYS}


def _logged_timings(path: Path) -> dict[int, dict[str, Any]]:
    """Epoch -> the timing fields of an existing ``train.json`` (empty if there is none)."""
    if not path.is_file():
        return {}
    records = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return {r["epoch"]: {k: r[k] for k in _TIMING_KEYS if k in r} for r in records}


def write_log(path: Path, history: list[dict[str, Any]]) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text("".join(json.dumps(record, sort_keys=True) + "\n" for record in history))


def train(config: TrainConfig, dataset_dir: str | Path, out_dir: str | Path, *, quiet: bool = False) -> dict[str, Any]:
    """Train a navigability model on ``dataset_dir``'s shards; checkpoints and log under ``out_dir``.

    Returns a small report: architecture, dtype, parameters, maps, frames,
    epochs done, best epoch and validation metrics. Raises ``TrainError`` (or
    ``DatasetError`` for a bad dataset, ``RecipeMismatch`` for a resume with
    another recipe) with a one-line message. ``config.nproc > 1`` launches that
    many data-parallel ranks here; a process that torchrun started is one rank
    of its group (``l2m.pipeline.train_ddp``).
    """
    if config.nproc > 1 and "WORLD_SIZE" not in os.environ:
        with output_lock(out_dir):  # held here for the ranks, which inherit LOCK_HELD_BY_LAUNCHER
            os.environ[LOCK_HELD_BY_LAUNCHER] = "1"
            try:
                return launch(train, config, Path(dataset_dir), Path(out_dir), quiet)
            finally:
                del os.environ[LOCK_HELD_BY_LAUNCHER]
    ranks = ranks_from_environment()
    # One writer per folder: a single process locks it; of the ranks only rank 0 writes, and it locks the
    # folder itself when an outside launcher (torchrun) started it, since then no parent holds the lock.
    locks = ranks.rank == 0 and LOCK_HELD_BY_LAUNCHER not in os.environ
    with output_lock(out_dir) if locks else contextlib.nullcontext():
        return _train_here(config, Path(dataset_dir), Path(out_dir), quiet, ranks)


def _train_here(config: TrainConfig, dataset_dir: Path, out_dir: Path, quiet: bool, ranks: Ranks) -> dict[str, Any]:
    threads = torch.get_num_threads()
    if config.threads:
        torch.set_num_threads(config.threads)
    try:
        return _train(config, Path(dataset_dir), Path(out_dir), quiet, ranks)
    finally:
        torch.set_num_threads(threads)
        leave_group(ranks)


def _train(config: TrainConfig, dataset_dir: Path, out: Path, quiet: bool, ranks: Ranks) -> dict[str, Any]:
    started = time.perf_counter()
    last_path, best_path, log_path = out / LAST, out / BEST, out / LOG
    if config.batch_size % ranks.world:
        raise TrainError(f"batch size {config.batch_size} does not split over {ranks.world} ranks: choose a multiple of {ranks.world}")

    # Data: split by map, never by frame.
    info = open_dataset(dataset_dir)
    dataset_sha256 = sha256_file(dataset_dir / MANIFEST_NAME)
    train_maps, val_maps = (sorted(int(m) for m in part) for part in split_maps(info.map_seeds, config.val_fraction))
    if not train_maps or not val_maps:
        raise TrainError(f"{dataset_dir}: {len(info.map_seeds)} map(s); validation holds out whole maps, so training needs at least 2")
    maps = {"train": train_maps, "val": val_maps}
    input_size = [int(info.width), int(info.height)]
    train_set = ShardDataset(dataset_dir, maps=train_maps, shuffle=True, seed=config.seed, rank=ranks.rank, world_size=ranks.world)
    val_set = ShardDataset(dataset_dir, maps=val_maps, shuffle=False, seed=config.seed)

    ckpt = None
    if last_path.exists():
        if not (config.resume or config.overwrite):
            raise TrainError(f"{last_path} exists: pass --resume to continue that run, or choose another --out")
        try:
            ckpt = read_checkpoint(last_path)
            check_resumable(ckpt, last_path, config, input_size, maps, dataset_sha256)
        except (ModelError, TrainError, RecipeMismatch) as exc:
            if not config.overwrite:
                if isinstance(exc, ModelError):
                    raise TrainError(str(exc)) from None
                raise
            ckpt = None  # overwrite: a run of another recipe, or an unreadable checkpoint, starts again
    try:
        device = resolve_device(config.device)
    except ModelError as exc:
        raise TrainError(str(exc)) from None
    dtype = resolve_dtype(config.dtype, device)
    join_group(ranks, device)

    # Model: weights from the seed, or from the checkpoint.
    torch.manual_seed(config.seed)
    if ckpt is None:
        train_frames, mean, std = input_statistics(ShardDataset(dataset_dir, maps=train_maps, shuffle=False, seed=config.seed), config.workers)
        if train_frames == 0:
            raise TrainError(f"{dataset_dir}: the training maps {train_maps} hold no frames")
        model = build_model(config.arch, mean=mean, std=std)
    else:
        train_frames = int(ckpt["train_frames"])
        model = model_from_checkpoint(ckpt).train()
    model = model.to(device, memory_format=torch.channels_last)

    # Optimiser and a per-step schedule over the whole run.
    steps_per_epoch = math.ceil(train_frames / config.batch_size)
    total_steps = steps_per_epoch * config.epochs
    # A horizon in steps scaled to the run: a short run's average would otherwise still hold its initial weights.
    ema = weight_average(model, 1.0 - 1.0 / max(1.0, config.ema_horizon * total_steps))
    net = model if ranks.world == 1 else DistributedDataParallel(model)  # DDP: broadcasts rank 0's weights, averages gradients
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: lr_factor(step, total_steps, config.warmup_fraction))
    flips = torch.Generator().manual_seed(config.seed + ranks.rank)
    history: list[dict[str, Any]] = []
    best_so_far = math.inf
    best_weights = BEST_RULES[config.best][1]  # "raw" or "ema": what best.pt holds
    start_epoch = 0
    if ckpt is not None:
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        torch.set_rng_state(ckpt["rng"]["torch"])
        flip_states = ckpt["rng"].get("flips_by_rank", [ckpt["rng"]["flips"]])
        if ranks.rank < len(flip_states):  # a rank added on resume keeps its fresh generator
            flips.set_state(flip_states[ranks.rank])
        ema.load_state_dict(ckpt["ema"])
        timings = _logged_timings(log_path)
        history = [record | timings.get(record["epoch"], {}) for record in ckpt["history"]]
        best_so_far = float(ckpt["best_score"])
        start_epoch = int(ckpt["data_order"]["next_epoch"])
        if ranks.writes:
            write_log(log_path, history)
            if start_epoch >= config.epochs:  # a kill after the last epoch's last.pt, before its plot, left the one before
                write_curve_plot(history, config.arch, out / CURVE)

    core = {
        "format": CHECKPOINT_FORMAT,
        "arch": config.arch,
        "input_size": input_size,
        "normalisation": {"mean": model.input_mean.flatten().tolist(), "std": model.input_std.flatten().tolist()},
        "config": recipe_of(config),
        "maps": maps,
        "dataset_sha256": dataset_sha256,
        "train_frames": train_frames,
        "dtype": dtype,
        "torch_version": str(torch.__version__),
    }

    scalars = EpochScalars(out if ranks.writes else None, start_epoch)
    if history and start_epoch < config.epochs:  # a finished run resumed writes nothing (no new event file)
        scalars.add(history[-1])  # again: a kill may have come between the checkpoint and its scalars
    with stage_progress(quiet=quiet) as progress:
        task = progress.add_task("train", total=total_steps, completed=start_epoch * steps_per_epoch, rate="")
        for epoch in range(start_epoch, config.epochs):
            train_set.set_epoch(epoch)
            progress.update(task, description=f"train {config.arch} epoch {epoch + 1}/{config.epochs}")
            epoch_start = time.perf_counter()

            def on_step(seen: int, loss: float, start: float = epoch_start) -> None:
                rate = seen / max(time.perf_counter() - start, 1e-9)
                progress.update(task, advance=1, rate=f"loss {loss:.4f}  {rate:.0f} samples/s")

            batches = ranks.common(batched(frame_loader(train_set, config.workers), config.batch_size // ranks.world))
            seen, train_loss = train_epoch(net, optimizer, scheduler, batches, flips if config.hflip else None, dtype, on_step, device, ema)
            seen, train_loss = summed_over_ranks(ranks.gather((seen, train_loss)))
            flip_states = ranks.gather(flips.get_state())
            train_seconds = time.perf_counter() - epoch_start
            if not ranks.writes:
                ranks.barrier()  # rank 0 validates and writes the files
                continue
            val = validate_model(model, val_set, config, dtype, device)
            ema_val = validate_model(ema.module, val_set, config, dtype, device)
            record = {
                "epoch": epoch + 1,
                "train_loss": train_loss,
                **{f"val_{k}": v for k, v in val.items()},
                **{f"ema_val_{k}": ema_val[k] for k in ("loss", "hazard_loss", "iou", "iou_gt")},
                "lr": scheduler.get_last_lr()[0],
                "samples": seen,
                "samples_per_s": seen / max(train_seconds, 1e-9),
                "seconds": time.perf_counter() - epoch_start,
            }
            score = best_score(record, config.best)
            improved = score < best_so_far or not history or BEST_RULES[config.best][0] is None  # the first epoch always gives a best.pt
            best_so_far = min(best_so_far, score)
            history.append({**record, "best": improved})
            weights = {**core, "model": model.state_dict(), "epoch": epoch + 1, "metrics": _without_timings(history[-1])}
            if improved:
                kept = ema.module.state_dict() if best_weights == "ema" else weights["model"]
                save_checkpoint(best_path, {**weights, "model": kept, "best_rule": config.best, "best_weights": best_weights})
            save_checkpoint(
                last_path,
                {
                    **weights,
                    "optimizer": optimizer.state_dict(),
                    "scheduler": scheduler.state_dict(),
                    "rng": {"torch": torch.get_rng_state(), "flips": flips.get_state(), **({"flips_by_rank": flip_states} if ranks.world > 1 else {})},
                    "ema": ema.state_dict(),
                    "data_order": {"seed": config.seed, "next_epoch": epoch + 1},
                    "best_score": best_so_far,
                    "history": [_without_timings(r) for r in history],
                },
            )
            write_log(log_path, history)
            write_curve_plot(history, config.arch, out / CURVE)
            scalars.add(history[-1])
            ranks.barrier()
    scalars.close()

    best = next((r for r in reversed(history) if r["best"]), None)
    return {
        "arch": config.arch,
        "device": device,
        "dtype": dtype,
        "parameters": count_parameters(model),
        "input_size": input_size,
        "train_maps": train_maps,
        "val_maps": val_maps,
        "train_frames": train_frames,
        "epochs": len(history),
        "best_epoch": None if best is None else best["epoch"],
        "best": best,
        "best_weights": best_weights,
        "last": history[-1] if history else None,
        "checkpoint": str(best_path),
        "curve": str(out / CURVE),
        "tensorboard": scalars.status,
        "seconds": time.perf_counter() - started,
    }


def evaluate_checkpoint(
    model_path: str | Path, dataset_dir: str | Path, *, maps: list[int] | None = None, batch_size: int = 64, workers: int = 1, device: str = "auto"
) -> dict[str, Any]:
    """Segmentation metrics of a checkpoint on a dataset's frames (e.g. one collected on test maps).

    maps: which map seeds to use (default: every map of the dataset); device: auto, cpu or cuda.
    """
    try:
        resolved = resolve_device(device)
        model = model_from_checkpoint(read_checkpoint(model_path)).to(resolved, memory_format=torch.channels_last)
    except ModelError as exc:
        raise TrainError(str(exc)) from None
    info = open_dataset(dataset_dir)
    chosen = sorted(info.map_seeds) if maps is None else sorted(maps)
    config = TrainConfig(arch=model.arch, batch_size=batch_size, workers=workers)
    dataset = ShardDataset(dataset_dir, maps=chosen, shuffle=False, seed=0)
    metrics = validate_model(model, dataset, config, resolve_dtype("auto", resolved), resolved)

    return {"checkpoint": str(model_path), "dataset": str(dataset_dir), "maps": chosen, **metrics}


