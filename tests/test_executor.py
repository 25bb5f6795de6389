"""The executor: units in worker processes, and no worker outliving a killed parent."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from processes import alive
from l2m.errors import ConfigError
from l2m.pipeline.collect import CollectConfig
from l2m.pipeline.executor import ExecutorError, UnitFailure, run_units

REPO = Path(__file__).resolve().parents[1]


def _square(n: int) -> int:
    return n * n


def test_units_run_in_workers_and_every_result_comes_back():
    results = dict(run_units(_square, range(6), workers=2))
    assert results == {n: n * n for n in range(6)}


def _fails_first(unit: tuple[str, str]) -> str:
    """Counts its attempts in ``DIR/NAME``; "flaky" fails its first attempt, "bad" every one."""
    name, folder = unit
    count = Path(folder) / name
    count.write_text(str(int(count.read_text()) + 1 if count.exists() else 1))
    n = int(count.read_text())
    if name == "bad" or (name == "flaky" and n == 1):
        raise OSError(f"{name}: attempt {n} failed")
    if name == "refused":  # bad input: running it again cannot help
        raise ConfigError(f"{name}: attempt {n} refused")
    return name


@pytest.mark.parametrize("workers", [1, 2])
def test_a_failing_unit_is_retried_then_comes_back_as_a_failure_beside_the_others(tmp_path, workers):
    units = [(name, str(tmp_path)) for name in ("a", "flaky", "bad", "b")]
    results = {unit[0]: result for unit, result in run_units(_fails_first, units, workers, retries=1)}
    assert results == {"a": "a", "flaky": "flaky", "b": "b", "bad": UnitFailure("OSError: bad: attempt 2 failed", attempts=2)}
    assert {name: (tmp_path / name).read_text() for name in results} == {"a": "1", "flaky": "2", "bad": "2", "b": "1"}


@pytest.mark.parametrize("workers", [1, 2])
def test_a_unit_failing_with_an_l2m_error_is_not_retried(tmp_path, workers):
    units = [(name, str(tmp_path)) for name in ("refused", "a")]
    results = {unit[0]: result for unit, result in run_units(_fails_first, units, workers, retries=2)}
    assert results == {"a": "a", "refused": UnitFailure("ConfigError: refused: attempt 1 refused", attempts=1)}
    assert (tmp_path / "refused").read_text() == "1"


def test_ray_without_the_extra_fails_in_one_line_naming_the_install(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError, as where it is not installed
    with pytest.raises(ExecutorError, match=r"^--ray needs Ray, which is not installed here: pip install '\.\[ray\]'$"):
        list(run_units(_square, [1, 2], ray="local"))
    from l2m.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(["collect", "--maps", "0", "--walks-per-map", "1", "--out", str(tmp_path), "--ray", "local", "--quiet"])
    assert exit_info.value.code == 2
    assert capsys.readouterr().err == "error: --ray needs Ray, which is not installed here: pip install '.[ray]'\n"


def test_a_bad_ray_address_is_refused_in_the_config():
    with pytest.raises(ValueError, match="ray must be local, auto, HOST:PORT or ray://HOST:PORT, got 'nowhere'"):
        CollectConfig(ray="nowhere")


def _cmdline(pid: str) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except FileNotFoundError:
        return b""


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
    while any(alive(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(alive(pid) for pid in workers), "a worker outlived its killed parent"


@pytest.mark.skipif(not Path("/proc").is_dir() or not sys.platform.startswith("linux"), reason="finds the child through /proc")
@pytest.mark.parametrize("platform", ["linux", "darwin"])  # the kernel's parent-death signal, and the pid poll of other systems
def test_a_process_that_called_exit_with_parent_ends_with_its_parent(tmp_path, platform):
    child = (f"import os, sys, time\nsys.platform = {platform!r}\nfrom l2m.pipeline.executor import exit_with_parent\n"
             "exit_with_parent(int(sys.argv[1]))\ntime.sleep(30)\n")  # the parent's pid as it was, should the parent be gone by then
    script = f"import os, subprocess, sys, time\nsubprocess.Popen([sys.executable, '-c', {child!r}, str(os.getpid())])\ntime.sleep(60)\n"
    parent = subprocess.Popen([sys.executable, "-c", script], cwd=tmp_path)
    deadline = time.monotonic() + 60
    children: list[str] = []
    while not children and time.monotonic() < deadline:
        children = Path(f"/proc/{parent.pid}/task/{parent.pid}/children").read_text().split()
        time.sleep(0.05)
    assert children, "the parent did not start its child"
    time.sleep(2.0)  # the child has imported l2m and is inside its 30 s sleep
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    deadline = time.monotonic() + 5
    while alive(children[0]) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not alive(children[0]), "the child outlived its killed parent"
