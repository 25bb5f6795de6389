"""The epoch curve behind the train stage's defaults: ground-truth IoU on test maps per epoch, beside the
self-supervised scores a checkpoint rule may read, and how well each rule tracks ground truth.

    python benchmarks/train_curve.py --dataset runs/exp/dataset --test runs/exp/test-dataset \\
        --out runs/exp/curve --epochs 15 --threads 1

Trains one run (``l2m.pipeline.train`` with the given epochs); after every epoch keeps a copy of
``last.pt`` and scores its weights and their moving average (EMA) on the test-map dataset against
ground truth (measuring only: the trainer never reads it). Prints one JSON line
per epoch, then one per rule: the Pearson and Spearman correlation across epochs between the
rule's score and the ground-truth IoU of the weights it would keep, and which epoch it picks.

    python benchmarks/train_curve.py --test T --compare O1 O2 O3

compares the rules over several finished runs (``--out`` folders of this script, e.g. one per
``--seed``): each rule's pick in each run is scored on every test map; a map's counts are summed
over the runs and the rules' pooled IoU compared with the trainer's default rule, map by map
(95 % bootstrap interval over maps of the difference, and the permutation p-value that swaps
the two rules' counts per map).
"""

from __future__ import annotations

import argparse
import json
import shutil
import threading
import time
from pathlib import Path

import numpy as np
import torch
from l2m.datasets.shards import open_dataset
from l2m.datasets.torch_data import ShardDataset
from l2m.models import model_from_checkpoint, read_checkpoint
from l2m.pipeline.evaluation.stats import bootstrap_pooled_interval, seed_of, swap_p_value
from l2m.pipeline.train import LAST, LOG, TrainConfig, segmentation_counts, train, validate_model

# rule -> (weights it keeps, the history field it reads, +1 if higher is better)
RULES = {
    "val_loss": ("raw", "val_loss", -1),
    "val_hazard_loss": ("raw", "val_hazard_loss", -1),
    "val_iou": ("raw", "val_iou", +1),
    "last": ("raw", "epoch", +1),
    "ema_val_loss": ("ema", "ema_val_loss", -1),
    "ema_val_hazard_loss": ("ema", "ema_val_hazard_loss", -1),
    "ema_val_iou": ("ema", "ema_val_iou", +1),
    "ema": ("ema", "epoch", +1),  # the last epoch's EMA, as the trainer names it
}
# A candidate, written down before the runs that test it: at the last epoch, the raw weights or their EMA,
# whichever has the lower validation hazard loss. Not a per-epoch score, so it has no correlation.
CANDIDATE = "last_lower_hazard_loss"


def picks(rows: list[dict]) -> dict[str, tuple[int, str]]:
    """rule -> (index into ``rows`` of the epoch it keeps, "raw" or "ema"); a tie keeps the earlier epoch, as the trainer does."""
    chosen = {rule: (int(np.argmax(sign * np.array([r[field] for r in rows], dtype=float))), weights) for rule, (weights, field, sign) in RULES.items()}
    last = rows[-1]
    chosen[CANDIDATE] = (len(rows) - 1, "ema" if last["ema_val_hazard_loss"] < last["val_hazard_loss"] else "raw")
    return chosen


def score_every_epoch(run: Path, snapshots: Path, test: ShardDataset, config: TrainConfig, rows: list[dict], done: threading.Event) -> None:
    """Whenever ``run/last.pt`` changes (it is replaced atomically), keep a copy as ``snapshots/epoch-NNN.pt``,
    score its weights and their EMA on ``test`` against ground truth, and print the epoch's line."""
    snapshots.mkdir(parents=True, exist_ok=True)
    seen = None
    while True:
        finished = done.is_set()
        last = run / LAST
        if last.exists() and last.stat().st_mtime_ns != seen:
            seen = last.stat().st_mtime_ns
            ckpt = read_checkpoint(last)
            path = snapshots / f"epoch-{int(ckpt['epoch']):03d}.pt"
            shutil.copyfile(last, path)
            gt = {name: validate_model(model, test, config, "fp32")["iou_gt"] for name, model in (("raw", model_from_checkpoint(ckpt)), ("ema", ema_model(ckpt)))}
            row = {**ckpt["history"][-1], "test_iou_gt": gt["raw"], "ema_test_iou_gt": gt["ema"]}
            rows.append(row)
            print(json.dumps({"curve": "epoch", **{k: row[k] for k in sorted(row) if not isinstance(row[k], bool)}}), flush=True)
        if finished:
            return
        time.sleep(1.0)


