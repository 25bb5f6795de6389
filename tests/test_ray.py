"""Stages as Ray tasks: the bytes of local processes, failures reported by name, Ctrl-C cancels.

One local Ray instance (2 CPUs, no dashboard, a small object store) serves the
whole module: it is started by the executor's own ``ray_connection("local")``,
so ``--ray local`` inside this process joins it instead of starting another.
"""

from __future__ import annotations

import contextlib
import dataclasses
import ipaddress
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from processes import alive

ray = pytest.importorskip("ray", reason="Ray is an optional extra: pip install '.[ray]'")

from l2m.pipeline.collect import CollectConfig, CollectError, collect  # noqa: E402
from l2m.pipeline.evaluate import EvalConfig, evaluate  # noqa: E402
from l2m.pipeline.executor import UnitFailure, run_units  # noqa: E402
from l2m.pipeline.ray_executor import ray_connection  # noqa: E402
from l2m.cli import main  # noqa: E402
from l2m.errors import ConfigError  # noqa: E402


def run_cli(argv: list[str], capsys) -> tuple[int, list[str]]:
    """The command line in this process (so ``--ray local`` joins the module's instance): exit code, ``error:`` lines.

    Ray forwards its workers' logs to this process's output too; only the ``error:`` lines are the command's.
    """
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    captured = capsys.readouterr()
    return exit_info.value.code, [line for line in (captured.out + captured.err).splitlines() if line.startswith("error:")]


def _descendants(*roots: int) -> set[int]:
    """Every live descendant of the processes ``roots`` (read from /proc)."""
    parents: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (FileNotFoundError, ProcessLookupError, IndexError):
            continue
        parents.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    found, todo = set(), list(roots)
    while todo:
        for child in parents.get(todo.pop(), []):
            found.add(child)
            todo.append(child)
    return found


def _wait_until_dead(pids: set[int], seconds: float) -> set[int]:
    deadline = time.monotonic() + seconds
    while any(alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    return {p for p in pids if alive(p)}


@pytest.fixture(scope="module")
def ray_instance():
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    before = _descendants(os.getpid())
    with ray_connection("local", num_cpus=2, object_store_memory=80 * 2**20):
        ray_roots = _descendants(os.getpid()) - before  # Ray's GCS server, raylet, ...: the workers are theirs
        ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import a test module
        yield
        ray_processes = ray_roots | _descendants(*ray_roots)
    assert len(ray_roots) >= 2, "expected Ray's GCS server and raylet among this process's children"

    assert not _wait_until_dead(ray_processes, 30), "a Ray process outlived ray.shutdown()"


def _files(root: Path, pattern: str) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob(pattern))}


def test_collect_and_label_with_ray_local_give_the_bytes_of_two_workers(ray_instance, tmp_path, capsys):
    collect_args = ["collect", "--maps", "0-1", "--walks-per-map", "4", "--walks-per-file", "2", "--resolution", "64x48", "--quiet"]
    outputs = {}
    for mode, execution in (("workers", ["--workers", "2"]), ("ray", ["--ray", "local"])):
        logs, dataset = tmp_path / mode / "logs", tmp_path / mode / "dataset"
        assert run_cli([*collect_args, "--out", str(logs), *execution], capsys) == (0, [])
        assert run_cli(["label", "--logs", str(logs), "--out", str(dataset), "--quiet", *execution], capsys) == (0, [])
        outputs[mode] = (_files(logs, "*.mcap"), _files(dataset, "*.parquet"), (dataset / "manifest.json").read_bytes())
    logs, shards, _ = outputs["workers"]
    assert len(logs) == 4 and len(shards) == 4
    assert outputs["ray"] == outputs["workers"]


def test_evaluate_on_ray_gives_the_bytes_of_one_process(ray_instance, tmp_path):
    import torch
    from l2m.models.inference import CHECKPOINT_FORMAT
    from l2m.models.unet import build_model

    model = tmp_path / "tiny.pt"
    torch.manual_seed(0)
    torch.save({"format": CHECKPOINT_FORMAT, "arch": "unet-small", "input_size": [64, 48], "model": build_model("unet-small").state_dict(), "epoch": 0}, model)
    config = EvalConfig(
        maps="1000", runs=2, exploration_agents=("frontier", "frontier+affordance"), navigation_agents=("nav+affordance",),
        exploration_steps=20, navigation_steps=20, coverage_every=5, segmentation_frames=3, resolution="64x48", costmap_every=5, device="cpu",
    )
    evaluate(config, model, tmp_path / "local", quiet=True)
    evaluate(dataclasses.replace(config, ray="local"), model, tmp_path / "ray", quiet=True)
    local, on_ray = tmp_path / "local", tmp_path / "ray"
    for pattern in ("*.json", "*.mcap", "report.md"):
        expected = _files(local, pattern)
        assert expected and _files(on_ray, pattern) == expected, pattern


