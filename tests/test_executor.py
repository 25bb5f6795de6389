"""The executor: units in worker processes, and no worker outliving a killed parent."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from l2m.pipeline.executor import run_units

REPO = Path(__file__).resolve().parents[1]


def _square(n: int) -> int:
    return n * n


def test_units_run_in_workers_and_every_result_comes_back():
    results = dict(run_units(_square, range(6), workers=2))
    assert results == {n: n * n for n in range(6)}


def _cmdline(pid: str) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except FileNotFoundError:
        return b""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is dead but keeps its pid until reaped
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.exists() and stat.read_text().split(")")[-1].split()[0] == "Z")


@pytest.mark.skipif(not Path("/proc").is_dir() or not sys.platform.startswith("linux"), reason="finds the workers through /proc")
def test_workers_exit_when_their_parent_is_killed(tmp_path):
    # Each unit sleeps long enough that a worker left to itself would still be running at the end.
    script = "import time\nfrom l2m.pipeline.executor import run_units\nlist(run_units(time.sleep, [30] * 4, workers=2))\n"
    parent = subprocess.Popen([sys.executable, "-c", script], cwd=tmp_path)
    deadline = time.monotonic() + 60
    workers: list[int] = []
    while len(workers) < 2 and time.monotonic() < deadline:
        children = Path(f"/proc/{parent.pid}/task/{parent.pid}/children").read_text().split()
        # spawn also starts a resource tracker; the workers are the children that run spawn_main
        workers = [int(pid) for pid in children if b"spawn_main" in _cmdline(pid)]
        time.sleep(0.05)
    assert len(workers) == 2, "the pool did not start its two workers"
    time.sleep(1.0)  # the workers are now inside their 30 s units
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    deadline = time.monotonic() + 5
    while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(_alive(pid) for pid in workers), "a worker outlived its killed parent"
