"""Which floating-point type the networks compute in on this CPU: bf16 where it is native, fp32 otherwise."""

from __future__ import annotations

import torch

from .spec import DTYPES
from .unet import IN_CHANNELS, ModelError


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


def resolve_dtype(requested: str = "auto") -> str:
    """``"bf16"`` or ``"fp32"``: what to compute in (``"auto"`` decides by ``cpu_has_native_bf16``)."""
    if requested not in DTYPES:
        raise ModelError(f"dtype must be one of {', '.join(DTYPES)}, got {requested!r}")
    if requested == "auto":
        return "bf16" if cpu_has_native_bf16() else "fp32"
    return requested


def autocast(dtype: str) -> torch.autocast:
    """The autocast context for a resolved dtype (a no-op for fp32)."""
    return torch.autocast("cpu", dtype=torch.bfloat16, enabled=dtype == "bf16")
