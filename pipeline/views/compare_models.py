"""Several models' predictions side by side on the same held-out frames (the paper's Fig. 8).

One PNG per frame, panels left to right: RGB | ground truth (red not navigable,
green navigable) | each model's predicted P(non-navigable) (dark = navigable,
bright = not), captioned with the model's name, in the order given (e.g. the
rounds of a loop: ``round-0=.../round-0/model/best.pt``, ...). Frames come from
maps none of the models was trained on: label a collect on the test maps for
the paper's picture.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from l2m.models import model_from_checkpoint, predict

from .predictions import GT_BGR, ViewError, held_out_frames, load_checkpoints, panel_strip, prob_bgr, rgb_bgr, write_png


def render_model_comparison(models: dict[str, str | Path], dataset_dir: str | Path, out_dir: str | Path, n: int = 8) -> list[Path]:
    """Write ``n`` PNGs ``compare-XXX.png``, every model's prediction on the same frames; return their paths."""
    if not models:
        raise ViewError("no models to compare")
    checkpoints = load_checkpoints(models)
    frames = held_out_frames(checkpoints, dataset_dir, n)
    batch = torch.stack([f["rgbd"] for f in frames])
    probs = {name: predict(model_from_checkpoint(ckpt), batch).numpy() for name, ckpt in checkpoints.items()}  # name -> (n, H, W)
    names = ["rgb", "ground truth", *models]
    out = Path(out_dir)
    paths = []
    for i, frame in enumerate(frames):
        panels = [rgb_bgr(frame["rgbd"].numpy()), GT_BGR[np.minimum(frame["gt"].numpy(), 1)], *(prob_bgr(p[i]) for p in probs.values())]
        paths.append(write_png(panel_strip(panels, names), out / f"compare-{i:03d}.png"))
    return paths
