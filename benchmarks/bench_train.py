"""Training samples/s and batch-1 inference frames/s of both networks, on 2 threads (or on CUDA).

    python benchmarks/bench_train.py                 # the CPU, 2 threads
    python benchmarks/bench_train.py --device cuda   # a GPU: bf16 autocast where supported

One JSON line per (architecture, resolution). A training step is what
``l2m.pipeline.train`` does per batch (channels_last, bf16 autocast where the
CPU has native bf16, masked BCE, AdamW); the frames are random tensors, so
this measures the network, not the shard decoding. Inference is ``predict``
on one (4, H, W) frame, as the planner calls it, fp32, plain and with batch
norm folded (``load_model(path, fuse=True)``). Each figure is measured after
a warm-up (a fresh process's first steps are slow), over several short
windows; the best window is reported (a busy neighbour process should not
decide it) with the median beside it, and the machine's load average: on
a 2-core machine that other processes keep busy, two OpenMP threads wait on
each other and every figure collapses, so read the numbers with the load.
Target: >= 200 samples/s for unet-small at 96x72. On CUDA every timed call
ends with ``torch.cuda.synchronize`` (the GPU runs asynchronously), and a
batched inference figure (``infer_fps_b32``: the segmentation task's case) is
added beside batch 1.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from collections.abc import Callable

import torch
from l2m.models import (
    ModelError,
    autocast,
    build_model,
    count_parameters,
    fuse_batch_norm,
    masked_bce,
    predict,
    resolve_device,
    resolve_dtype,
)

THREADS = 2
BATCH = 32  # the train stage's default batch size
WARMUP_S = 1.0  # seconds of untimed steps first
WINDOWS = 4  # timed windows per figure
WINDOW_S = 0.6  # seconds per window (at least one call)


def rates(fn: Callable[[], None], items_per_call: int) -> tuple[float, float]:
    """(best, median) items/s over ``WINDOWS`` windows of repeated ``fn()``, after a warm-up."""
    start = time.perf_counter()
    while time.perf_counter() - start < WARMUP_S:
        fn()
    measured = []
    for _ in range(WINDOWS):
        calls, t0 = 0, time.perf_counter()
        while calls == 0 or time.perf_counter() - t0 < WINDOW_S:
            fn()
            calls += 1
        measured.append(calls * items_per_call / (time.perf_counter() - t0))
    return max(measured), statistics.median(measured)


def bench(arch: str, width: int, height: int, dtype: str, device: str = "cpu") -> dict:
    torch.manual_seed(0)
    model = build_model(arch).to(device, memory_format=torch.channels_last)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    x = torch.rand(BATCH, 4, height, width, device=device).contiguous(memory_format=torch.channels_last)
    label = torch.randint(0, 3, (BATCH, height, width), dtype=torch.uint8, device=device)
    weight = torch.rand(BATCH, height, width, device=device)
    sync = torch.cuda.synchronize if device == "cuda" else lambda: None

    def train_step() -> None:
        with autocast(dtype, device):
            logits = model(x)
        loss = masked_bce(logits, label, weight)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        sync()

    def timed_predict(net, frames):
        def call() -> None:
            predict(net, frames)
            sync()

        return call

    train_best, train_median = rates(train_step, BATCH)
    model.eval()
    frame = torch.rand(4, height, width, device=device)
    infer_best, infer_median = rates(timed_predict(model, frame), 1)
    fused = fuse_batch_norm(model).to(memory_format=torch.channels_last)
    fused_best, _ = rates(timed_predict(fused, frame), 1)
    batched_best, _ = rates(timed_predict(fused, torch.rand(BATCH, 4, height, width, device=device)), BATCH)
    return {
        "bench": "train",
        "arch": arch,
        "resolution": f"{width}x{height}",
        "samples_per_s": round(train_best, 1),
        "samples_per_s_median": round(train_median, 1),
        "infer_fps_b1": round(infer_best, 1),
        "infer_fps_b1_median": round(infer_median, 1),
        "infer_fps_b1_fused": round(fused_best, 1),
        "infer_fps_b32_fused": round(batched_best, 1),
        "device": torch.cuda.get_device_name() if device == "cuda" else "cpu",
        "dtype": dtype,
        "batch": BATCH,
        "threads": THREADS if device == "cpu" else None,
        "parameters": count_parameters(model),
        "load_avg_1min": round(os.getloadavg()[0], 2),  # other processes on the cores make two threads wait on each other
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu", choices=("auto", "cpu", "cuda"), help="where to train and infer (default: cpu)")
    try:
        device = resolve_device(parser.parse_args().device)
    except ModelError as exc:
        raise SystemExit(f"error: {exc}") from None
    torch.set_num_threads(THREADS)
    dtype = resolve_dtype("auto", device)
    for arch in ("unet-small", "unet-resnet18"):
        for width, height in ((64, 48), (96, 72)):
            print(json.dumps(bench(arch, width, height, dtype, device)), flush=True)

