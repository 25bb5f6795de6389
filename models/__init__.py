"""Networks, loss, metrics and inference for per-pixel navigability (tensors in, tensors out; no files but checkpoints).

The names are loaded on first use (PEP 562), so that ``l2m.models.spec`` (the
architecture names a config validates against) is read without importing torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_MODULE_OF = {
    "CHECKPOINT_FORMAT": "inference",
    "fuse_batch_norm": "inference",
    "load_model": "inference",
    "model_from_checkpoint": "inference",
    "predict": "inference",
    "read_checkpoint": "inference",
    "masked_bce": "loss",
    "masked_bce_terms": "loss",
    "SegmentationCounts": "metrics",
    "autocast": "precision",
    "cpu_has_native_bf16": "precision",
    "resolve_device": "precision",
    "resolve_dtype": "precision",
    "ARCHS": "spec",
    "DEFAULT_ARCH": "spec",
    "DEVICES": "spec",
    "DTYPES": "spec",
    "IN_CHANNELS": "spec",
    "ModelError": "unet",
    "RGBDNet": "unet",
    "build_model": "unet",
    "count_parameters": "unet",
}

__all__ = sorted(_MODULE_OF)


def __getattr__(name: str) -> Any:
    if name not in _MODULE_OF:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f".{_MODULE_OF[name]}", __name__), name)
