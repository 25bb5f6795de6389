"""Data-parallel training with torch's own engine: DistributedDataParallel, launched torchrun's way.

Two ways in, one code path (``l2m.pipeline.train._train`` with a :class:`Ranks`):

- ``train --nproc N`` on one machine: :func:`launch` starts N ranks with torch
  elastic's ``elastic_launch`` (what ``torchrun --standalone`` runs), each with
  ``--threads`` threads;
- ``torchrun --nnodes M --nproc-per-node N ... cli.py train ...`` on a cluster:
  every process finds ``RANK`` / ``WORLD_SIZE`` / ``MASTER_ADDR`` in its
  environment (:func:`ranks_from_environment`) and joins the same group.

The process group is gloo on the CPU and nccl on CUDA. Each rank reads its own
share of the shards' row groups (``ShardDataset(rank, world_size)``, dealt by
rank x DataLoader worker) in batches of ``batch_size / world`` frames, so one
optimiser step still sees ``batch_size`` frames; DDP averages the gradients.
Ranks stop an epoch together when the first runs out of frames
(:meth:`Ranks.common`), so none waits in an all-reduce its peers never join.
Rank 0 validates and alone writes ``last.pt`` / ``best.pt`` / ``train.json``
(whose weights are the plain module's: they load anywhere, in one process);
the others wait at a barrier. Resume reads ``last.pt`` on every rank, each
restoring its own flip generator.

A run of N ranks is not the bytes of a run of one (batch norm sees each rank's
frames, the data order is dealt differently): like ``--threads``, ``--nproc``
is an execution setting, and the same seed and N give the same bytes.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from datetime import timedelta
from pathlib import Path
from typing import Any, TypeVar

import torch
import torch.distributed as dist

from l2m.errors import L2MError

from .executor import exit_with_parent
from .train_config import TrainError

T = TypeVar("T")
TIMEOUT = timedelta(minutes=30)  # a rank that waits longer for its peers (one has died) gives up


@dataclass(frozen=True)
class Ranks:
    """This process's place in the data-parallel group (``world == 1``: a plain single-process run)."""

    rank: int = 0
    world: int = 1

    @property
    def writes(self) -> bool:
        """Whether this rank validates and writes the run's files (rank 0)."""
        return self.rank == 0

    def common(self, batches: Iterable[T]) -> Iterator[T]:
        """``batches`` for as long as every rank still has one (one tiny all-reduce per step)."""
        if self.world == 1:
            yield from batches
            return
        iterator = iter(batches)
        while True:
            batch = next(iterator, None)
            have = torch.tensor([0 if batch is None else 1], dtype=torch.int32)
            dist.all_reduce(have, op=dist.ReduceOp.MIN)
            if not int(have):
                return
            yield batch

    def barrier(self) -> None:
        if self.world > 1:
            dist.barrier()

    def gather(self, value: Any) -> list[Any]:
        """Every rank's ``value``, in rank order (on every rank)."""
        if self.world == 1:
            return [value]
        out: list[Any] = [None] * self.world
        dist.all_gather_object(out, value)
        return out


def ranks_from_environment() -> Ranks:
    """The ranks torchrun (or :func:`launch`) announces in ``RANK`` / ``WORLD_SIZE``; one process without them."""
    return Ranks(int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1)))


def join_group(ranks: Ranks, device: str) -> None:
    """Join the process group of ``ranks`` (gloo on the CPU, nccl on CUDA) unless already joined."""
    if ranks.world > 1 and not dist.is_initialized():
        if device == "cuda":
            torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", 0)))
        dist.init_process_group("nccl" if device == "cuda" else "gloo", rank=ranks.rank, world_size=ranks.world, timeout=TIMEOUT)


def leave_group(ranks: Ranks) -> None:
    if ranks.world > 1 and dist.is_initialized():
        dist.destroy_process_group()


def _rank_main(train: Callable[..., dict[str, Any]], config: Any, dataset_dir: str, out: str, quiet: bool, launcher_pid: int) -> dict[str, Any]:
    """One rank of :func:`launch` (a module-level function: the launcher pickles it into a fresh process).
    A one-line ``L2MError`` comes back as a value, so the parent can raise it as such. The rank ends with its
    launcher (:func:`~l2m.pipeline.executor.exit_with_parent`): the launcher holds OUT's lock for it, and a resume may take
    that lock as soon as the launcher is gone."""
    exit_with_parent(launcher_pid)
    try:
        return {"report": train(config, dataset_dir, out, quiet=quiet or os.environ.get("RANK") != "0")}
    except L2MError as exc:
        return {"error": type(exc).__name__, "message": str(exc)}


def launch(train: Callable[..., dict[str, Any]], config: Any, dataset_dir: Path, out: Path, quiet: bool) -> dict[str, Any]:
    """Train with ``config.nproc`` ranks on this machine, each calling ``train`` (:func:`l2m.pipeline.train.train`,
    passed in so that this module does not import the trainer back); rank 0's report (or its one-line error, raised)."""
    from torch.distributed.elastic.multiprocessing.errors import ChildFailedError
    from torch.distributed.launcher.api import LaunchConfig, elastic_launch

    launch_config = LaunchConfig(
        min_nodes=1,
        max_nodes=1,
        nproc_per_node=config.nproc,
        run_id=f"l2m-train-{uuid.uuid4().hex[:8]}",
        rdzv_backend="c10d",
        rdzv_endpoint="127.0.0.1:0",  # a free port, as torchrun --standalone picks
        max_restarts=0,
        start_method="spawn",
    )
    try:
        results = elastic_launch(launch_config, _rank_main)(train, config, str(dataset_dir), str(out), quiet, os.getpid())
    except ChildFailedError as exc:  # a rank died outside our errors (its traceback is on stderr above)
        rank, failure = exc.get_first_failure()
        cause = failure.message.get("message", "") if isinstance(failure.message, dict) else str(failure.message)
        raise TrainError(f"{out}: training rank {rank} failed (exit code {failure.exitcode}): {cause.strip().splitlines()[0] if cause.strip() else 'no message'}") from None
    first = results[0]
    if "error" in first:
        raise TrainError(first["message"])
    return first["report"]
