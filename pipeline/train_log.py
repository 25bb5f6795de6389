"""What the train stage shows of its epochs beside ``train.json``: ``curve.png`` and TensorBoard scalars.

- ``OUT/curve.png``: loss (training, validation) and validation IoU (against the
  labels and, for measuring only, against ground truth) per epoch, redrawn from
  the history after every epoch;
- ``OUT/tb/``: the same numbers as TensorBoard scalars, one point per epoch
  (``tensorboard --logdir OUT/tb``). TensorBoard is an optional extra
  (``pip install -e '.[tensorboard]'``, part of ``rl`` too); without it the
  stage still writes ``curve.png`` and says in its report that it wrote no
  scalars.

A resumed run opens the event files with ``purge_step`` = the last epoch in
the checkpoint and writes that epoch again, so a kill between the checkpoint
and the scalars leaves neither a gap nor a point twice.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

CURVE, TENSORBOARD = "curve.png", "tb"
# TensorBoard tag -> history field (one point per epoch; None values are left out)
SCALARS = {
    "loss/train": "train_loss",
    "loss/val": "val_loss",
    "loss/val_hazard": "val_hazard_loss",
    "loss/ema_val": "ema_val_loss",
    "iou/val_labels": "val_iou",
    "iou/val_gt": "val_iou_gt",
    "iou/ema_val_gt": "ema_val_iou_gt",
    "lr": "lr",
    "speed/samples_per_s": "samples_per_s",
}
NO_TENSORBOARD = "not written: the tensorboard package is not installed (pip install -e '.[tensorboard]')"


def write_curve_plot(history: list[dict[str, Any]], arch: str, path: Path) -> None:
    """Loss and validation IoU against the epoch, as a PNG (same history, same bytes)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .views.figures import save_figure

    epochs = [r["epoch"] for r in history]

    def series(field: str) -> list[float]:
        return [float("nan") if r.get(field) is None else r[field] for r in history]

    fig, (loss_ax, iou_ax) = plt.subplots(1, 2, figsize=(9, 3.6))
    loss_ax.plot(epochs, series("train_loss"), marker="o", label="training")
    loss_ax.plot(epochs, series("val_loss"), marker="o", label="validation")
    loss_ax.plot(epochs, series("ema_val_loss"), marker=".", linestyle="--", label="validation, EMA weights")
    loss_ax.set(xlabel="epoch", ylabel="weighted BCE on labelled pixels", title=f"{arch}: loss")
    iou_ax.plot(epochs, series("val_iou"), marker="o", label="vs labels")
    iou_ax.plot(epochs, series("val_iou_gt"), marker="o", label="vs ground truth (measuring only)")
    iou_ax.plot(epochs, series("ema_val_iou_gt"), marker=".", linestyle="--", label="vs ground truth, EMA weights")
    iou_ax.set(xlabel="epoch", ylabel="IoU of non-navigable", title="validation maps: IoU")
    for ax in (loss_ax, iou_ax):
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    save_figure(fig, path)


class EpochScalars:
    """TensorBoard scalars of the epochs under ``out/tb`` (a no-op without the tensorboard package, or with no ``out``).

    resumed_epoch: the last epoch a resumed checkpoint holds (0 for a fresh run);
    events from it on (of a killed run, or of the run an overwrite replaces) are purged.
    The event file is opened at the first epoch's record, so a resume of a finished run adds none.
    """

    def __init__(self, out: Path | None, resumed_epoch: int) -> None:
        self.writer = None
        self.status = NO_TENSORBOARD
        self.purge_step = max(resumed_epoch, 1)
        if out is not None and importlib.util.find_spec("tensorboard") is not None:
            self.status = str(out / TENSORBOARD)

    def add(self, record: dict[str, Any]) -> None:
        """One epoch's history record (its ``epoch`` is the step)."""
        if self.status == NO_TENSORBOARD:
            return
        if self.writer is None:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(self.status, purge_step=self.purge_step)
        for tag, field in SCALARS.items():
            if record.get(field) is not None:
                self.writer.add_scalar(tag, float(record[field]), global_step=int(record["epoch"]))
        self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