def _flaky(unit: tuple[str, str]) -> str:
    """Appends a line per attempt to ``DIR/NAME.attempts``; "flaky" fails its first attempt, "bad" and "refused" every one."""
    name, folder = unit
    attempts = Path(folder) / f"{name}.attempts"
    with attempts.open("a") as f:
        f.write("x\n")
    n = len(attempts.read_text().splitlines())
    if name == "bad" or (name == "flaky" and n == 1):
        raise RuntimeError(f"{name} fails on attempt {n}")
    if name == "refused":  # bad input: running it again cannot help
        raise ConfigError(f"{name} on attempt {n}")
    return f"{name} done"


def test_a_failing_task_is_retried_then_reported_while_the_others_finish(ray_instance, tmp_path):
    units = [(name, str(tmp_path)) for name in ("a", "flaky", "bad", "b")]
    results = {unit[0]: result for unit, result in run_units(_flaky, units, ray="local", retries=2)}
    assert results["a"] == "a done" and results["b"] == "b done"
    assert results["flaky"] == "flaky done"
    assert results["bad"] == UnitFailure("RuntimeError: bad fails on attempt 3", attempts=3)
    attempts = {name: len((tmp_path / f"{name}.attempts").read_text().splitlines()) for name in ("a", "flaky", "bad", "b")}
    assert attempts == {"a": 1, "flaky": 2, "bad": 3, "b": 1}


def test_a_task_failing_with_an_l2m_error_is_not_retried(ray_instance, tmp_path):
    units = [(name, str(tmp_path)) for name in ("refused", "a")]
    results = {unit[0]: result for unit, result in run_units(_flaky, units, ray="local", retries=2)}
    assert results == {"a": "a done", "refused": UnitFailure("ConfigError: refused on attempt 1", attempts=1)}
    assert (tmp_path / "refused.attempts").read_text() == "x\n"


def test_a_collect_unit_that_keeps_failing_is_named_and_a_rerun_does_only_it(ray_instance, tmp_path, capsys):
    config = CollectConfig(maps="0", walks_per_map=6, walks_per_file=2, resolution="64x48", ray="local")
    blocked = tmp_path / "m0000-w0002-0003.mcap"
    blocked.mkdir()  # a directory where the log goes: its rename fails on every attempt
    with pytest.raises(CollectError, match=rf"^1 of 3 files failed after retries .*: {tmp_path / blocked.name}: IsADirectoryError"):
        collect(config, tmp_path, quiet=True)
    report = json.loads((tmp_path / "collect.json").read_text())
    assert [f["file"] for f in report["failed"]] == [blocked.name]
    assert report["failed"][0]["error"].startswith("IsADirectoryError") and report["failed"][0]["attempts"] == 3
    assert report["files_written"] == 2 and sorted(p.name for p in tmp_path.glob("*.mcap") if p.is_file()) == [
        "m0000-w0000-0001.mcap",
        "m0000-w0004-0005.mcap",
    ]
    code, errors = run_cli(["collect", "--maps", "0", "--walks-per-map", "6", "--walks-per-file", "2", "--resolution", "64x48",
                            "--quiet", "--ray", "local", "--out", str(tmp_path)], capsys)
    assert code == 2 and len(errors) == 1, errors
    assert errors[0].startswith("error: 1 of 3 files failed after retries") and blocked.name in errors[0]

    blocked.rmdir()
    written = {p: p.stat().st_mtime_ns for p in tmp_path.glob("*.mcap")}
    report = collect(config, tmp_path, quiet=True)
    assert (report["files_skipped"], report["files_written"], report["failed"]) == (2, 1, [])
    assert blocked.is_file() and all(p.stat().st_mtime_ns == t for p, t in written.items())


