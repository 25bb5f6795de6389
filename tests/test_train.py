"""The train stage (l2m.pipeline.train): overfitting, checkpoints, kill-and-resume, refusals."""

from __future__ import annotations

import dataclasses
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from l2m.datasets.manifest import ShardFile, sha256_file, write_manifest
from l2m.datasets.shards import ShardWriter, shard_name
from l2m.models import build_model, load_model, masked_bce, read_checkpoint
from l2m.errors import ConfigError
from l2m.pipeline.stage import RecipeMismatch, first_difference, recipe_of
from l2m.pipeline.train import TrainConfig, TrainError, evaluate_checkpoint, train
from l2m.pipeline.train_config import BEST_RULES
from l2m.pipeline.train_log import CURVE
from l2m.sim.camera import PinholeCamera
from processes import alive

REPO = Path(__file__).resolve().parents[1]


pytestmark = pytest.mark.usefixtures("one_thread")


def synthetic_frame(map_seed: int, index: int, width: int, height: int) -> dict[str, np.ndarray]:
    """A frame with structure a network can learn: wall above, grey floor below, a red hazard patch on it.

    Labels are partial (like the back-projected ones): some floor is navigable,
    the hazard non-navigable, the rest unknown; gt is the true navigability.
    """
    rng = np.random.default_rng([map_seed, index])
    horizon = height // 2 + int(rng.integers(-2, 3))
    rgb = np.zeros((height, width, 3), np.uint8)
    rgb[:horizon] = rng.integers(60, 200, 3)  # wall, one colour per frame
    rgb[horizon:] = (120, 120, 120)  # floor
    x0, y0 = int(rng.integers(0, width - 8)), int(rng.integers(horizon, height - 3))
    hazard = np.zeros((height, width), bool)
    hazard[y0 : y0 + 4, x0 : x0 + 8] = True
    rgb[hazard] = (220, 40, 30)
    rows = np.arange(height, dtype=np.float32)[:, None]
    depth = np.where(rows < horizon, 6.0, 0.5 * height / np.maximum(rows - height / 2 + 1, 1)).astype(np.float32)
    floor = np.zeros((height, width), bool)
    floor[horizon:] = True
    seen = rng.random((height, width)) < 0.7
    label = np.zeros((height, width), np.uint8)
    label[floor & ~hazard & seen] = 1
    label[hazard & seen] = 2
    weight = np.where(label > 0, rng.uniform(0.5, 2.0, (height, width)), 0).astype(np.float32)
    return {"rgb": rgb, "depth_m": np.broadcast_to(depth, (height, width)), "label": label, "weight": weight, "gt_navigability": floor & ~hazard}


def write_dataset(root: Path, maps=(0, 1, 2, 3, 4), frames_per_map: int = 8, width: int = 32, height: int = 24) -> Path:
    """A dataset directory written with the shard writer: one shard (one walk) per map, manifest last."""
    camera = PinholeCamera(width=width, height=height)
    K = np.asarray(camera.K, dtype=np.float64).ravel()
    label_config = {"synthetic": True}
    files = []
    for map_seed in maps:
        frames = [synthetic_frame(map_seed, i, width, height) for i in range(frames_per_map)]
        walk = f"m{map_seed:04d}-w0000"
        name = shard_name(f"{walk}.mcap")
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        with ShardWriter(root / name, width=width, height=height, K=K, label_config=label_config) as writer:
            writer.write_walk(
                walk_id=walk,
                map_seed=map_seed,
                steps=np.arange(frames_per_map),
                log_time_ns=np.arange(frames_per_map) * 100_000_000,
                **{key: np.stack([f[key] for f in frames]) for key in frames[0]},
                pose=np.zeros((frames_per_map, 3)),
                source_log=f"{walk}.mcap",
            )
        path = root / name
        files.append(ShardFile(path=name, rows=frames_per_map, bytes=path.stat().st_size, sha256=sha256_file(path), walks=(walk,), map_seeds=(map_seed,)))
    write_manifest(root, files, width=width, height=height, K=K, label_config=label_config)
    return root


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("shards") / "dataset")


