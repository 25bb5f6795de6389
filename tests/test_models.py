"""The navigability networks, the masked loss, the metrics and inference (l2m.models)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from l2m.models import (
    ARCHS,
    CHECKPOINT_FORMAT,
    ModelError,
    SegmentationCounts,
    build_model,
    count_parameters,
    load_model,
    masked_bce,
    predict,
    read_checkpoint,
)

pytestmark = pytest.mark.usefixtures("one_thread")


def random_labels(shape: tuple[int, ...], seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    label = torch.randint(0, 3, shape, generator=g, dtype=torch.uint8)
    weight = torch.rand(shape, generator=g) * 3.0
    return label, weight


# ---- the loss ----------------------------------------------------------------------------------


def test_unknown_pixels_change_neither_loss_nor_gradient() -> None:
    label, weight = random_labels((2, 6, 7))
    unknown = label == 0
    assert unknown.any() and (~unknown).any()

    def loss_and_grad(logit_values: torch.Tensor, w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        logits = logit_values.clone().requires_grad_(True)
        loss = masked_bce(logits, label, w)
        loss.backward()
        return loss.detach(), logits.grad

    base = torch.randn(2, 1, 6, 7, generator=torch.Generator().manual_seed(1))
    loss_a, grad_a = loss_and_grad(base, weight)
    # Anything at all on the unknown pixels: huge or NaN logits, huge or NaN weights.
    other = base.clone()
    other[:, 0][unknown] = torch.where(torch.rand(int(unknown.sum())) < 0.5, torch.tensor(1e6), torch.tensor(math.nan))
    other_w = weight.clone()
    other_w[unknown] = torch.where(torch.rand(int(unknown.sum())) < 0.5, torch.tensor(1e9), torch.tensor(math.nan))
    loss_b, grad_b = loss_and_grad(other, other_w)

    assert torch.isfinite(loss_b)
    assert torch.equal(loss_a, loss_b)
    assert torch.equal(grad_a, grad_b)
    assert torch.all(grad_a[:, 0][unknown] == 0)
    assert torch.all(grad_a[:, 0][~unknown & (weight > 0)] != 0)


def test_loss_is_the_weighted_mean_of_bce_over_labelled_pixels() -> None:
    label = torch.tensor([[[0, 1, 2, 2]]], dtype=torch.uint8)
    weight = torch.tensor([[[5.0, 1.0, 2.0, 0.5]]])
    logits = torch.tensor([[[0.3, -0.7, 1.1, -2.0]]])
    # navigable -> target 0: -log(1 - s); non-navigable -> target 1: -log(s)
    s = torch.sigmoid(logits[0, 0]).double()
    expected = (1.0 * -torch.log(1 - s[1]) + 2.0 * -torch.log(s[2]) + 0.5 * -torch.log(s[3])) / 3.5
    assert masked_bce(logits, label, weight).item() == pytest.approx(expected.item(), rel=1e-6)
    # The per-batch normalisation: scaling every weight leaves the loss unchanged.
    assert masked_bce(logits, label, weight * 7).item() == pytest.approx(expected.item(), rel=1e-6)


def test_weights_scale_each_pixels_contribution() -> None:
    label = torch.tensor([[[2, 2, 1]]], dtype=torch.uint8)
    weight = torch.tensor([[[1.0, 2.0, 1.0]]])
    logits = torch.zeros(1, 1, 3, requires_grad=True)
    masked_bce(logits, label, weight).backward()
    g = logits.grad.flatten()
    # Same logit, same target: the pixel of weight 2 pulls exactly twice as hard.
    assert g[1].item() == pytest.approx(2 * g[0].item(), rel=1e-6)
    assert g[0] < 0 < g[2]  # non-navigable pushes the logit up, navigable pushes it down
    zero_weight = torch.tensor([[[1.0, 0.0, 1.0]]])
    logits.grad = None
    masked_bce(logits, label, zero_weight).backward()
    assert logits.grad.flatten()[1].item() == 0.0


def test_a_batch_without_labels_gives_zero_loss_and_gradient() -> None:
    logits = torch.randn(1, 1, 4, 4, requires_grad=True)
    loss = masked_bce(logits, torch.zeros(1, 4, 4, dtype=torch.uint8), torch.ones(1, 4, 4))
    loss.backward()
    assert loss.item() == 0.0 and torch.all(logits.grad == 0)


# ---- the networks ------------------------------------------------------------------------------


@pytest.mark.parametrize("arch", ARCHS)
@pytest.mark.parametrize("size", [(64, 48), (70, 50), (33, 17)])
def test_any_input_size_gives_one_logit_per_pixel(arch: str, size: tuple[int, int]) -> None:
    width, height = size
    model = build_model(arch).eval()
    with torch.no_grad():
        out = model(torch.rand(2, 4, height, width))
    assert out.shape == (2, 1, height, width)
    assert torch.isfinite(out).all()


def test_parameter_counts() -> None:
    assert 400_000 <= count_parameters(build_model("unet-small")) <= 600_000
    assert 10_000_000 <= count_parameters(build_model("unet-resnet18")) <= 20_000_000


def test_unknown_architecture_is_refused() -> None:
    with pytest.raises(ModelError, match="unet-small"):
        build_model("vgg")


def test_input_normalisation_is_part_of_the_weights() -> None:
    mean, std = torch.tensor([0.5, 0.4, 0.3, 2.0]), torch.tensor([0.2, 0.2, 0.2, 1.5])
    torch.manual_seed(0)
    model = build_model("unet-small", mean=mean, std=std).eval()
    state = model.state_dict()
    assert torch.equal(state["input_mean"].flatten(), mean) and torch.equal(state["input_std"].flatten(), std)
    torch.manual_seed(0)
    plain = build_model("unet-small").eval()
    x = torch.rand(1, 4, 24, 32) * 3
    with torch.no_grad():
        assert not torch.allclose(plain(x), model(x))
        plain.load_state_dict(state)
        assert torch.equal(plain(x), model(x))
    with pytest.raises(ModelError, match="positive"):
        build_model("unet-small", mean=mean, std=torch.zeros(4))


# ---- inference -----------------------------------------------------------------------------


def test_predict_accepts_batches_single_frames_and_numpy_images() -> None:
    torch.manual_seed(0)
    model = build_model("unet-small")
    model.train()
    batch = torch.rand(3, 4, 48, 64)
    probs = predict(model, batch)
    assert probs.shape == (3, 48, 64) and probs.dtype == torch.float32
    assert float(probs.min()) >= 0.0 and float(probs.max()) <= 1.0
    assert model.training  # the caller's mode is restored
    single = predict(model, batch[1])
    assert single.shape == (48, 64)
    torch.testing.assert_close(single, probs[1], atol=1e-5, rtol=0)
    image = batch[1].permute(1, 2, 0).numpy()  # (H, W, 4), as images are stored
    as_numpy = predict(model, image)
    assert isinstance(as_numpy, np.ndarray) and as_numpy.shape == (48, 64)
    np.testing.assert_allclose(as_numpy, single.numpy(), atol=1e-5)
    assert predict(model, batch.permute(0, 2, 3, 1).numpy()).shape == (3, 48, 64)
    with pytest.raises(ModelError, match="expected"):
        predict(model, torch.rand(3, 48, 64))


def save_checkpoint(path, model) -> None:
    torch.save({"format": CHECKPOINT_FORMAT, "arch": model.arch, "input_size": [32, 24], "model": model.state_dict(), "epoch": 1}, path)


def test_load_model_round_trip(tmp_path) -> None:
    torch.manual_seed(3)
    model = build_model("unet-small", mean=torch.rand(4), std=torch.rand(4) + 0.5)
    x = torch.rand(2, 4, 24, 32)
    model(x)  # one training-mode pass moves the batch-norm statistics off their defaults
    save_checkpoint(tmp_path / "m.pt", model)
    loaded = load_model(tmp_path / "m.pt")
    assert not loaded.training and loaded.arch == "unet-small"
    torch.testing.assert_close(predict(loaded, x), predict(model, x))
    fused = load_model(tmp_path / "m.pt", fuse=True)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fused.modules())
    torch.testing.assert_close(predict(fused, x), predict(model, x), atol=1e-5, rtol=0)


def test_fusing_batch_norm_keeps_the_resnet_predictions() -> None:
    from l2m.models import fuse_batch_norm

    torch.manual_seed(0)
    model = build_model("unet-resnet18")
    x = torch.rand(2, 4, 40, 48)
    model(x)  # move the batch-norm statistics
    fused = fuse_batch_norm(model)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fused.modules())
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules())  # the original is untouched
    torch.testing.assert_close(predict(fused, x), predict(model, x), atol=1e-4, rtol=0)


def test_load_model_refuses_other_files_in_one_line(tmp_path) -> None:
    with pytest.raises(ModelError, match="no such checkpoint"):
        load_model(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ModelError, match="junk.pt") as info:
        read_checkpoint(tmp_path / "junk.pt")
    assert "\n" not in str(info.value)
    torch.save({"weights": torch.zeros(1)}, tmp_path / "foreign.pt")
    with pytest.raises(ModelError, match="not a navigability checkpoint"):
        load_model(tmp_path / "foreign.pt")


# ---- metrics -------------------------------------------------------------------------------------


def test_segmentation_counts() -> None:
    # 4 pixels: predicted non-navigable, non-navigable, navigable, navigable
    logits = torch.tensor([[[3.0, 2.0, -2.0, -4.0]]])
    label = torch.tensor([[[2, 1, 1, 0]]], dtype=torch.uint8)  # TP, FP, TN, unknown
    gt = torch.tensor([[[0, 0, 0, 1]]], dtype=torch.uint8)  # truly non-navigable, non, non, navigable
    counts = SegmentationCounts()
    counts.update(logits, label, torch.ones(1, 1, 4), gt)
    summary = counts.summary()
    assert summary["acc"] == pytest.approx(2 / 3)
    assert summary["iou"] == pytest.approx(1 / 2)
    assert summary["iou_gt"] == pytest.approx(2 / 3)
    assert summary["precision_gt"] == pytest.approx(1.0)
    assert summary["recall_gt"] == pytest.approx(2 / 3)
    assert summary["labelled_pixels"] == 3 and summary["frames"] == 1
    assert SegmentationCounts().summary()["acc"] is None


def test_dtype_is_detected_not_assumed() -> None:
    from l2m.models import cpu_has_native_bf16, resolve_dtype

    assert resolve_dtype("fp32") == "fp32" and resolve_dtype("bf16") == "bf16"
    assert resolve_dtype("auto") == ("bf16" if cpu_has_native_bf16() else "fp32")
    with pytest.raises(ModelError, match="dtype"):
        resolve_dtype("fp16")
