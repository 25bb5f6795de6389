"""Where and in which floating-point type the networks compute: CUDA when asked for (or seen, with "auto"),
bf16 where it is native (CUDA with bf16 support, a CPU with AVX512-BF16 or AMX), fp32 otherwise."""

from __future__ import annotations

import torch

from .spec import DEVICES, DTYPES
from .unet import IN_CHANNELS, ModelError


def resolve_device(requested: str = "auto") -> str:
    """``"cuda"`` or ``"cpu"``: ``"auto"`` is CUDA when torch sees a CUDA device; ``"cuda"`` without one is an error."""
    if requested not in DEVICES:
        raise ModelError(f"device must be one of {', '.join(DEVICES)}, got {requested!r}")
    if requested == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if requested == "cuda" and not torch.cuda.is_available():
        raise ModelError(f"device cuda: torch {torch.__version__} sees no CUDA device (a CPU build, or no GPU here); use --device cpu or auto")
    return requested


def cpu_has_native_bf16() -> bool:
    """True if this CPU computes bf16 natively (AVX512-BF16 or AMX) and autocast works here.

    Without native support bf16 is emulated and slower than fp32, so it is
    detected, not assumed; a tiny trial convolution confirms the kernels run.
    """
    caps = torch.cpu.get_capabilities() if hasattr(torch.cpu, "get_capabilities") else {}
    if not (caps.get("avx512_bf16") or caps.get("amx_bf16")):
        return False
    try:
        conv = torch.nn.Conv2d(IN_CHANNELS, 4, 3, padding=1)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            y = conv(torch.ones(1, IN_CHANNELS, 8, 8))
        return y.dtype == torch.bfloat16 and bool(torch.isfinite(y).all())
    except RuntimeError:
        return False


def resolve_dtype(requested: str = "auto", device: str = "cpu") -> str:
    """``"bf16"`` or ``"fp32"``: what to compute in on a resolved ``device``
    (``"auto"`` decides by ``torch.cuda.is_bf16_supported`` or ``cpu_has_native_bf16``)."""
    if requested not in DTYPES:
        raise ModelError(f"dtype must be one of {', '.join(DTYPES)}, got {requested!r}")
    if requested == "auto":
        native = torch.cuda.is_bf16_supported() if device == "cuda" else cpu_has_native_bf16()
        return "bf16" if native else "fp32"
    return requested


def autocast(dtype: str, device: str = "cpu") -> torch.autocast:
    """The autocast context for a resolved dtype on a resolved device (a no-op for fp32)."""
    return torch.autocast(device, dtype=torch.bfloat16, enabled=dtype == "bf16")