_SLEEPY_RUN = """
import os, sys, time
from pathlib import Path
from l2m.pipeline.executor import run_units
from l2m.pipeline.signals import Interrupted, exit_code, on_stop_signals

def sleepy(unit):  # defined in __main__, so Ray's workers get it by value
    n, folder = unit
    (Path(folder) / f"started-{n}").write_text(str(os.getpid()))
    time.sleep(60)
    (Path(folder) / f"done-{n}").write_text("")
    return n

try:
    with on_stop_signals():  # as the command line runs every stage
        list(run_units(sleepy, [(n, sys.argv[1]) for n in range(4)], workers=2, ray="local"))
except Interrupted as exc:
    print("interrupted", exc, flush=True)
    sys.exit(exit_code(exc))
"""


def _sleepy_driver(folder: Path) -> subprocess.Popen:
    """A driver of its own, as a user runs it, with its own local Ray instance of 2 CPUs, once both CPUs run a task."""
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    proc = subprocess.Popen([sys.executable, "-c", _SLEEPY_RUN, str(folder)], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 120
    while len(list(folder.glob("started-*"))) < 2 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert len(list(folder.glob("started-*"))) == 2, "two tasks run on the 2 CPUs, two wait"
    return proc


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_stop_signal_cancels_the_tasks_and_shuts_the_local_instance_down(tmp_path, signum):
    proc = _sleepy_driver(tmp_path)
    try:
        ray_processes = _descendants(proc.pid)  # GCS server, raylet, agents, workers
        proc.send_signal(signum)  # SIGINT: what Ctrl-C sends; SIGTERM: what a scheduler or `timeout` sends
        out, _ = proc.communicate(timeout=50)  # well before the tasks' 60 s sleep ends
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 128 + signum and f"interrupted {signal.Signals(signum).name}".encode() in out, out.decode(errors="replace")[-2000:]
    running = {int(p.read_text()) for p in tmp_path.glob("started-*")}
    assert not _wait_until_dead(running, 30), "a cancelled task's worker is still running"
    assert not _wait_until_dead(ray_processes, 30), "a process of the local Ray instance outlived its driver"
    time.sleep(2.0)  # a queued task that was not cancelled would start now
    assert len(list(tmp_path.glob("started-*"))) == 2 and not list(tmp_path.glob("done-*"))


def _listening(pids: set[int]) -> set[tuple[str, int]]:
    """(address, port) of every TCP socket in LISTEN state that one of ``pids`` holds (from /proc).

    An IPv4 address that an IPv6 socket listens on (``::ffff:127.0.0.1``, as gRPC binds) is given as IPv4.
    """
    inodes = {}
    for name in ("tcp", "tcp6"):
        for line in Path(f"/proc/net/{name}").read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] == "0A":  # LISTEN
                address, port = fields[1].split(":")
                raw = bytes.fromhex(address)
                # /proc prints each 32-bit word in host (little-endian) order
                ip = ipaddress.ip_address(b"".join(raw[i : i + 4][::-1] for i in range(0, len(raw), 4)))
                inodes[fields[9]] = (str(getattr(ip, "ipv4_mapped", None) or ip), int(port, 16))
    found = set()
    for pid in pids:
        for fd in Path(f"/proc/{pid}/fd").glob("*"):
            with contextlib.suppress(OSError):
                target = os.readlink(fd)
                if target.startswith("socket:[") and target[8:-1] in inodes:
                    found.add(inodes[target[8:-1]])
    return found


def _assert_loopback_only(pids: set[int]) -> None:
    sockets = _listening(pids)
    assert len(sockets) >= 3, f"GCS, raylet and a core worker listen: {sorted(sockets)}"
    exposed = sorted((ip, port) for ip, port in sockets if not ipaddress.ip_address(ip).is_loopback)
    assert not exposed, f"listening beyond loopback: {exposed}"


def test_a_local_instance_listens_on_loopback_only(tmp_path):
    proc = _sleepy_driver(tmp_path)  # its workers run a task each
    try:
        _assert_loopback_only({proc.pid} | _descendants(proc.pid))
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=50)


def _pid() -> int:
    return os.getpid()


def test_a_local_instance_started_after_ray_was_imported_listens_on_loopback_only(ray_instance):
    # This module imported ray before the executor started the instance: Ray had read its settings already.
    assert ray.get(ray.remote(_pid).remote()) != os.getpid()  # a worker runs
    _assert_loopback_only({os.getpid()} | _descendants(os.getpid()))
    assert os.environ.get("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER") is None, "the setting is put back after start-up"