TINY = dict(epochs=2, batch_size=8, lr=3e-3)


def state_dicts_equal(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_a_tiny_model_overfits_a_handful_of_frames() -> None:
    frames = [synthetic_frame(0, i, 32, 24) for i in range(4)]

    def tensor(key: str) -> torch.Tensor:
        return torch.from_numpy(np.stack([f[key] for f in frames]))

    rgbd = torch.cat([tensor("rgb").float().permute(0, 3, 1, 2) / 255, tensor("depth_m")[:, None]], 1)
    label, weight = tensor("label"), tensor("weight")
    torch.manual_seed(0)
    model = build_model("unet-small")
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-2)
    losses = []
    for _ in range(60):
        loss = masked_bce(model(rgbd), label, weight)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert losses[-1] < 0.1 * losses[0]


def test_train_writes_checkpoints_and_one_log_line_per_epoch(dataset: Path, tmp_path: Path) -> None:
    report = train(TrainConfig(**TINY), dataset, tmp_path / "run", quiet=True)
    lines = [json.loads(line) for line in (tmp_path / "run" / "train.json").read_text().splitlines()]
    assert [r["epoch"] for r in lines] == [1, 2]
    for record in lines:
        for key in ("train_loss", "val_loss", "val_acc", "val_iou", "val_iou_gt", "samples_per_s", "seconds"):
            assert isinstance(record[key], float), key
    assert lines[-1]["samples"] == report["train_frames"]
    assert set(report["val_maps"]).isdisjoint(report["train_maps"])
    last = read_checkpoint(tmp_path / "run" / "last.pt")
    assert last["epoch"] == 2 and last["arch"] == "unet-small" and last["input_size"] == [32, 24]
    assert {"optimizer", "scheduler", "rng", "data_order", "normalisation", "config"} <= last.keys()
    best = load_model(tmp_path / "run" / "best.pt")
    assert best.arch == "unet-small"
    kept = read_checkpoint(tmp_path / "run" / "best.pt")
    assert kept["best_rule"] == TrainConfig().best and kept["epoch"] == max(r["epoch"] for r in lines if r["best"])
    field = BEST_RULES[kept["best_rule"]][0]
    if field is not None:
        assert min(r[field] for r in lines) == kept["metrics"][field]
    evaluated = evaluate_checkpoint(tmp_path / "run" / "best.pt", dataset, maps=report["val_maps"])
    assert evaluated["loss"] == pytest.approx(kept["metrics"]["ema_val_loss" if kept["best_weights"] == "ema" else "val_loss"], rel=1e-4)
    # The normalisation statistics are the training set's, not the defaults.
    assert float(best.input_std[0, 3]) != 1.0
    with pytest.raises(TrainError, match="--resume"):
        train(TrainConfig(**TINY), dataset, tmp_path / "run", quiet=True)
    curve = (tmp_path / "run" / CURVE).read_bytes()
    (tmp_path / "run" / CURVE).write_bytes(b"the plot of epoch 1")  # killed after the last last.pt, before its plot
    again = train(TrainConfig(**TINY, resume=True), dataset, tmp_path / "run", quiet=True)  # nothing left to do
    assert again["epochs"] == 2 and again["last"] == report["last"]
    assert (tmp_path / "run" / CURVE).read_bytes() == curve
    assert state_dicts_equal(read_checkpoint(tmp_path / "run" / "last.pt")["model"], last["model"])


def test_bad_options_are_all_named_in_one_message() -> None:
    with pytest.raises(ConfigError, match="epochs must be >= 1, got 0; lr must be positive, got -1") as info:
        TrainConfig(epochs=0, lr=-1)
    assert "arch" not in str(info.value)
    with pytest.raises(ConfigError, match="unet-small, unet-resnet18"):
        TrainConfig(arch="vgg")


