"""One writer per output folder (pipeline/stage.py: output_lock), and the recipe checked again when a unit's result is written."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from l2m.pipeline.stage import (
    LOCK_NAME,
    OutputLocked,
    OutputUnwritable,
    RecipeMismatch,
    check_unchanged,
    locks_output,
    output_lock,
    run_stage,
    unit_output,
)

ROOT = Path(__file__).resolve().parents[1]
HOLD = "import sys, time\nfrom l2m.pipeline.stage import output_lock\nwith output_lock(sys.argv[1]):\n    print('held', flush=True)\n    time.sleep(60)\n"


def _holder(folder: Path) -> subprocess.Popen:
    """Another process holding the lock on ``folder`` (until killed)."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_a_second_run_into_a_locked_folder_fails_at_once_naming_the_folder_and_the_holder(tmp_path):
    holder = _holder(tmp_path / "out")
    try:
        start = time.perf_counter()
        with pytest.raises(OutputLocked) as err:
            with output_lock(tmp_path / "out"):
                pass
        assert time.perf_counter() - start < 1.0
        assert str(err.value).startswith(f"{tmp_path / 'out'}: another run (pid {holder.pid}) is writing into this folder")
    finally:
        holder.kill()
        holder.wait()
    # SIGKILL dropped the lock with the process: the .lock file left behind blocks nothing.
    assert (tmp_path / "out" / LOCK_NAME).exists()
    with output_lock(tmp_path / "out"):
        assert (tmp_path / "out" / LOCK_NAME).read_text() == f"{os.getpid()}\n"


def test_the_lock_is_reentrant_within_a_process_and_per_folder(tmp_path):
    with output_lock(tmp_path / "a"):
        with output_lock(tmp_path / "a"), output_lock(tmp_path / "a" / "b"):  # a loop's label and train into its own folders
            (tmp_path / "a" / "b" / "x").write_text("x")
        with output_lock(tmp_path / "a"):
            pass
    holder = _holder(tmp_path / "a")  # released: another process takes it
    holder.kill()
    holder.wait()


def test_a_run_that_wrote_nothing_leaves_no_folder_and_an_unwritable_one_is_one_line(tmp_path):
    with pytest.raises(ValueError):
        with output_lock(tmp_path / "new" / "out"):
            raise ValueError("failed before its first output")
    assert not (tmp_path / "new").exists()
    (tmp_path / "file").write_text("")
    with pytest.raises(OutputUnwritable, match="cannot write the output folder here"):
        with output_lock(tmp_path / "file"):
            pass


def test_locks_output_binds_the_named_argument(tmp_path):
    @locks_output("out")
    def stage(config, out, *, flag=False):
        return (Path(out) / LOCK_NAME).read_text()

    assert stage(None, out=tmp_path / "o") == f"{os.getpid()}\n"
    holder = _holder(tmp_path / "o")
    try:
        with pytest.raises(OutputLocked):
            stage(None, tmp_path / "o")
    finally:
        holder.kill()
        holder.wait()


def test_run_stage_holds_the_folder_from_the_first_recipe_check_to_the_end_of_its_block(tmp_path):
    out = tmp_path / "out"
    holders_seen = []

    def stored(unit: int) -> None:  # the recipe check: the folder is already this run's
        holders_seen.append((out / LOCK_NAME).read_text())

    def unit_fn(unit: int) -> int:
        (out / f"{unit}.txt").write_text(str(unit))
        return unit

    with run_stage(unit_fn, [1, 2], out_dir=out, stored=stored) as done:
        assert done.results == [1, 2] and holders_seen == [f"{os.getpid()}\n"] * 2
        # what the stage writes from the results (its report) is written while no other run can start
        other = subprocess.run([sys.executable, "-c", HOLD, str(out)], capture_output=True, text=True, timeout=60)
        assert other.returncode != 0 and f"OutputLocked: {out}: another run (pid {os.getpid()})" in other.stderr
    holder = _holder(out)  # the block is over: the folder is free
    holder.kill()
    holder.wait()


def _read(path: Path):
    return json.loads(path.read_text()).get("recipe")


def test_a_result_written_meanwhile_with_another_recipe_is_not_replaced(tmp_path):
    path = tmp_path / "unit.json"
    with unit_output(path, _read, {"seed": 0}, overwrite=False) as tmp:
        tmp.write_text(json.dumps({"recipe": {"seed": 0}, "value": 1}))
    # Another run (without the lock: another machine on an NFS mount without locking) writes seed 1 meanwhile.
    path.write_text(json.dumps({"recipe": {"seed": 1}, "value": 2}))
    with pytest.raises(RecipeMismatch, match=r"unit.json: recorded with seed 1, this run has 0 \(written by another run while this one ran\)"):
        with unit_output(path, _read, {"seed": 0}, overwrite=False) as tmp:
            tmp.write_text(json.dumps({"recipe": {"seed": 0}, "value": 3}))
    assert json.loads(path.read_text())["value"] == 2 and not list(tmp_path.glob("*.tmp"))
    check_unchanged(path, _read, {"seed": 1}, overwrite=False)  # the same recipe: replacing it is fine
    check_unchanged(path, _read, {"seed": 0}, overwrite=True)  # --overwrite replaces whatever is there


def test_evaluate_run_unit_refuses_to_overwrite_a_result_of_another_recipe(tmp_path):
    from l2m.pipeline.evaluate import EvalConfig, plan_units, run_unit

    config = EvalConfig(maps="1000", tasks=("exploration",), exploration_agents=("random",), runs=1, exploration_steps=5, replays=False)
    (unit,) = plan_units(config, None, tmp_path)
    other = dict(unit.recipe, config=dict(unit.recipe["config"], seed=99))
    unit.result_path().parent.mkdir(parents=True)
    unit.result_path().write_text(json.dumps({"recipe": other, "coverage": -1}))
    with pytest.raises(RecipeMismatch, match="recorded with config.seed 99"):
        run_unit(unit)
    assert json.loads(unit.result_path().read_text())["coverage"] == -1


def test_two_collects_into_one_folder_the_second_fails_at_once(tmp_path):
    out = tmp_path / "logs"
    cli = [sys.executable, str(ROOT / "cli.py"), "collect", "--maps", "0-29", "--walks-per-map", "10", "--walks-per-file", "1",
           "--resolution", "32x24", "--quiet", "--out", str(out)]
    first = subprocess.Popen([*cli, "--seed", "0"], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not (out / LOCK_NAME).is_file() or not (out / LOCK_NAME).read_text().strip():
            assert time.monotonic() < deadline and first.poll() is None, "the first collect did not start"
            time.sleep(0.05)
        second = subprocess.run([*cli, "--seed", "1"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    finally:
        first.send_signal(signal.SIGTERM)
        _, first_err = first.communicate(timeout=60)
    assert second.returncode == 2
    assert second.stderr == f"error: {out}: another run (pid {first.pid}) is writing into this folder; wait for it to finish or use another --out\n"
    if first.returncode == 0:  # an idle machine finishes the first collect before the second has started and failed
        return
    # SIGTERM: the first one stops as on Ctrl-C, in one line, exit 128 + 15; what it finished has its own recipe.
    assert first.returncode == 128 + signal.SIGTERM
    assert first_err.strip().splitlines() == ["interrupted (SIGTERM): what was complete is saved; run the same command again to resume"]
    assert not list(out.glob("*.tmp"))
