"""export-lerobot: walk logs -> LeRobot's dataset layout (v2.1), checked against the format's documented schema with
pyarrow, read back with Hugging Face ``datasets``, and the actions against mcap's own reader.

LeRobot's reader is not used: lerobot 0.4.4 pins torch < 2.11, requires torchvision and datasets < 5,
none of which this project's constraints allow (torch 2.13.0 CPU, no torchvision, datasets 5.2).
"""

from __future__ import annotations

import io
import json
import subprocess
import sys

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from l2m.cli import main
from l2m.datasets import lerobot as LR
from l2m.datasets import topics as T
from l2m.datasets.encoding import depth_to_mm
from l2m.datasets.errors import LogError
from l2m.datasets.walk_log import WalkLogWriter, read_walks
from l2m.pipeline.export_lerobot import ExportError, LeRobotExportConfig, export_lerobot
from l2m.pipeline.stage import RecipeMismatch
from l2m.sim.camera import PinholeCamera
from l2m.sim.types import Feedback, Observation
from mcap.reader import make_reader
from PIL import Image

# v2.1's meta/info.json keys, and the columns every LeRobot episode file has (LeRobot's datasets/utils.py, v2.1)
INFO_KEYS = {"codebase_version", "robot_type", "total_episodes", "total_frames", "total_tasks", "total_videos", "total_chunks",
             "chunks_size", "fps", "splits", "data_path", "video_path", "features"}  # fmt: skip
ARROW = {"float32": pa.float32(), "int64": pa.int64()}
DEFAULT_FEATURES = {"timestamp": "float32", "frame_index": "int64", "episode_index": "int64", "index": "int64", "task_index": "int64"}


@pytest.fixture(scope="module")
def exported(walk_logs, tmp_path_factory):
    logs = sorted(walk_logs.glob("*.mcap"))
    out = tmp_path_factory.mktemp("lerobot") / "ds"
    report = export_lerobot(LeRobotExportConfig(), logs, out)
    return logs, out, report


