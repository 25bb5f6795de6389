"""Chaos: kill -9 at random (seeded) points of collect, label, train and evaluate, re-run, compare with an uninterrupted run.

Then a full disk and a read-only mount, on a small tmpfs in a mount namespace of
its own, where the machine allows it: each write failure is one line naming the
output file, exit 2, no traceback.

Every run that is killed, and every command on a small disk, is a child forked
from this process (it has imported everything already): what a kill -9 does to
a stage does not depend on how its process started, and an interpreter start
per run is most of what a command-line run costs on a loaded machine.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from l2m.cli import main
from l2m.pipeline.collect import CollectConfig, collect
from l2m.pipeline.evaluate import EvalConfig, evaluate
from l2m.pipeline.label import label
from l2m.pipeline.labels.backproject import LabelConfig
from l2m.pipeline.stage import LOCK_NAME
from l2m.pipeline.train import train
from l2m.pipeline.train_config import TrainConfig
from l2m.pipeline.train_log import TENSORBOARD

FORK = mp.get_context("fork")
SEED = 24  # of the kill points: the same points on every run
KILL_FROM, KILL_TO = 0.3, 0.8  # a kill point's range, as a share of the stage's uninterrupted wall time
# The reports hold wall-clock timings; every other file must be the same bytes.
TIMED = {"collect.json", "label.json", "train.json", LOCK_NAME}

TRAIN = ["--epochs", "2", "--batch-size", "8", "--lr", "3e-3", "--workers", "1", "--threads", "1"]
EVALUATE = ["--maps", "1000", "--tasks", "exploration", "--exploration-agents", "random,frontier", "--runs", "2",
            "--exploration-steps", "30", "--resolution", "32x24", "--threads", "1"]


def _run_in_process(stage: str, inputs: Path | None, out: Path) -> None:
    """``stage`` as the command line with these options runs it (``inputs``: the previous stage's output)."""
    if stage == "collect":  # 3 maps: train holds one out for validation
        collect(CollectConfig(maps="0-2", walks_per_map=2, walks_per_file=1, resolution="32x24"), out, quiet=True)
    elif stage == "label":
        label(LabelConfig(), inputs, out, quiet=True)
    elif stage == "train":
        train(TrainConfig(epochs=2, batch_size=8, lr=3e-3, workers=1, threads=1, resume=True), inputs, out, quiet=True)
    else:
        config = EvalConfig(maps="1000", tasks=("exploration",), exploration_agents=("random", "frontier"), runs=2,
                            exploration_steps=30, resolution="32x24", threads=1)
        evaluate(config, None, out, quiet=True)


STAGES = ("collect", "label", "train", "evaluate")
INPUT_OF = {"label": "collect", "train": "label"}


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict[str, tuple[Path, float]]:
    """Each stage run once uninterrupted, in this process: {stage: (its output folder, its wall time [s])}."""
    root = tmp_path_factory.mktemp("reference")
    timed = {}
    for stage in STAGES:
        start = time.perf_counter()
        _run_in_process(stage, root / INPUT_OF[stage] if stage in INPUT_OF else None, root / stage)
        timed[stage] = (root / stage, time.perf_counter() - start)
    return timed


def _files(root: Path) -> dict[str, bytes]:
    # TensorBoard's event files carry wall times in their names and records by design; train's own bytes are checked.
    return {
        str(p.relative_to(root)): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name not in TIMED and TENSORBOARD not in p.relative_to(root).parts[:1]
    }


def _holds_lock(out: Path, pid: int) -> bool:
    try:
        return (out / LOCK_NAME).read_text().strip() == str(pid)
    except OSError:
        return False


def _kill_at_random_points(reference: dict, root: Path) -> None:
    """Run every stage into ``root/STAGE`` in a child of its own, side by side, and SIGKILL each at a seeded
    random point of its work, counted from when it holds its folder: 30-80 % of its uninterrupted wall time,
    which held first calls (imports, a first forward pass) and had the cores to itself, so the point falls
    inside the work of a child that shares them with the three others."""
    runs = {}
    for stage in STAGES:
        inputs = reference[INPUT_OF[stage]][0] if stage in INPUT_OF else None
        child = FORK.Process(target=_run_in_process, args=(stage, inputs, root / stage), daemon=True)
        child.start()
        fraction = np.random.default_rng([SEED, STAGES.index(stage)]).uniform(KILL_FROM, KILL_TO)
        runs[stage] = (child, fraction * reference[stage][1])
    started: dict[str, float] = {}
    deadline = time.monotonic() + 60
    while runs:
        now = time.monotonic()
        for stage, (child, delay) in list(runs.items()):
            if stage not in started and (_holds_lock(root / stage, child.pid) or not child.is_alive() or now > deadline):
                started[stage] = now
            if stage in started and now >= started[stage] + delay:
                if child.is_alive():
                    os.kill(child.pid, signal.SIGKILL)
                child.join(timeout=30)
                del runs[stage]
        time.sleep(0.005)


def test_kill_9_at_random_points_then_a_rerun_gives_the_bytes_of_an_uninterrupted_run(reference, tmp_path):
    _kill_at_random_points(reference, tmp_path)
    for stage in STAGES:
        # The re-run in this process: what the killed run kept plus what it redoes.
        _run_in_process(stage, reference[INPUT_OF[stage]][0] if stage in INPUT_OF else None, tmp_path / stage)
        expected, got = _files(reference[stage][0]), _files(tmp_path / stage)
        assert sorted(got) == sorted(expected), stage
        assert [name for name in expected if got[name] != expected[name]] == [], stage


# -- a full disk and a read-only mount ------------------------------------------------------------------

CLONE_NEWNS, CLONE_NEWUSER = 0x00020000, 0x10000000  # <sched.h>
MS_RDONLY, MS_REC, MS_PRIVATE = 0x1, 0x4000, 0x40000  # <sys/mount.h>
NO_MOUNT = 97  # the child's exit status when it cannot mount the tmpfs


def _mount_private_tmpfs(mount: Path, options: str) -> str | None:
    """In this (forked, so single-threaded) process: a mount namespace of its own with a tmpfs at ``mount``.

    As root, a mount namespace; else a user namespace too, where this user is root.
    None when mounted, else why not.
    """
    libc = ctypes.CDLL(None, use_errno=True)
    uid, gid = os.getuid(), os.getgid()
    if libc.unshare(CLONE_NEWNS) != 0:
        if libc.unshare(CLONE_NEWUSER | CLONE_NEWNS) != 0:
            return f"unshare: {os.strerror(ctypes.get_errno())}"
        Path("/proc/self/setgroups").write_text("deny")
        Path("/proc/self/uid_map").write_text(f"0 {uid} 1")
        Path("/proc/self/gid_map").write_text(f"0 {gid} 1")
    if libc.mount(b"none", b"/", None, MS_REC | MS_PRIVATE, None) != 0:  # nothing below propagates to this test's namespace
        return f"mount --make-rprivate /: {os.strerror(ctypes.get_errno())}"
    flags = MS_RDONLY if "ro" in options.split(",") else 0
    data = ",".join(o for o in options.split(",") if o != "ro")
    if libc.mount(b"tmpfs", str(mount).encode(), b"tmpfs", flags, data.encode()) != 0:
        return f"mount -t tmpfs -o {options}: {os.strerror(ctypes.get_errno())}"
    return None


def _command_on_tmpfs(mount: Path, options: str, argv: list[str], stderr: Path) -> None:
    """The forked child: mount the tmpfs, run the command line ``argv`` with its stderr into ``stderr``, exit with its status."""
    why = _mount_private_tmpfs(mount, options)
    err = open(stderr, "w", buffering=1)  # noqa: SIM115 - the child's stderr until it exits
    os.dup2(err.fileno(), 2)
    sys.stderr = err
    if why is not None:
        err.write(why)
        os._exit(NO_MOUNT)
    main([*argv, "--quiet"])  # exits with the command's status: SystemExit ends the child with it


def _in_tmpfs(mount: Path, options: str, argv: list[str]) -> tuple[int, str]:
    """The command line ``argv`` on a tmpfs at ``mount`` with ``options``: (exit status, stderr); skipped where no mount is allowed."""
    mount.mkdir(parents=True, exist_ok=True)
    stderr = mount.parent / f"{mount.name}.stderr"
    child = FORK.Process(target=_command_on_tmpfs, args=(mount, options, argv, stderr))
    child.start()
    child.join(timeout=300)
    if child.is_alive():
        os.kill(child.pid, signal.SIGKILL)
        pytest.fail(f"{argv[0]} on a small tmpfs still runs after 300 s")
    if child.exitcode == NO_MOUNT:
        pytest.skip(f"cannot mount a tmpfs in a private mount namespace here: {stderr.read_text()[:200]}")
    return child.exitcode, stderr.read_text()


def _one_error_line(result: tuple[int, str]) -> str:
    code, stderr = result
    assert code == 2, stderr
    assert "Traceback" not in stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), stderr
    return lines[0]