def test_a_checkpoint_of_another_architecture_or_size_is_refused(dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    train(TrainConfig(**{**TINY, "epochs": 1}), dataset, out, quiet=True)
    with pytest.raises(TrainError, match="holds a unet-small model, this run asks for unet-resnet18") as info:
        train(TrainConfig(**{**TINY, "epochs": 1}, arch="unet-resnet18", resume=True), dataset, out, quiet=True)
    assert "\n" not in str(info.value)
    other_size = write_dataset(tmp_path / "wide", width=40, height=24)
    with pytest.raises(TrainError, match="trained at 32x24 px, this dataset is 40x24 px"):
        train(TrainConfig(**{**TINY, "epochs": 1}, resume=True), other_size, out, quiet=True)
    with pytest.raises(RecipeMismatch, match=r"last.pt: recorded with lr 0.003, this run has 0.001; use --overwrite or another --out$"):
        train(TrainConfig(**{**TINY, "epochs": 1, "lr": 1e-3}, resume=True), dataset, out, quiet=True)
    relabelled = write_dataset(tmp_path / "relabelled", frames_per_map=9)  # the same maps and size, other shards
    with pytest.raises(RecipeMismatch, match=r"last.pt: recorded with dataset_sha256 [0-9a-f]{12}…, this run has [0-9a-f]{12}…; use --overwrite"):
        train(TrainConfig(**{**TINY, "epochs": 1}, resume=True), relabelled, out, quiet=True)
    # --overwrite starts a run of another recipe again; with the same recipe it continues.
    again = train(TrainConfig(**{**TINY, "epochs": 1, "lr": 1e-3}, overwrite=True), dataset, out, quiet=True)
    assert again["epochs"] == 1 and read_checkpoint(out / "last.pt")["config"]["lr"] == 1e-3
    train(TrainConfig(**{**TINY, "epochs": 1}, overwrite=True), dataset, out, quiet=True)  # back to lr 0.003: trained again
    before = (out / "last.pt").read_bytes()
    train(TrainConfig(**{**TINY, "epochs": 1}, overwrite=True), dataset, out, quiet=True)  # the same recipe: done already
    assert (out / "last.pt").read_bytes() == before and read_checkpoint(out / "last.pt")["config"]["lr"] == 3e-3
    # Execution fields are not part of the recipe: another thread count resumes.
    assert train(TrainConfig(**{**TINY, "epochs": 1}, threads=1, resume=True), dataset, out, quiet=True)["epochs"] == 1


@pytest.mark.parametrize(
    "change",
    [{"arch": "unet-resnet18"}, {"epochs": 3}, {"batch_size": 4}, {"lr": 1e-3}, {"weight_decay": 0.0}, {"warmup_fraction": 0.1},
     {"seed": 1}, {"val_fraction": 0.3}, {"hflip": False}, {"dtype": "fp32"}],
)
def test_every_result_defining_field_is_in_the_recipe(change: dict) -> None:
    base = recipe_of(TrainConfig(**TINY))
    assert first_difference(base, recipe_of(TrainConfig(**{**TINY, **change})))[0] == next(iter(change))
    for execution in ({"workers": 2}, {"threads": 1}, {"resume": True}, {"overwrite": True}):
        assert recipe_of(TrainConfig(**{**TINY, **execution})) == base


def test_a_field_added_later_is_part_of_the_recipe_without_editing_a_list(dataset: Path, tmp_path: Path) -> None:
    """A copy of TrainConfig with one more field: resuming with another value of it is refused, by name."""
    with_momentum = dataclasses.make_dataclass("TrainConfigV2", [("momentum", float, 0.9)], bases=(TrainConfig,), frozen=True)
    out = tmp_path / "run"
    train(with_momentum(**{**TINY, "epochs": 1}), dataset, out, quiet=True)
    assert read_checkpoint(out / "last.pt")["config"]["momentum"] == 0.9
    with pytest.raises(RecipeMismatch, match="recorded with momentum 0.9, this run has 0.5"):
        train(with_momentum(**{**TINY, "epochs": 1}, momentum=0.5, resume=True), dataset, out, quiet=True)
    assert train(with_momentum(**{**TINY, "epochs": 1}, resume=True), dataset, out, quiet=True)["epochs"] == 1


def test_other_input_sizes_train(tmp_path: Path) -> None:
    odd = write_dataset(tmp_path / "odd", frames_per_map=3, width=70, height=50)
    report = train(TrainConfig(**{**TINY, "epochs": 1}), odd, tmp_path / "run", quiet=True)
    assert report["input_size"] == [70, 50] and report["last"]["val_iou_gt"] is not None


def run_cli(dataset: Path, out: Path, *extra: str) -> subprocess.Popen:
    args = ["--dataset", str(dataset), "--out", str(out), "--epochs", "4", "--batch-size", "8", "--lr", "3e-3", "--workers", "1", "--threads", "1"]
    return subprocess.Popen([sys.executable, str(REPO / "cli.py"), "train", *args, *extra], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def test_kill_after_the_first_epoch_then_resume_equals_an_uninterrupted_run(tmp_path: Path) -> None:
    """Through the command line: SIGKILL after the first epoch's checkpoint, --resume, compare with a run never stopped."""
    data = write_dataset(tmp_path / "dataset", frames_per_map=16)
    whole = run_cli(data, tmp_path / "whole")
    killed = run_cli(data, tmp_path / "killed")
    log = tmp_path / "killed" / "train.json"
    deadline = time.monotonic() + 300
    while not (log.exists() and log.read_text().strip()) and killed.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    killed.send_signal(signal.SIGKILL)
    killed.wait()
    assert killed.returncode == -signal.SIGKILL, "the run finished before it could be killed"
    epochs_done = read_checkpoint(tmp_path / "killed" / "last.pt")["epoch"]
    assert 1 <= epochs_done < 4
    resumed = run_cli(data, tmp_path / "killed", "--resume")
    assert whole.wait(timeout=300) == 0, whole.stderr.read().decode()
    refused = run_cli(data, tmp_path / "whole", "--resume", "--arch", "unet-resnet18")
    assert refused.wait(timeout=300) == 2
    message = refused.stderr.read().decode()
    assert message.startswith("error: ") and message.count("\n") == 1 and "holds a unet-small model" in message
    assert resumed.wait(timeout=300) == 0, resumed.stderr.read().decode()
    a, b = read_checkpoint(tmp_path / "whole" / "last.pt"), read_checkpoint(tmp_path / "killed" / "last.pt")
    assert a["epoch"] == b["epoch"] == 4
    assert state_dicts_equal(a["model"], b["model"])
    assert [r["val_loss"] for r in a["history"]] == [r["val_loss"] for r in b["history"]]
    for name in ("last.pt", "best.pt"):  # timings live in train.json only: the checkpoints are the same bytes
        assert (tmp_path / "whole" / name).read_bytes() == (tmp_path / "killed" / name).read_bytes(), name
    lines = [json.loads(line) for line in (tmp_path / "killed" / "train.json").read_text().splitlines()]
    assert [r["epoch"] for r in lines] == [1, 2, 3, 4]
    assert all(r["seconds"] > 0 for r in lines)  # the epochs before the kill keep their timings
    # curve.png is drawn from the history alone; TensorBoard (read by its own library) holds each epoch once
    assert (tmp_path / "whole" / "curve.png").read_bytes() == (tmp_path / "killed" / "curve.png").read_bytes()
    assert tensorboard_points(tmp_path / "killed" / "tb", "loss/val") == tensorboard_points(tmp_path / "whole" / "tb", "loss/val")
    assert tensorboard_points(tmp_path / "killed" / "tb", "loss/val") == [(e, pytest.approx(r["val_loss"])) for e, r in enumerate(a["history"], 1)]


def tensorboard_points(tb_dir: Path, tag: str) -> list[tuple[int, float]]:
    """(step, value) of a scalar as TensorBoard shows it: its loader drops what a purge_step hides."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(tb_dir), size_guidance={"scalars": 0})
    events.Reload()
    return [(int(e.step), float(e.value)) for e in events.Scalars(tag)]


def test_render_predictions_writes_one_png_per_held_out_frame(dataset: Path, tmp_path: Path) -> None:
    import cv2
    from l2m.pipeline.views.predictions import (
        PANELS,
        SCALE,
        ViewError,
        render_predictions,
    )

    report = train(TrainConfig(**{**TINY, "epochs": 1}), dataset, tmp_path / "run", quiet=True)
    paths = render_predictions(tmp_path / "run" / "best.pt", dataset, tmp_path / "view", n=3)
    assert [p.name for p in paths] == ["prediction-000.png", "prediction-001.png", "prediction-002.png"]
    picture = cv2.imread(str(paths[0]))
    assert picture.shape[1] == len(PANELS) * 32 * SCALE and picture.shape[0] > 24 * SCALE
    only_train = write_dataset(tmp_path / "train-only", maps=report["train_maps"], frames_per_map=2)
    with pytest.raises(ViewError, match="every map was used"):
        render_predictions(tmp_path / "run" / "best.pt", only_train, tmp_path / "view2")


def test_view_compares_models_side_by_side_on_the_same_held_out_frames(dataset: Path, tmp_path: Path) -> None:
    import cv2
    from l2m.pipeline.views.compare_models import render_model_comparison
    from l2m.pipeline.views.predictions import SCALE, ViewError

    first = train(TrainConfig(**{**TINY, "epochs": 1}), dataset, tmp_path / "a", quiet=True)
    train(TrainConfig(**{**TINY, "epochs": 1, "seed": 1}), dataset, tmp_path / "b", quiet=True)  # same split, other weights
    models = {"round-0": tmp_path / "a" / "best.pt", "round-1": tmp_path / "b" / "best.pt"}
    paths = render_model_comparison(models, dataset, tmp_path / "view", n=2)
    assert [p.name for p in paths] == ["compare-000.png", "compare-001.png"]
    picture = cv2.imread(str(paths[0]))
    assert picture.shape[1] == (2 + len(models)) * 32 * SCALE  # rgb | ground truth | one panel per model
    w = 32 * SCALE
    assert not np.array_equal(picture[20:, 2 * w : 3 * w], picture[20:, 3 * w : 4 * w])  # two models, two predictions
    only_train = write_dataset(tmp_path / "train-only", maps=first["train_maps"], frames_per_map=2)
    with pytest.raises(ViewError, match="every map was used"):
        render_model_comparison(models, only_train, tmp_path / "view2")


def test_two_data_parallel_ranks_train_like_one_process_and_their_checkpoints_load_in_one(dataset: Path, tmp_path: Path) -> None:
    """train --nproc 2 (torch DDP over gloo, launched as torchrun does) on this machine's CPU."""
    one = train(TrainConfig(**TINY, threads=1), dataset, tmp_path / "one", quiet=True)
    two = train(TrainConfig(**TINY, threads=1, nproc=2), dataset, tmp_path / "two", quiet=True)
    assert [r["samples"] for r in json_lines(tmp_path / "two" / "train.json")] == [two["train_frames"]] * 2  # every frame once per epoch, over both ranks
    last = read_checkpoint(tmp_path / "two" / "last.pt")
    assert len(last["rng"]["flips_by_rank"]) == 2 and not any(key.startswith("module.") for key in last["model"])
    # The weights load in one process and score there what rank 0 measured.
    kept = read_checkpoint(tmp_path / "two" / "best.pt")
    evaluated = evaluate_checkpoint(tmp_path / "two" / "best.pt", dataset, maps=two["val_maps"])
    assert evaluated["loss"] == pytest.approx(kept["metrics"]["ema_val_loss" if kept["best_weights"] == "ema" else "val_loss"], rel=1e-4)
    assert abs(two["last"]["val_iou_gt"] - one["last"]["val_iou_gt"]) < 0.15  # within the noise of this tiny run
    with pytest.raises(TrainError, match="does not split over 3 ranks"):
        train(TrainConfig(**TINY, threads=1, nproc=3), dataset, tmp_path / "three", quiet=True)


def json_lines(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_kill_9_of_the_nproc_2_launcher_then_resume_equals_an_uninterrupted_two_rank_run(tmp_path: Path) -> None:
    """SIGKILL of ``train --nproc 2``'s launcher after the first epoch: its ranks end with it (they would otherwise
    write on beside the resume that the released lock lets in), and --resume with 2 ranks finishes to the bytes of
    a 2-rank run never stopped."""
    data = write_dataset(tmp_path / "dataset", frames_per_map=16)
    whole = run_cli(data, tmp_path / "whole", "--nproc", "2")
    killed = run_cli(data, tmp_path / "killed", "--nproc", "2")
    log = tmp_path / "killed" / "train.json"
    deadline = time.monotonic() + 300
    while not (log.exists() and log.read_text().strip()) and killed.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    ranks = subprocess.run(["pgrep", "-P", str(killed.pid)], capture_output=True, text=True).stdout.split()
    killed.send_signal(signal.SIGKILL)
    killed.wait()
    assert killed.returncode == -signal.SIGKILL, "the run finished before it could be killed"
    assert len(ranks) >= 2  # the two ranks (and multiprocessing's resource tracker)
    gone_by = time.monotonic() + 2.0  # the kernel kills them with the launcher (elsewhere: ten times PARENT_POLL_S)
    while any(alive(pid) for pid in ranks) and time.monotonic() < gone_by:
        time.sleep(0.05)
    assert not any(alive(pid) for pid in ranks), "ranks outlived their launcher"
    epochs_done = read_checkpoint(tmp_path / "killed" / "last.pt")["epoch"]
    assert 1 <= epochs_done < 4 and len(log.read_text().splitlines()) == epochs_done
    resumed = run_cli(data, tmp_path / "killed", "--resume", "--nproc", "2")
    assert whole.wait(timeout=300) == 0, whole.stderr.read().decode()
    assert resumed.wait(timeout=300) == 0, resumed.stderr.read().decode()
    for name in ("last.pt", "best.pt"):
        assert (tmp_path / "whole" / name).read_bytes() == (tmp_path / "killed" / name).read_bytes(), name
    assert [r["epoch"] for r in json_lines(log)] == [1, 2, 3, 4]


def test_best_rule_ema_keeps_the_last_epochs_moving_average_and_it_loads_as_a_model(dataset: Path, tmp_path: Path) -> None:
    train(TrainConfig(**TINY, best="ema"), dataset, tmp_path / "run", quiet=True)
    last, best = read_checkpoint(tmp_path / "run" / "last.pt"), read_checkpoint(tmp_path / "run" / "best.pt")
    assert best["epoch"] == last["epoch"] == 2 and best["best_rule"] == "ema"
    averaged = {k.removeprefix("module."): v for k, v in last["ema"].items() if k != "n_averaged"}
    assert state_dicts_equal(best["model"], averaged) and not state_dicts_equal(best["model"], last["model"])
    assert load_model(tmp_path / "run" / "best.pt").arch == "unet-small"
    with pytest.raises(ConfigError, match="best must be one of last, ema, val_loss"):
        TrainConfig(best="lowest")