def ema_model(ckpt: dict) -> torch.nn.Module:
    weights = {k.removeprefix("module."): v for k, v in ckpt["ema"].items() if k != "n_averaged"}
    return model_from_checkpoint({**ckpt, "model": weights})


def rank(values: np.ndarray) -> np.ndarray:
    return np.argsort(np.argsort(values)).astype(float)


def summarise(rows: list[dict], out: Path) -> None:
    """Print one line per rule and draw ``out/epoch_curve.png`` from the epochs' rows."""
    for rule, (pick, weights) in picks(rows).items():
        truth = np.array([r["test_iou_gt" if weights == "raw" else "ema_test_iou_gt"] for r in rows], dtype=float)
        line: dict = {"curve": "rule", "rule": rule}
        if rule in RULES:
            _, field, sign = RULES[rule]
            score = sign * np.array([r[field] for r in rows], dtype=float)
            line |= {
                "pearson": round(float(np.corrcoef(score, truth)[0, 1]), 3),
                "spearman": round(float(np.corrcoef(rank(score), rank(truth))[0, 1]), 3),
            }
        line |= {
            "picks_epoch": rows[pick]["epoch"],
            "picks_weights": weights,
            "picked_test_iou_gt": round(float(truth[pick]), 4),
            "best_test_iou_gt": round(float(truth.max()), 4),
        }
        print(json.dumps(line), flush=True)
    plot(rows, out / "epoch_curve.png")


def compare(runs: list[Path], test_dir: str, config: TrainConfig) -> None:
    """One line per rule: its picks over ``runs`` scored on every test map (counts summed over the runs),
    the pooled IoU, and its difference from the trainer's default rule with interval and p-value."""
    maps = sorted(open_dataset(test_dir).map_seeds)
    per_map = {m: ShardDataset(test_dir, maps=[m], shuffle=False, seed=0) for m in maps}
    counts: dict[str, np.ndarray] = {}  # rule -> (maps, 2): true positives and union of non-navigable vs ground truth
    for run in runs:
        rows = [json.loads(line) for line in (run / "run" / LOG).read_text().splitlines()]
        scored: dict[tuple[int, str], np.ndarray] = {}
        for rule, (pick, weights) in picks(rows).items():
            key = (rows[pick]["epoch"], weights)
            if key not in scored:
                ckpt = read_checkpoint(run / "snapshots" / f"epoch-{key[0]:03d}.pt")
                model = model_from_checkpoint(ckpt) if weights == "raw" else ema_model(ckpt)
                on_maps = (segmentation_counts(model, per_map[m], config, "fp32") for m in maps)
                scored[key] = np.array([[c.gt_tp, c.gt_tp + c.gt_fp + c.gt_fn] for c in on_maps], dtype=np.float64)
            counts[rule] = counts.get(rule, 0) + scored[key]
    default = counts[config.best]
    seed = seed_of("train_curve.compare")  # one seed: rules that keep the same weights get the same interval
    for rule, c in counts.items():
        iou = c[:, 0].sum() / c[:, 1].sum()
        line = {"curve": "compare", "rule": rule, "runs": len(runs), "maps": len(maps), "test_iou_gt": round(float(iou), 4),
                "test_iou_gt_ci95": _rounded(bootstrap_pooled_interval(c[:, 0], c[:, 1], seed))}
        if rule != config.best:
            line |= {
                f"minus_{config.best}": round(float(iou - default[:, 0].sum() / default[:, 1].sum()), 4),
                f"minus_{config.best}_ci95": _rounded(bootstrap_pooled_interval(c[:, 0], c[:, 1], seed, baseline=(default[:, 0], default[:, 1]))),
                "p_value": round(swap_p_value((c[:, 0], c[:, 1]), (default[:, 0], default[:, 1]), seed), 4),
            }
        print(json.dumps(line), flush=True)


def _rounded(interval: tuple[float, float] | None) -> list[float] | None:
    return None if interval is None else [round(v, 4) for v in interval]