def test_label_on_a_full_disk_names_the_shard_it_could_not_write(reference, tmp_path):
    mount = tmp_path / "disk"
    line = _one_error_line(_in_tmpfs(mount, "size=16k", ["label", "--logs", str(reference["collect"][0]), "--out", str(mount / "dataset")]))
    assert f"{mount / 'dataset' / 'data'}/shard-m0000-w0000-0000.parquet: cannot write (" in line and "No space left on device" in line, line


def test_train_on_a_full_disk_names_the_checkpoint_it_could_not_write(reference, tmp_path):
    mount = tmp_path / "disk"
    line = _one_error_line(_in_tmpfs(mount, "size=64k", ["train", "--dataset", str(reference["label"][0]), *TRAIN, "--out", str(mount / "run")]))
    assert "cannot write (No space left on device)" in line and (f"{mount / 'run'}/last.pt" in line or f"{mount / 'run'}/best.pt" in line), line


def test_evaluate_into_a_read_only_mount_is_one_line_before_any_unit(tmp_path):
    mount = tmp_path / "ro"
    line = _one_error_line(_in_tmpfs(mount, "ro,size=16k", ["evaluate", *EVALUATE, "--out", str(mount / "eval")]))
    assert line == f"error: {mount / 'eval'}: cannot write the output folder here (Read-only file system)", line
