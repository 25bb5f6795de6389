"""The train stage's config, apart from the trainer so that reading it (the command line does) needs no torch."""

from __future__ import annotations

from dataclasses import dataclass

from l2m.errors import L2MError, invalid
from l2m.models.spec import ARCHS, DEFAULT_ARCH, DEVICES, DTYPES

from .stage import execution

# best.pt rule -> (the validation field it minimises, None: every epoch replaces best.pt; the weights it keeps:
# "raw" or "ema", their moving average)
BEST_RULES: dict[str, tuple[str | None, str]] = {
    "last": (None, "raw"),
    "ema": (None, "ema"),
    "val_loss": ("val_loss", "raw"),
    "val_hazard_loss": ("val_hazard_loss", "raw"),
    "ema_val_loss": ("ema_val_loss", "ema"),
    "ema_val_hazard_loss": ("ema_val_hazard_loss", "ema"),
}



class TrainError(L2MError):
    """A training run that cannot start or continue; the message is one line."""


@dataclass(frozen=True)
class TrainConfig:
    """Options of the train stage (the command line is generated from them).

    The recipe (:func:`~l2m.pipeline.stage.recipe_of`: every field not marked
    ``execution``) is stored in the checkpoints; a resumed run must match it.
    """

    arch: str = DEFAULT_ARCH  # network, one of l2m.models.ARCHS
    epochs: int = 10  # passes over the training maps
    batch_size: int = 32  # frames per optimiser step
    lr: float = 2e-3  # peak AdamW learning rate
    weight_decay: float = 1e-4  # AdamW decoupled weight decay
    warmup_fraction: float = 0.05  # share of all steps with a linear LR ramp, then cosine decay
    seed: int = 0  # weights, data order and flips all derive from it
    val_fraction: float = 0.2  # share of maps (never frames) held out for validation
    hflip: bool = True  # random left-right flips (navigability is mirror-symmetric)
    best: str = "ema"  # what best.pt keeps: ema (the last epoch's moving average), last, or the epoch of lowest val_loss, val_hazard_loss, ema_val_loss, ema_val_hazard_loss (design §7.2)
    ema_horizon: float = 0.25  # horizon 1 / (1 - decay) of the weights' moving average, as a share of the run's optimiser steps
    dtype: str = "auto"  # "auto" = bf16 autocast where the device has native bf16 (CUDA, a recent CPU), else fp32
    # Shards are decoded in this process at workers=1 (on 2 cores a decoding process costs
    # the compute threads more than it saves); the bits of a checkpoint depend on threads.
    workers: int = execution(1)
    threads: int = execution(0)  # torch threads per process (with nproc: per rank, so give each its share of the cores)
    # Not in the recipe (like threads): the same seed and nproc give the same bytes.
    nproc: int = execution(1)  # data-parallel ranks on this machine (torch DDP, launched as torchrun does; pipeline/train_ddp.py)
    # CUDA: batches go through pinned memory; give workers 2-4 so shards decode beside the GPU.
    device: str = execution("auto")
    resume: bool = execution(False)
    overwrite: bool = execution(False)

    def __post_init__(self) -> None:
        problems = []
        if self.arch not in ARCHS:
            problems.append(f"arch must be one of {', '.join(ARCHS)}, got {self.arch!r}")
        if self.epochs < 1:
            problems.append(f"epochs must be >= 1, got {self.epochs}")
        if self.batch_size < 1:
            problems.append(f"batch_size must be >= 1, got {self.batch_size}")
        if not self.lr > 0:
            problems.append(f"lr must be positive, got {self.lr}")
        if self.best not in BEST_RULES:
            problems.append(f"best must be one of {', '.join(BEST_RULES)}, got {self.best!r}")
        if not 0 < self.ema_horizon <= 1:
            problems.append(f"ema_horizon must be in (0, 1], got {self.ema_horizon}")
        if self.workers < 1:
            problems.append(f"workers must be >= 1, got {self.workers}")
        if self.nproc < 1:
            problems.append(f"nproc must be >= 1, got {self.nproc}")
        if self.threads < 0:
            problems.append(f"threads must be >= 0, got {self.threads}")
        if not 0 < self.val_fraction < 1:
            problems.append(f"val_fraction must be in (0, 1), got {self.val_fraction}")
        if not 0 <= self.warmup_fraction < 1:
            problems.append(f"warmup_fraction must be in [0, 1), got {self.warmup_fraction}")
        if self.dtype not in DTYPES:
            problems.append(f"dtype must be one of {', '.join(DTYPES)}, got {self.dtype!r}")
        if self.device not in DEVICES:
            problems.append(f"device must be one of {', '.join(DEVICES)}, got {self.device!r}")
        invalid("TrainConfig", problems)
