"""Training and inference on CUDA (run where torch sees a GPU, skipped with the reason elsewhere), and the device refusals."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from l2m.models import ModelError, load_model, predict, read_checkpoint, resolve_device
from l2m.pipeline.train import TrainConfig, TrainError, evaluate_checkpoint, train
from test_train import TINY, write_dataset

CUDA = torch.cuda.is_available()
needs_cuda = pytest.mark.skipif(not CUDA, reason=f"no CUDA device: torch {torch.__version__} sees none (CI is CPU-only)")

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("shards") / "dataset")


def test_auto_is_cuda_exactly_when_torch_sees_one():
    assert resolve_device("auto") == ("cuda" if CUDA else "cpu")
    with pytest.raises(ModelError, match="device must be one of auto, cpu, cuda, got 'tpu'"):
        resolve_device("tpu")


@pytest.mark.skipif(CUDA, reason="checks the refusal where there is no CUDA device")
def test_cuda_asked_for_without_one_is_refused_in_one_line(dataset, tmp_path):
    with pytest.raises(TrainError, match=r"^device cuda: torch .* sees no CUDA device .*; use --device cpu or auto$"):
        train(TrainConfig(**TINY, device="cuda"), dataset, tmp_path / "run", quiet=True)
    assert not (tmp_path / "run").exists() or not any((tmp_path / "run").iterdir())


@needs_cuda
def test_training_on_cuda_uses_bf16_and_writes_checkpoints_that_load_on_the_cpu(dataset, tmp_path):
    report = train(TrainConfig(**TINY, device="cuda"), dataset, tmp_path / "run", quiet=True)
    assert report["device"] == "cuda"
    assert report["dtype"] == ("bf16" if torch.cuda.is_bf16_supported() else "fp32")
    assert report["best"]["val_loss"] is not None and np.isfinite(report["best"]["val_loss"])
    last = read_checkpoint(tmp_path / "run" / "last.pt")
    tensors = [v for v in last["model"].values()] + [t for s in last["optimizer"]["state"].values() for t in s.values() if torch.is_tensor(t)]
    assert tensors and all(t.device.type == "cpu" for t in tensors), "a checkpoint must load on a machine without a GPU"

    # The same weights predict the same on both devices (to bf16/TF32 rounding), batched.
    frames = np.random.default_rng(0).random((6, 24, 32, 4), dtype=np.float32)
    on_cpu = predict(load_model(tmp_path / "run" / "best.pt"), frames)
    on_gpu = predict(load_model(tmp_path / "run" / "best.pt", device="cuda"), frames)
    assert on_gpu.shape == (6, 24, 32) and isinstance(on_gpu, np.ndarray)
    assert np.abs(on_gpu - on_cpu).max() < 2e-2
    cuda_metrics = evaluate_checkpoint(tmp_path / "run" / "best.pt", dataset, device="cuda")
    cpu_metrics = evaluate_checkpoint(tmp_path / "run" / "best.pt", dataset, device="cpu")
    assert cuda_metrics["loss"] == pytest.approx(cpu_metrics["loss"], rel=5e-2)



@pytest.mark.skipif(CUDA, reason="checks the refusal where there is no CUDA device")
def test_evaluate_on_cuda_without_one_is_refused_before_any_unit_runs(tmp_path):
    from l2m.models.inference import CHECKPOINT_FORMAT
    from l2m.models.unet import build_model
    from l2m.pipeline.evaluate import EvalConfig, EvaluateError, evaluate

    model = tmp_path / "tiny.pt"
    torch.save({"format": CHECKPOINT_FORMAT, "arch": "unet-small", "input_size": [64, 48], "model": build_model("unet-small").state_dict(), "epoch": 0}, model)
    with pytest.raises(EvaluateError, match="^device cuda: torch .* sees no CUDA device"):
        evaluate(EvalConfig(maps="1000", tasks=("segmentation",), device="cuda"), model, tmp_path / "eval", quiet=True)
    assert not (tmp_path / "eval").exists()


@needs_cuda
def test_segmentation_on_cuda_counts_every_pixel_of_its_frames(tmp_path):
    from l2m.models.inference import CHECKPOINT_FORMAT
    from l2m.models.unet import build_model
    from l2m.pipeline.evaluate import EvalConfig, evaluate

    model = tmp_path / "tiny.pt"
    torch.save({"format": CHECKPOINT_FORMAT, "arch": "unet-small", "input_size": [64, 48], "model": build_model("unet-small").state_dict(), "epoch": 0}, model)
    config = EvalConfig(maps="1000", tasks=("segmentation",), segmentation_frames=5, resolution="64x48", device="cuda")
    evaluate(config, model, tmp_path / "eval", quiet=True)
    result = json.loads((tmp_path / "eval" / "episodes" / "segmentation" / "model" / "m1000-r00.json").read_text())
    assert result["tp"] + result["fp"] + result["fn"] + result["tn"] == 5 * 64 * 48
