"""Where the units run: collect frames/s with 1 and 2 local workers and on a 2-CPU local Ray instance, and the cost per unit.

    .venv/bin/python benchmarks/bench_executor.py [--maps 0-15] [--walks 20] [--walks-per-file 10]

One run measures every configuration, one JSON line each, with the machine's
load average beside it (a shared machine moves every figure; compare the lines
of one run). Collect runs the real stage into a fresh directory each time:

- ``local``, ``workers`` 1 and 2: this process, then a pool of 2 spawned processes
  (the pool's start, imports included, is in the time: a real run pays it);
- ``ray`` on ``ray.init(num_cpus=2)``: ``cold`` is the first stage run on a fresh
  instance (its worker processes start and import then), ``warm`` a second run
  on the same instance; the instance's own start is ``ray_start_s``.

The overhead lines run trivial units (``fn(unit) = unit``) through ``run_units``:
``ms_per_unit`` is the wall time over the units (2 at a time), ``round_trip_ms``
one unit submitted and waited for at a time (Ray only): what a unit must
outweigh for its executor to pay off. Needs the Ray extra (``pip install '.[ray]'``).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

from l2m.pipeline.collect import CollectConfig, collect
from l2m.pipeline.executor import run_units
from l2m.pipeline.ray_executor import ray_connection

TRIVIAL_UNITS = 400
ROUND_TRIPS = 50


def _identity(unit: int) -> int:
    return unit


def _line(**fields) -> None:
    print(json.dumps({"bench": "executor", **fields, "load_avg_1min": round(os.getloadavg()[0], 2)}), flush=True)


def _collect(config: CollectConfig) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        return collect(config, tmp, quiet=True)


def _collect_line(executor: str, report: dict, **fields) -> None:
    _line(config=f"collect {executor}", frames=report["frames"], units=len(report["files"]), seconds=report["seconds"],
          frames_per_s=report["frames_per_s"], **fields)


def _overhead(executor: str, workers: int, ray: str | None) -> None:
    start = time.perf_counter()
    results = dict(run_units(_identity, range(TRIVIAL_UNITS), workers, ray=ray))
    assert results == {n: n for n in range(TRIVIAL_UNITS)}
    per_unit = (time.perf_counter() - start) / TRIVIAL_UNITS
    fields = {}
    if ray is not None:
        start = time.perf_counter()
        for n in range(ROUND_TRIPS):
            assert list(run_units(_identity, [n], ray=ray)) == [(n, n)]
        fields["round_trip_ms"] = round(1000 * (time.perf_counter() - start) / ROUND_TRIPS, 2)
    _line(config=f"overhead {executor}", units=TRIVIAL_UNITS, workers=workers, ms_per_unit=round(1000 * per_unit, 4), **fields)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--maps", default="0-15")
    parser.add_argument("--walks", type=int, default=20, help="walks per map")
    parser.add_argument("--walks-per-file", type=int, default=10, help="walks per unit")
    parser.add_argument("--resolution", default="96x72")
    args = parser.parse_args()
    config = CollectConfig(maps=args.maps, walks_per_map=args.walks, walks_per_file=args.walks_per_file, resolution=args.resolution)
    cores = os.cpu_count()
    for workers in (1, 2):
        _collect_line("local", _collect(CollectConfig(**{**config.__dict__, "workers": workers})), workers=workers, cores=cores)
    _overhead("in-process", 1, None)
    _overhead("local pool", 2, None)
    start = time.perf_counter()
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    with ray_connection("local", num_cpus=2, object_store_memory=100 * 2**20):
        ray_start = round(time.perf_counter() - start, 2)
        on_ray = CollectConfig(**{**config.__dict__, "ray": "local"})
        _collect_line("ray", _collect(on_ray), ray_cpus=2, workers_started="cold", ray_start_s=ray_start, cores=cores)
        _collect_line("ray", _collect(on_ray), ray_cpus=2, workers_started="warm", cores=cores)
        _overhead("ray", 2, "local")


if __name__ == "__main__":
    main()