def plot(rows: list[dict], path: Path) -> None:
    """Ground-truth IoU on the test maps per epoch (weights and EMA) beside the losses a rule may read."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from l2m.pipeline.views.figures import save_figure

    epochs = [r["epoch"] for r in rows]
    fig, (iou_ax, loss_ax) = plt.subplots(1, 2, figsize=(9, 3.6))
    iou_ax.plot(epochs, [r["test_iou_gt"] for r in rows], marker="o", label="test maps, weights")
    iou_ax.plot(epochs, [r["ema_test_iou_gt"] for r in rows], marker="o", label="test maps, EMA weights")
    iou_ax.plot(epochs, [r["val_iou"] for r in rows], marker=".", linestyle="--", label="validation maps vs labels")
    iou_ax.set(xlabel="epoch", ylabel="IoU of non-navigable", title="ground truth (measuring only)")
    for field, label in (("train_loss", "training"), ("val_loss", "validation"), ("val_hazard_loss", "validation, hazard pixels"), ("ema_val_loss", "validation, EMA")):
        loss_ax.plot(epochs, [r[field] for r in rows], marker="o", label=label)
    loss_ax.set(xlabel="epoch", ylabel="weighted BCE", title="self-supervised scores", yscale="log")
    for ax in (iou_ax, loss_ax):
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    save_figure(fig, path)


def epoch_rows(log: Path) -> list[dict]:
    """The epoch lines this script printed into ``log``."""
    lines = (json.loads(line) for line in log.read_text().splitlines() if line.startswith("{"))
    return [r for r in lines if r["curve"] == "epoch"]


def plot_runs(runs: dict[str, list[dict]], path: Path) -> None:
    """Ground-truth IoU on the test maps per epoch of several runs (e.g. seeds): raw weights and EMA, one colour a run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from l2m.pipeline.views.figures import save_figure

    fig, ax = plt.subplots(figsize=(7.5, 3.8))
    for name, rows in runs.items():
        epochs = [r["epoch"] for r in rows]
        (line,) = ax.plot(epochs, [r["ema_test_iou_gt"] for r in rows], marker="o", label=f"{name}, EMA weights")
        ax.plot(epochs, [r["test_iou_gt"] for r in rows], marker=".", linestyle=":", color=line.get_color(), label=f"{name}, weights")
    ax.set(xlabel="epoch", ylabel="IoU of non-navigable vs ground truth", title="test maps (measuring only)", ylim=(0.5, 1.0))
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), frameon=False)
    ax.grid(alpha=0.3)
    save_figure(fig, path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", help="the labelled dataset to train on")
    parser.add_argument("--test", help="a labelled dataset of test maps (its ground truth scores the epochs)")
    parser.add_argument("--out", help="the run's folder (its run/, snapshots/ and epoch_curve.png)")
    parser.add_argument("--epochs", type=int, default=15)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--arch", default="unet-small")
    parser.add_argument("--seed", type=int, default=0, help="the trainer's seed (weights, data order, flips)")
    parser.add_argument("--from-log", type=Path, nargs="+", metavar="LOG",
                        help="only summarise the epoch lines of earlier runs' output (a run stopped early); several: one figure of their curves")
    parser.add_argument("--compare", type=Path, nargs="+", metavar="OUT", help="only compare the rules over these finished runs' --out folders")
    args = parser.parse_args()
    if (args.compare or not args.from_log) and args.test is None:
        parser.error("training and --compare need --test")
    if args.compare:
        torch.set_num_threads(args.threads)
        compare(args.compare, args.test, TrainConfig(arch=args.arch, threads=args.threads))
        return
    if args.out is None or (args.dataset is None and not args.from_log):
        parser.error("training needs --dataset and --out (--from-log needs --out)")
    out = Path(args.out)
    if args.from_log and len(args.from_log) > 1:
        plot_runs({log.stem: epoch_rows(log) for log in args.from_log}, out / "epoch_curves.png")
        return
    if args.from_log:
        lines = [json.loads(line) for line in args.from_log[0].read_text().splitlines() if line.startswith("{")]
        summarise([r for r in lines if r["curve"] == "epoch"], out)
        return
    run = out / "run"
    config = TrainConfig(arch=args.arch, epochs=args.epochs, threads=args.threads, seed=args.seed, resume=(run / LAST).exists())
    test = ShardDataset(args.test, shuffle=False, seed=0)
    rows: list[dict] = []
    done = threading.Event()
    scorer = threading.Thread(target=score_every_epoch, args=(run, out / "snapshots", test, config, rows, done), daemon=True)
    scorer.start()
    report = train(config, args.dataset, run, quiet=True)
    done.set()
    scorer.join()
    summarise(rows, out)
    print(json.dumps({"curve": "run", "train_frames": report["train_frames"], "seconds": round(report["seconds"], 1), "test_frames": test.num_rows}))


if __name__ == "__main__":
    main()