def _episode_files(out, info):
    return [out / info["data_path"].format(episode_chunk=e // info["chunks_size"], episode_index=e) for e in range(info["total_episodes"])]


def test_the_layout_is_lerobots_v2_1(exported):
    logs, out, report = exported
    info = json.loads((out / "meta" / "info.json").read_text())
    assert set(info) == INFO_KEYS and info["codebase_version"] == "v2.1" and info["fps"] == 10 and info["total_videos"] == 0
    walks = [w for log in logs for w in read_walks(log) if any(f.action is not None for f in w.frames)]
    assert info["total_episodes"] == report["episodes"] == len(walks) and info["splits"] == {"train": f"0:{len(walks)}"}
    files = _episode_files(out, info)
    assert all(f.is_file() for f in files) and sorted(out.glob("data/*/*.parquet")) == sorted(files)
    for name, dtype in DEFAULT_FEATURES.items():
        assert info["features"][name] == {"dtype": dtype, "shape": [1], "names": None}
    episodes = [json.loads(line) for line in (out / "meta" / "episodes.jsonl").read_text().splitlines()]
    tasks = [json.loads(line) for line in (out / "meta" / "tasks.jsonl").read_text().splitlines()]
    stats = [json.loads(line) for line in (out / "meta" / "episodes_stats.jsonl").read_text().splitlines()]
    assert tasks == [{"task_index": 0, "task": LeRobotExportConfig().task}]
    card = (out / "README.md").read_text()
    assert "tags:\n- LeRobot\n" in card and "  data_files: data/*/*.parquet\n" in card
    assert [e["episode_index"] for e in episodes] == [s["episode_index"] for s in stats] == list(range(len(walks)))
    assert sum(e["length"] for e in episodes) == info["total_frames"] == report["frames"]
    first = 0
    for path, episode, stat, walk in zip(files, episodes, stats, walks):
        table = pq.read_table(path)
        assert set(table.column_names) == set(info["features"]) == set(stat["stats"])
        assert table.num_rows == episode["length"] == len(walk.frames) - 1  # the last frame has no action
        rows = table.to_pydict()
        assert rows["index"] == list(range(first, first + table.num_rows)) and set(rows["episode_index"]) == {episode["episode_index"]}
        assert rows["frame_index"] == list(range(table.num_rows)) and np.allclose(rows["timestamp"], np.arange(table.num_rows) / 10)
        for name, feature in info["features"].items():  # the schema the features promise
            if feature["dtype"] == "image":
                image = np.asarray(Image.open(io.BytesIO(rows[name][0]["bytes"])))
                assert image.reshape(*image.shape[:2], -1).shape == tuple(feature["shape"])
            else:
                arrow = table.schema.field(name).type
                (size,) = feature["shape"]
                assert (arrow == ARROW[feature["dtype"]]) if size == 1 else (arrow == pa.list_(ARROW[feature["dtype"]], size))
        rgb = np.stack([np.asarray(Image.open(io.BytesIO(r["bytes"]))) for r in rows[LR.RGB]]) / 255.0
        assert np.allclose(np.array(stat["stats"][LR.RGB]["mean"]).ravel(), rgb.mean(axis=(0, 1, 2)))
        assert stat["stats"]["action"]["count"] == [table.num_rows]
        first += table.num_rows


HF_READ = """
import json, sys
import numpy as np
from datasets import Image, load_dataset
ds = load_dataset("parquet", data_files=sorted(sys.argv[1:-1]), split="train")
rows = [ds[k] for k in json.loads(sys.argv[-1])]
np.savez("rows.npz", rgb=[np.asarray(r["observation.images.rgb"]) for r in rows], depth=[np.asarray(r["observation.images.depth"]) for r in rows],
         state=[r["observation.state"] for r in rows])
print(json.dumps({"images": [isinstance(ds.features[k], Image) for k in ("observation.images.rgb", "observation.images.depth")],
                  "actions": list(zip(ds["action"], ds["frame_index"]))}))
"""


def test_hf_datasets_reads_the_frames_and_the_actions_are_the_logs(exported, tmp_path):
    logs, out, _ = exported
    frames = [f for log in logs for w in read_walks(log) for f in w.frames if f.action is not None]
    picks = [0, len(frames) // 2, len(frames) - 1]
    files = [str(p) for p in out.glob("data/*/*.parquet")]
    # Outside the checkout's top level, where our datasets/ would shadow Hugging Face's.
    run = subprocess.run([sys.executable, "-c", HF_READ, *files, json.dumps(picks)], cwd=tmp_path, capture_output=True, text=True, timeout=240)
    assert run.returncode == 0, run.stderr
    read = json.loads(run.stdout)
    assert read["images"] == [True, True]
    logged = []  # (action, step) of every /agent/action, read by mcap's reader
    for log in logs:
        with open(log, "rb") as f:
            logged += [(json.loads(m.data)["action"], json.loads(m.data)["step"]) for _, _, m in make_reader(f).iter_messages(topics=[T.ACTION])]
    assert [tuple(a) for a in read["actions"]] == logged
    rows = np.load(tmp_path / "rows.npz")
    for k, frame in enumerate(frames[i] for i in picks):
        assert np.array_equal(rows["rgb"][k], frame.rgb)
        assert np.array_equal(rows["depth"][k], depth_to_mm(frame.depth))
        assert np.allclose(rows["state"][k], frame.pose, atol=1e-6)


def test_a_rerun_skips_another_recipe_is_refused_and_bad_input_writes_nothing(exported, tmp_path):
    logs, out, _ = exported
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file() and p.name != ".lock"}
    assert export_lerobot(LeRobotExportConfig(), logs, out)["skipped"]
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file() and p.name != ".lock"} == before  # the lock holds the pid
    with pytest.raises(RecipeMismatch, match="l2m_recipe|task|logs"):
        export_lerobot(LeRobotExportConfig(), logs[:1], out)
    fewer = tmp_path / "fewer"
    export_lerobot(LeRobotExportConfig(), logs[:2], fewer)
    again = export_lerobot(LeRobotExportConfig(overwrite=True), logs[:1], fewer)
    assert not again["skipped"] and len(list(fewer.glob("data/*/*.parquet"))) == again["episodes"]  # no stale episode left
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"not an mcap file")
    with pytest.raises(LogError, match="garbage.mcap"):
        export_lerobot(LeRobotExportConfig(), [logs[0], garbage], tmp_path / "bad")
    assert not (tmp_path / "bad" / "meta").exists() and not (tmp_path / "bad" / "data").exists()


@pytest.mark.parametrize("name", ["missing.mcap", "garbage.mcap"])
def test_the_command_refuses_bad_logs_in_one_line_and_writes_nothing(name, tmp_path, capsys):
    (tmp_path / "garbage.mcap").write_bytes(b"not an mcap file")
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exit_info:
        main(["export-lerobot", str(tmp_path / name), "--out", str(out)])
    lines = capsys.readouterr().err.splitlines()
    assert exit_info.value.code == 2 and len(lines) == 1 and lines[0].startswith("error: ") and name in lines[0]
    assert not out.exists()


def test_the_same_logs_give_the_same_bytes(exported, tmp_path):
    logs, out, _ = exported
    again = tmp_path / "again"
    export_lerobot(LeRobotExportConfig(), logs, again)
    files = sorted(p.relative_to(out) for p in out.rglob("*") if p.is_file() and p.name != ".lock")
    assert files == sorted(p.relative_to(again) for p in again.rglob("*") if p.is_file() and p.name != ".lock")
    assert all((out / f).read_bytes() == (again / f).read_bytes() for f in files)


def test_a_log_without_actions_is_refused_before_anything_is_written(tmp_path):
    """A robot's log (import-ros2) has no discrete actions: no episode to export."""
    log = tmp_path / "robot.mcap"
    with WalkLogWriter(log, camera=PinholeCamera(32, 24), map_seed=0, config={}, ground_truth=False) as writer:
        writer.begin_walk(0)
        for step in range(3):
            obs = Observation(np.zeros((24, 32, 3), np.uint8), np.full((24, 32), 2.0, np.float32), (0.1 * step, 0.0, 0.0))
            writer.write_frame(step, obs, Feedback(0.0, False, 100.0), None, None, last=step == 2)
    with pytest.raises(ExportError, match="robot.mcap: no walk has an action"):
        export_lerobot(LeRobotExportConfig(), [log], tmp_path / "out")
    assert not (tmp_path / "out").exists()
