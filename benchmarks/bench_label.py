"""The label stage on one core: frames/s (MCAP decode + back-projection + Parquet write) and peak memory.

    .venv/bin/python benchmarks/bench_label.py [--resolution 96x72] [--walks 40 200]

Collects one log per size (one training map, ``--walks`` walks each; cached
under ``runs/bench_label/`` between runs), then labels each log in a fresh
process (workers=1) so that its peak RSS (``resource.getrusage``) is its own.
Memory must not grow with the size of the log: label streams one walk at a
time and buffers at most one row group. Best of a few repeats for the rate, so
a busy neighbour does not decide it; ``frames_per_cpu_s`` divides by the
process's CPU time instead of the wall clock. Target (docs/design.md §11): >= 2,000
frames/s per core at 96x72. Prints one JSON line per size.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPEATS = 3
CACHE = Path(__file__).resolve().parents[1] / "runs" / "bench_label"


def logs_for(walks: int, resolution: str) -> Path:
    """A directory holding one log of ``walks`` walks on map 0 (collected once, then reused)."""
    from l2m.pipeline.collect import CollectConfig, collect

    out = CACHE / f"logs-{resolution}-{walks}"
    if not (out / "collect.json").exists():
        collect(CollectConfig(maps="0", walks_per_map=walks, walks_per_file=walks, resolution=resolution), out, quiet=True)
    return out


def run_once(logs: Path) -> dict:
    """Label ``logs`` in this process; the caller runs this in a fresh interpreter."""
    from l2m.pipeline.label import label
    from l2m.pipeline.labels.backproject import LabelConfig

    best = None
    for _ in range(REPEATS):
        with tempfile.TemporaryDirectory() as tmp:
            cpu0 = time.process_time()
            report = label(LabelConfig(), logs, Path(tmp) / "dataset", quiet=True)
            cpu = time.process_time() - cpu0
        if best is None or report["seconds"] < best[0]["seconds"]:
            best = (report, cpu)
    report, cpu = best
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return {
        "frames": report["frames"],
        "seconds": report["seconds"],
        "frames_per_s": round(report["frames"] / report["seconds"], 1),
        "frames_per_cpu_s": round(report["frames"] / cpu, 1),
        "peak_rss_mb": round(usage.ru_maxrss / 1024.0, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolution", default="96x72")
    parser.add_argument("--walks", type=int, nargs="+", default=[40, 200], help="walks in the log of each size")
    parser.add_argument("--run", type=Path, help=argparse.SUPPRESS)  # internal: label this logs directory and print the figures
    args = parser.parse_args()
    if args.run is not None:
        print(json.dumps(run_once(args.run)))
        return
    for walks in args.walks:
        logs = logs_for(walks, args.resolution)
        out = subprocess.run([sys.executable, __file__, "--run", str(logs)], capture_output=True, text=True, check=True)
        figures = json.loads(out.stdout.strip().splitlines()[-1])
        log_mb = sum(p.stat().st_size for p in logs.glob("*.mcap")) / 1e6
        print(json.dumps({"bench": "label", "resolution": args.resolution, "walks": walks, "log_mb": round(log_mb, 1), **figures}), flush=True)


if __name__ == "__main__":
    main()
