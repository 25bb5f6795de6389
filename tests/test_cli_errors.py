"""Every command, fed bad options and bad files: one ``error:`` line on stderr, exit code 2, nothing written."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from l2m.cli import main
from l2m.pipeline.stage import LOCK_NAME

BAD = "bad"  # placeholder in argv for the bad-input directory of a case


def _datasets(root: Path, walk_logs: Path) -> None:
    """A complete dataset, and datasets each made incomplete or inconsistent in one way (issue 24's cases)."""
    from l2m.pipeline.label import label
    from l2m.pipeline.labels.backproject import LabelConfig

    label(LabelConfig(), walk_logs, root / "complete", quiet=True)
    (root / "complete" / LOCK_NAME).unlink()
    manifest = json.loads((root / "complete" / "manifest.json").read_text())
    for name in ("incomplete", "twice", "extra", "rows"):
        shutil.copytree(root / "complete", root / name)
    (root / "incomplete" / "manifest.json").unlink()  # what a label run that failed on one log leaves
    twice = dict(manifest, files=[*manifest["files"], manifest["files"][0]])
    twice["num_rows"] += manifest["files"][0]["rows"]  # the total made to agree, as a hand edit would
    (root / "twice" / "manifest.json").write_text(json.dumps(twice))
    shutil.copy(root / "complete" / manifest["files"][0]["path"], root / "extra" / "data" / "shard-stray.parquet")
    (root / "rows" / "manifest.json").write_text(json.dumps(dict(manifest, num_rows=manifest["num_rows"] + 86)))


def _rl_run(root: Path) -> None:
    """A train-rl run directory whose newest checkpoint is cut in half."""
    from l2m.pipeline.rl.config import RLTrainConfig
    from l2m.pipeline.stage import recipe_of
    from l2m.pipeline.train_rl import CHECKPOINTS, CONFIG

    run = root / "rl-run"
    (run / CHECKPOINTS).mkdir(parents=True)
    (run / CONFIG).write_text(json.dumps(recipe_of(RLTrainConfig(n_envs=1, batch_size=128))))
    (run / CHECKPOINTS / "ppo_64_steps.zip").write_bytes(b"PK\x03\x04" + b"\0" * 100)


@pytest.fixture(scope="module")
def bad(tmp_path_factory, walk_logs) -> Path:
    """Bad files to point at: garbage with a plausible name, a directory of garbage logs, a fake dataset, a plain file."""
    root = tmp_path_factory.mktemp("bad")
    (root / "empty.pt").write_bytes(b"")
    (root / "train-run").mkdir()
    (root / "train-run" / "last.pt").write_bytes(b"")
    _datasets(root, walk_logs)
    _rl_run(root)
    (root / "garbage.mcap").write_bytes(b"this is not an MCAP file")
    (root / "garbage.pt").write_bytes(b"this is not a checkpoint")
    (root / "logs").mkdir()
    (root / "logs" / "garbage.mcap").write_bytes(b"\x89MCAP0\r\n but then nothing")
    (root / "dataset").mkdir()
    (root / "dataset" / "manifest.json").write_text("{not json")
    (root / "a-file").write_text("a plain file where a directory should be\n")
    return root


CASES = {
    "collect bad number": ["collect", "--walks-per-map", "x"],
    "collect zero walks and bad map spec": ["collect", "--walks-per-map", "0", "--maps", "5-1"],
    "collect bad resolution": ["collect", "--resolution", "9x"],
    "collect bad nested value": ["collect", "--walk-goal-min-distance", "-1"],
    "collect no workers": ["collect", "--workers", "0"],
    "collect bad ray address": ["collect", "--ray", "nowhere"],
    "collect unknown option": ["collect", "--frames-per-walk", "3"],
    "collect out is a file": ["collect", "--maps", "0", "--walks-per-map", "1", "--out", "bad/a-file"],
    "label missing logs": ["label", "--logs", "bad/missing"],
    "label garbage logs": ["label", "--logs", "bad/logs"],
    "label a file as logs": ["label", "--logs", "bad/garbage.mcap"],
    "label bad radius": ["label", "--logs", "bad/logs", "--navigable-radius", "-1"],
    "label floor above body": ["label", "--logs", "bad/logs", "--floor-tolerance", "2"],
    "label bad ray address": ["label", "--logs", "bad/logs", "--ray", "nowhere"],
    "train missing dataset": ["train", "--dataset", "bad/missing"],
    "train garbage dataset": ["train", "--dataset", "bad/dataset"],
    "train bad numbers": ["train", "--dataset", "bad/dataset", "--epochs", "0", "--lr", "-1"],
    "train not a number": ["train", "--dataset", "bad/dataset", "--lr", "fast"],
    "train bad arch and dtype": ["train", "--dataset", "bad/dataset", "--arch", "vgg", "--dtype", "fp8"],
    "train bad validation fraction": ["train", "--dataset", "bad/dataset", "--val-fraction", "1.5"],
    "train bad device": ["train", "--dataset", "bad/dataset", "--device", "tpu"],
    "evaluate bad resolution": ["evaluate", "--resolution", "9x", "--model", "bad/garbage.pt"],
    "evaluate bad map spec": ["evaluate", "--maps", "x"],
    "evaluate bad task": ["evaluate", "--tasks", "exploration,flying"],
    "evaluate bad agent": ["evaluate", "--exploration-agents", "ppo"],
    "evaluate bad budgets": ["evaluate", "--damage-budgets", "0,lots"],
    "evaluate zero runs": ["evaluate", "--runs", "0"],
    "evaluate bad device and ray address": ["evaluate", "--maps", "1000", "--device", "tpu", "--ray", "nowhere"],
    "evaluate missing model": ["evaluate", "--maps", "1000", "--model", "bad/missing.pt"],
    "evaluate garbage model": ["evaluate", "--maps", "1000", "--model", "bad/garbage.pt"],
    "evaluate no model": ["evaluate", "--maps", "1000"],
    "inspect missing": ["inspect", "bad/missing.mcap"],
    "inspect garbage": ["inspect", "bad/garbage.mcap"],
    "inspect garbage dataset": ["inspect", "bad/dataset"],
    "view nothing to view": ["view"],
    "view bad map spec": ["view", "--map", "x"],
    "view model without dataset": ["view", "--map", "0", "--model", "bad/garbage.pt"],
    "view missing dataset": ["view", "--dataset", "bad/missing"],
    "view garbage dataset": ["view", "--dataset", "bad/dataset"],
    "view garbage model": ["view", "--model", "bad/garbage.pt", "--dataset", "bad/dataset"],
    "view no frames": ["view", "--dataset", "bad/dataset", "--frames", "0"],
    "demo no workers": ["demo", "--workers", "0"],
    "demo out is a file": ["demo", "--out", "bad/a-file"],
    "play bad task": ["play", "--task", "flying", "--actions", "bad/a-file"],
    "play bad resolution": ["play", "--resolution", "9x", "--actions", "bad/a-file"],
    "play garbage actions": ["play", "--actions", "bad/a-file"],
    "play missing actions": ["play", "--actions", "bad/missing.txt"],
    "play bad live address": ["play", "--live", "localhost:http"],
    "play nothing to play with": ["play"],
    "evaluate live with workers": ["evaluate", "--maps", "1000", "--tasks", "exploration", "--exploration-agents", "random", "--live", "0", "--workers", "2"],
    "evaluate missing human": ["evaluate", "--maps", "1000", "--tasks", "exploration", "--exploration-agents", "random", "--human", "bad/missing"],
    "import-ros2 bad options": ["import-ros2", "bad/missing", "--resolution", "9x", "--walk-seconds", "0"],
    "import-ros2 missing bag": ["import-ros2", "bad/missing"],
    "import-ros2 a walk log as a bag": ["import-ros2", "bad/garbage.mcap"],
    "export-ros2 missing log": ["export-ros2", "bad/missing.mcap"],
    "export-ros2 garbage log": ["export-ros2", "bad/garbage.mcap"],
}
# Issue 24's cases, each with what its one line must say.
ISSUE_24 = {
    "collect huge map range": (["collect", "--maps", "0-99999999999"], "names 100,000,000,000 maps, more than 100,000"),
    "collect huge resolution": (["collect", "--resolution", "100000x100000"], "image must be 8x8 to 4096x4096 px"),
    "collect too many walks": (["collect", "--walks-per-map", "100000000"], "more than 10,000,000 walks"),
    "collect too long a walk": (["collect", "--walk-max-steps", "100000000"], "max_steps must be in [1, 10,000]"),
    "evaluate too many steps": (["evaluate", "--maps", "1000", "--exploration-steps", "100000000"], "must be <= 1,000,000"),
    "collect active with a 0-byte model": (["collect", "--maps", "0", "--walks-per-map", "1", "--policy", "active", "--model", "bad/empty.pt"], "empty.pt: empty file (0 bytes)"),
    "collect active with a garbage model": (["collect", "--maps", "0", "--walks-per-map", "1", "--policy", "active", "--model", "bad/garbage.pt"], "garbage.pt: not a readable checkpoint"),
    "evaluate a 0-byte model": (["evaluate", "--maps", "1000", "--model", "bad/empty.pt"], "empty.pt: empty file (0 bytes)"),
    "view a 0-byte model": (["view", "--model", "bad/empty.pt", "--dataset", "bad/complete"], "empty.pt: empty file (0 bytes)"),
    "train --resume a 0-byte checkpoint": (["train", "--dataset", "bad/complete", "--resume", "--out", "bad/train-run"], "last.pt: empty file (0 bytes)"),
    "train-rl --resume a truncated checkpoint": (["train-rl", "--n-envs", "1", "--batch-size", "128", "--resume", "--out", "bad/rl-run"], "ppo_64_steps.zip: not a readable PPO checkpoint"),
    "train an incomplete dataset": (["train", "--dataset", "bad/incomplete"], "incomplete dataset: no manifest.json"),
    "inspect an incomplete dataset": (["inspect", "bad/incomplete"], "incomplete dataset: no manifest.json"),
    "train a manifest listing a shard twice": (["train", "--dataset", "bad/twice"], "listed more than once"),
    "train a dataset with an unlisted shard": (["train", "--dataset", "bad/extra"], "data/shard-stray.parquet: not listed in the manifest"),
    "train a manifest with a wrong row total": (["train", "--dataset", "bad/rows"], "the listed shards hold"),
    "label a logs path that does not exist": (["label", "--logs", "bad/missing"], "missing: no such directory"),
    "evaluate into a file": (["evaluate", "--maps", "1000", "--tasks", "exploration", "--exploration-agents", "random", "--out", "bad/a-file"], "cannot write the output folder here"),
    "collect into a file": (["collect", "--maps", "0", "--walks-per-map", "1", "--out", "bad/a-file"], "cannot write the output folder here"),
}
CASES |= {name: argv for name, (argv, _) in ISSUE_24.items()}
WRITES = {"collect", "label", "train", "evaluate", "view", "demo", "play", "train-rl", "import-ros2", "export-ros2"}  # the commands with an --out


@pytest.mark.parametrize("argv", CASES.values(), ids=CASES.keys())
def test_bad_input_gives_one_error_line_exit_2_and_writes_nothing(argv, bad, tmp_path, capsys, request):
    argv = [a.replace(BAD, str(bad), 1) if a.startswith(BAD + "/") else a for a in argv]
    out = tmp_path / "out"
    if argv[0] in WRITES and "--out" not in argv:
        argv += ["--out", str(out)]
    before = {p: p.read_bytes() for p in bad.rglob("*") if p.is_file() and p.name != LOCK_NAME}
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2, err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and len(lines[0]) > len("error: ") + 10, err
    assert "Traceback" not in err
    assert not out.exists(), f"{argv[0]} wrote {sorted(out.rglob('*'))}"
    # An existing --out keeps its .lock (it only names the last holder); nothing else is added or changed.
    assert sorted(p for p in bad.rglob("*") if p.is_file() and p.name != LOCK_NAME) == sorted(before)
    assert all(p.read_bytes() == b for p, b in before.items())
    name = request.node.callspec.id
    if name in ISSUE_24:
        assert ISSUE_24[name][1] in lines[0], lines[0]


def test_a_rerun_with_another_recipe_is_one_error_line_and_overwrite_recomputes(tmp_path, capsys):
    args = ["collect", "--maps", "0", "--walks-per-map", "1", "--walks-per-file", "1", "--resolution", "32x24", "--quiet", "--out", str(tmp_path)]
    with pytest.raises(SystemExit) as exit_info:
        main(args)
    assert exit_info.value.code == 0
    log = tmp_path / "m0000-w0000-0000.mcap"
    first = log.read_bytes()
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_info:
        main([*args, "--walk-max-steps", "5"])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2
    assert err == f"error: {log}: recorded with walk.max_steps 80, this run has 5; use --overwrite or another --out\n"
    assert log.read_bytes() == first
    with pytest.raises(SystemExit) as exit_info:
        main([*args, "--walk-max-steps", "5", "--overwrite"])
    assert exit_info.value.code == 0 and log.read_bytes() != first
