"""Networks, loss, metrics and inference for per-pixel navigability (tensors in, tensors out; no files but checkpoints)."""

from .inference import CHECKPOINT_FORMAT, fuse_batch_norm, load_model, model_from_checkpoint, predict, read_checkpoint
from .loss import masked_bce, masked_bce_terms
from .metrics import SegmentationCounts
from .precision import DEVICES, DTYPES, autocast, cpu_has_native_bf16, resolve_device, resolve_dtype
from .unet import ARCHS, DEFAULT_ARCH, IN_CHANNELS, ModelError, RGBDNet, build_model, count_parameters

__all__ = [
    "ARCHS",
    "CHECKPOINT_FORMAT",
    "DEFAULT_ARCH",
    "DEVICES",
    "DTYPES",
    "IN_CHANNELS",
    "ModelError",
    "RGBDNet",
    "SegmentationCounts",
    "autocast",
    "build_model",
    "count_parameters",
    "fuse_batch_norm",
    "cpu_has_native_bf16",
    "load_model",
    "masked_bce",
    "masked_bce_terms",
    "model_from_checkpoint",
    "predict",
    "read_checkpoint",
    "resolve_device",
    "resolve_dtype",
]
