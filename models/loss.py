"""The training loss: binary cross-entropy over the self-supervised labels only.

Labels (the shard contract, ``l2m.datasets.encoding``): 0 unknown, 1 navigable, 2 non-navigable. The
network predicts P(non-navigable), so navigable pixels have target 0 and
non-navigable ones target 1. Unknown pixels are masked out by ``torch.where``
(not by multiplying with a zero weight), so they add exactly nothing to the
loss or to the gradient, whatever their logit or weight holds.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

# models does not import datasets: the label values of l2m.datasets.encoding, checked equal by tests/test_encoding.py
NAVIGABLE, NON_NAVIGABLE = 1, 2


def masked_bce_terms(logits: torch.Tensor, label: torch.Tensor, weight: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Sum of weighted BCE over labelled pixels and the sum of their weights.

    logits: (N, 1, H, W) or (N, H, W), any float dtype (computed in float32)
    label: (N, H, W) uint8 in {0, 1, 2}
    weight: (N, H, W) float, the per-pixel label weight (>= 0)

    Returns ``(sum of w * bce, sum of w)`` as float32 scalars, so callers can
    accumulate a weighted mean over many batches (the validation loss).
    """
    labelled = (label == NAVIGABLE) | (label == NON_NAVIGABLE)
    zero = torch.zeros((), dtype=torch.float32, device=logits.device)
    # Selecting before any arithmetic: even a NaN logit or weight on an unknown pixel stays out.
    logits = torch.where(labelled, logits.reshape(label.shape).float(), zero)
    w = torch.where(labelled, weight.float(), zero)
    target = (label == NON_NAVIGABLE).float()
    bce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    return (w * bce).sum(), w.sum()


def masked_bce(logits: torch.Tensor, label: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Weighted BCE over labelled pixels, normalised per batch by the sum of their weights.

    The weighted mean keeps the loss on the BCE scale whatever the scale of the
    label weights (inverse distances); a pixel of weight 2 still counts twice
    as much as one of weight 1. A batch without labelled pixels gives 0 with a
    zero gradient.
    """
    total, weight_sum = masked_bce_terms(logits, label, weight)
    return total / weight_sum.clamp_min(torch.finfo(torch.float32).tiny)
