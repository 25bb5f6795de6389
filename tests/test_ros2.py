"""import-ros2 and export-ros2: bags written by another library, the round trip through label, resumption, bad input.

The test bags are written with mcap-ros2-support (``tests/ros2_bags.py``);
import-ros2 reads with rosbags. Our exported bags are read back with
mcap-ros2-support's decoder too.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

pytest.importorskip("rosbags")
pytest.importorskip("mcap_ros2")

import pyarrow.parquet as pq  # noqa: E402
from l2m.cli import main  # noqa: E402
from l2m.datasets.walk_log import read_walks  # noqa: E402
from l2m.pipeline.label import label  # noqa: E402
from l2m.pipeline.labels.backproject import LabelConfig  # noqa: E402
from l2m.pipeline.views.label_frames import render_label_frames  # noqa: E402
from ros2_bags import Scene, import_args, write_bag  # noqa: E402


def run(argv: list[str], capsys) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as exit_info:
        main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return exit_info.value.code, out, err


@pytest.fixture(scope="module")
def robot_bag(tmp_path_factory) -> Path:
    return write_bag(tmp_path_factory.mktemp("bags") / "robot.mcap")


def test_a_bag_written_by_another_library_imports_with_its_camera_mount_and_poses(robot_bag, tmp_path, capsys):
    scene = Scene()
    code, out, err = run(import_args(robot_bag, tmp_path), capsys)
    assert code == 0, err
    assert "imported 24 frames of 2 walks" in out and "1 bumps" in out
    walks = list(read_walks(tmp_path / "robot.mcap", ground_truth=True))
    assert [len(w.frames) for w in walks] == [12, 12]  # the second /goal_pose starts a walk at frame 12
    cam = walks[0].camera
    # K: scaled by 1/3, the principal point moved into the contract's pixel convention (+0.5)
    assert (cam.fx, cam.fy) == pytest.approx((scene.fx / 3, scene.fy / 3))
    assert (cam.cx, cam.cy) == pytest.approx(((scene.cx + 0.5) / 3, (scene.cy + 0.5) / 3))
    assert (cam.mount_x, cam.mount_height, cam.roll, cam.yaw) == pytest.approx((0.1, 0.3, 0.0, 0.0), abs=1e-9)
    assert cam.pitch == pytest.approx(math.radians(scene.pitch_deg), abs=1e-9)
    frames = [f for w in walks for f in w.frames]
    for i, frame in enumerate(frames):
        assert frame.log_time_ns == scene.frame_ns(i)  # the colour image's header.stamp
        assert frame.pose == pytest.approx(scene.pose(scene.frame_ns(i)), abs=1e-9)  # /tf at 35 Hz, interpolated
        assert frame.gt_navigability is None and frame.true_pose is None  # a robot's log has no ground truth
    assert [f.feedback.bump for f in frames].index(True) == 20
    # every floor pixel of the depth (Z along the optical axis in the bag) lifts onto the floor through the mount
    depth = frames[5].depth
    points = cam.to_world(cam.lift_image(depth), frames[5].pose)
    floor = (depth > 0) & (depth < 4.0)
    assert floor.sum() > 0.5 * depth.size
    assert np.abs(points[..., 2][floor]).max() < 3e-3  # mm quantisation of the 16UC1 depth


def test_takeover_feedback_is_labelled_like_a_bump(robot_bag, tmp_path, capsys):
    args = import_args(robot_bag, tmp_path, resolution="64x48")
    args[args.index("--bump-topic")] = "--takeover-topic"
    assert run(args, capsys)[0] == 0
    frames = [f for w in read_walks(tmp_path / "robot.mcap") for f in w.frames]
    assert [i for i, f in enumerate(frames) if f.feedback.bump] == [20]


def test_float_depth_with_nan_and_rgb8_import(tmp_path, capsys):
    scene = Scene(colour_encoding="rgb8", depth_encoding="32FC1", frames=6, walk_starts=(0,), bump_at=())
    bag = write_bag(tmp_path / "float.mcap", scene)
    assert run(import_args(bag, tmp_path / "out", scene), capsys)[0] == 0
    frame = next(read_walks(tmp_path / "out" / "float.mcap")).frames[0]
    sky = scene.axial_depth()[1::3, 1::3] == 0  # above the horizon: NaN in the bag, no reading (0) in the log
    assert sky.any() and np.all(frame.depth[sky] == 0) and np.all(frame.depth[~sky] > 0)


def test_native_log_export_import_label_gives_the_native_labels(walk_logs, tmp_path, capsys):
    logs = sorted(walk_logs.glob("*.mcap"))[:2]
    code, out, err = run(["export-ros2", *logs, "--out", tmp_path / "bags"], capsys)
    assert code == 0, err
    bags = sorted((tmp_path / "bags").iterdir())
    assert [b.name for b in bags] == [log.stem for log in logs]
    assert {p.name for p in bags[0].iterdir()} == {"metadata.yaml", f"{bags[0].name}.mcap"}
    _check_with_the_other_library(bags[0] / f"{bags[0].name}.mcap", next(read_walks(logs[0])).camera)
    args = ["import-ros2", *bags, "--out", tmp_path / "imported", "--quiet", "--resolution", "64x48",
            "--walk-start-topic", "/goal_pose", "--bump-topic", "/bump", "--damage-topic", "/damage"]
    code, out, err = run(args, capsys)
    assert code == 0, err
    native_dir = tmp_path / "native"
    native_dir.mkdir()
    for log in logs:
        shutil.copy(log, native_dir / log.name)
    label(LabelConfig(), native_dir, tmp_path / "ds-native", quiet=True)
    report = label(LabelConfig(), tmp_path / "imported", tmp_path / "ds-imported", quiet=True)
    assert report["precision_navigable"] is None  # no ground truth to measure the imported labels with
    # view --dataset: the robot dataset's third panel says there is no ground truth, not an all-zero one
    assert [_third_panel_is_blank(p) for p in render_label_frames(tmp_path / "ds-imported", tmp_path / "view-imported", n=2)[:2]] == [True, True]
    assert [_third_panel_is_blank(p) for p in render_label_frames(tmp_path / "ds-native", tmp_path / "view-native", n=2)[:2]] == [False, False]
    for log in logs:
        native = _labels(tmp_path / "ds-native" / "data" / f"shard-{log.stem}.parquet")
        imported = _labels(tmp_path / "ds-imported" / "data" / f"shard-{log.stem}.parquet")
        assert native.shape == imported.shape
        both = (native > 0) & (imported > 0)
        assert both.sum() > 1000
        assert (native[both] == imported[both]).mean() >= 0.99
        assert abs(int((imported > 0).sum()) - int((native > 0).sum())) <= 0.01 * (native > 0).sum()


def _third_panel_is_blank(picture: Path) -> bool:
    """Whether the picture's ground-truth panel (its right third, below the caption) is the plain background."""
    from l2m.pipeline.views.legend import BACKGROUND_BGR, STRIP_HEIGHT

    image = cv2.imread(str(picture))
    panel = image[STRIP_HEIGHT + 4 : STRIP_HEIGHT + 40, -image.shape[1] // 3 + 8 :]  # above the text
    return bool((panel == BACKGROUND_BGR).all())


def _labels(shard: Path) -> np.ndarray:
    return np.stack([np.frombuffer(v, np.uint8) for v in pq.read_table(shard, columns=["label"]).column("label").to_pylist()])


def _check_with_the_other_library(mcap_path: Path, camera) -> None:
    """Our export, decoded by mcap-ros2-support: standard types, images and K as ROS expects them."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    seen = {}
    with open(mcap_path, "rb") as f:
        for schema, channel, _, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            seen.setdefault(channel.topic, (schema.name, msg))
    assert seen["/camera/color/image_raw"][0] == "sensor_msgs/msg/Image"
    rgb = seen["/camera/color/image_raw"][1]
    depth = seen["/camera/aligned_depth_to_color/image_raw"][1]
    assert (rgb.encoding, rgb.width, rgb.height, depth.encoding) == ("rgb8", camera.width, camera.height, "16UC1")
    info = seen["/camera/color/camera_info"][1]
    assert np.allclose(np.reshape(info.k, (3, 3)), camera.ros_K())
    static = seen["/tf_static"][1].transforms
    assert [(t.header.frame_id, t.child_frame_id) for t in static] == [("base_link", "camera_link"), ("camera_link", "camera_color_optical_frame")]
    assert static[0].transform.translation.z == pytest.approx(camera.mount_height)
    assert seen["/goal_pose"][0] == "geometry_msgs/msg/PoseStamped" and seen["/odom"][0] == "nav_msgs/msg/Odometry"


def test_import_resumes_by_recipe_and_refuses_another(robot_bag, tmp_path, capsys):
    args = import_args(robot_bag, tmp_path)
    assert run(args, capsys)[0] == 0
    log = tmp_path / "robot.mcap"
    before = log.read_bytes()
    code, out, _ = run(args, capsys)
    assert code == 0 and "(1 already there)" in out and log.read_bytes() == before
    code, _, err = run([*args, "--pair-tolerance", "0.01"], capsys)
    assert code == 2 and err.count("\n") == 1 and "pair_tolerance" in err and str(log) in err
    assert log.read_bytes() == before
    assert run([*args, "--pair-tolerance", "0.01", "--overwrite"], capsys)[0] == 0
    assert run(args + ["--workers", "2", "--overwrite"], capsys)[0] == 0
    assert log.read_bytes() == before  # same bag, same options: same bytes, whatever the workers


def test_inspect_summarises_a_bag_and_the_options_it_needs(robot_bag, capsys):
    code, out, _ = run(["inspect", robot_bag], capsys)
    assert code == 0
    assert "/camera/color/image_raw" in out and "24  sensor_msgs/msg/Image" in out
    assert "--walk-start-topic /goal_pose" in out and "--odom-frame odom --base-frame base_link" in out


def test_distortion_is_undistorted_when_asked(tmp_path, capsys):
    scene = Scene(distortion=(0.05, -0.01, 0.0, 0.0, 0.0), frames=4, walk_starts=(0,), bump_at=())
    bag = write_bag(tmp_path / "distorted.mcap", scene)
    assert run([*import_args(bag, tmp_path / "out", scene), "--undistort"], capsys)[0] == 0
    assert len(next(read_walks(tmp_path / "out" / "distorted.mcap")).frames) == 4


@pytest.mark.parametrize("compression", ["none", "lz4"])
def test_the_import_reads_the_bag_once_and_its_recipe_is_the_sha256_of_those_bytes(compression, robot_bag, tmp_path, capsys, monkeypatch):
    from l2m.datasets.mcap.reader import read_metadata
    from l2m.pipeline.ros2 import stream

    bag = write_bag(tmp_path / f"{compression}.mcap", Scene(compression=compression))
    hashed_apart = []  # files hashed by a read of their own, not the import's
    file_sha256 = stream.file_sha256
    monkeypatch.setattr(stream, "file_sha256", lambda f: hashed_apart.append(f.name) or file_sha256(f))
    assert run(import_args(bag, tmp_path / "out"), capsys)[0] == 0
    assert run(import_args(robot_bag, tmp_path / "zstd"), capsys)[0] == 0
    assert hashed_apart == []
    recipe = json.loads(read_metadata(tmp_path / "out" / bag.name)["l2m"]["config"])
    assert recipe["bag_sha256"] == stream.bag_sha256(bag)
    # the same frames as from the zstd bag (what the other tests read)
    for ours, zstd in zip(read_walks(tmp_path / "out" / bag.name), read_walks(tmp_path / "zstd" / "robot.mcap"), strict=True):
        for a, b in zip(ours.frames, zstd.frames, strict=True):
            assert a.log_time_ns == b.log_time_ns and a.pose == b.pose and a.feedback == b.feedback
            assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth)


@pytest.mark.parametrize("mode", ["NONE", "STORAGE", "MESSAGE", "FILE"])
def test_a_rosbag2_directory_is_hashed_from_the_import_read_but_its_metadata(mode, robot_bag, tmp_path, capsys, monkeypatch):
    from l2m.datasets.mcap.reader import read_metadata
    from l2m.pipeline.ros2 import stream
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    bag = tmp_path / "robot"  # the same messages, rewritten by rosbags as a rosbag2 directory, compressed by `mode`
    writer = Writer(bag, version=8, storage_plugin=StoragePlugin.MCAP)
    if mode != "NONE":
        writer.set_compression(CompressionMode[mode], CompressionFormat.ZSTD)
    with AnyReader([robot_bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader, writer:
        connections = {c.id: writer.add_connection(c.topic, c.msgtype, typestore=reader.typestore) for c in reader.connections}
        for connection, t_ns, raw in reader.messages():
            writer.write(connections[connection.id], t_ns, raw)
    hashed_apart = []
    file_sha256 = stream.file_sha256
    monkeypatch.setattr(stream, "file_sha256", lambda f: hashed_apart.append(f.name) or file_sha256(f))
    assert run(import_args(bag, tmp_path / "out"), capsys)[0] == 0
    # a bag of compressed files is read from rosbags' decompressed copies: its own files are hashed apart
    assert hashed_apart == (sorted(p.name for p in bag.iterdir()) if mode == "FILE" else ["metadata.yaml"])
    recipe = json.loads(read_metadata(tmp_path / "out" / "robot.mcap")["l2m"]["config"])
    assert recipe["bag_sha256"] == stream.bag_sha256(bag)
    assert run(import_args(robot_bag, tmp_path / "file"), capsys)[0] == 0
    frames = [[(f.log_time_ns, f.pose, f.rgb.tobytes()) for f in w.frames] for w in read_walks(tmp_path / "out" / "robot.mcap")]
    assert frames == [[(f.log_time_ns, f.pose, f.rgb.tobytes()) for f in w.frames] for w in read_walks(tmp_path / "file" / "robot.mcap")]


def test_a_bag_that_changes_while_it_is_read_is_refused(robot_bag, tmp_path, capsys, monkeypatch):
    from l2m.pipeline.ros2.import_bag import _BagImport

    lens = _BagImport.lens

    def another_camera_info(job):  # as if the bag were rewritten between the first camera info and the read
        full, undistorter = lens(job)
        job.info.k = job.info.k * 1.01
        return full, undistorter

    monkeypatch.setattr(_BagImport, "lens", another_camera_info)
    code, _, err = run(import_args(robot_bag, tmp_path / "out"), capsys)
    assert code == 2 and err.count("\n") == 1 and "changed while it was read" in err and str(robot_bag) in err
    assert not (tmp_path / "out").exists()


def _truncated(path: Path) -> Path:
    data = write_bag(path.with_name("whole.mcap")).read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return path


def _damaged(path: Path) -> Path:
    data = bytearray(write_bag(path, Scene(compression="none")).read_bytes())
    data[len(data) // 2] ^= 0xFF  # a pixel of an image in a chunk: only the chunk's CRC tells
    path.write_bytes(bytes(data))
    return path


def _sqlite(path: Path) -> Path:
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    with Writer(path, version=8) as writer:  # rosbags' default storage: sqlite3
        conn = writer.add_connection("/bump", "std_msgs/msg/Bool", typestore=ts)
        writer.write(conn, 1, ts.serialize_cdr(ts.types["std_msgs/msg/Bool"](data=True), "std_msgs/msg/Bool"))
    return path


BAD_BAGS = {  # case -> (how to make the bag, extra options, what the error line must say)
    "topic missing": (lambda p: write_bag(p), ["--depth-topic", "/camera/depth/nope"], ["/camera/depth/nope", "not in the bag"]),
    "frame_id without a tf path": (lambda p: write_bag(p, Scene(tf_static=False)), [], ["/camera/color/camera_info", "camera_color_optical_frame", "no tf path"]),
    "unsupported encoding": (lambda p: write_bag(p, Scene(colour_encoding="yuv422")), [], ["/camera/color/image_raw", "unsupported encoding 'yuv422'"]),
    "truncated mcap": (_truncated, [], ["truncated"]),
    "a damaged chunk": (_damaged, [], ["damaged MCAP", "CRC"]),
    "sqlite bag": (lambda p: _sqlite(p.with_suffix("")), [], ["sqlite3"]),
    "no frames in the tolerance": (lambda p: write_bag(p, Scene(depth_delay=0.05)), [], ["/camera/color/image_raw", "no frame has a", "within 0.02 s"]),
    "depth not aligned to colour": (lambda p: write_bag(p, Scene(depth_frame="camera_depth_optical_frame")), [], ["/camera/aligned_depth_to_color/image_raw", "camera_depth_optical_frame", "aligned"]),
    "distortion not asked to undistort": (lambda p: write_bag(p, Scene(distortion=(0.1, 0, 0, 0, 0))), [], ["/camera/color/camera_info", "--undistort"]),
}


@pytest.mark.parametrize("case", BAD_BAGS)
def test_bad_bags_get_one_error_line_and_leave_nothing(case, tmp_path, capsys):
    make, extra, says = BAD_BAGS[case]
    bag = make(tmp_path / "bag.mcap")
    out = tmp_path / "out"
    code, _, err = run([*import_args(bag, out), *extra], capsys)
    assert code == 2
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert str(bag) in err
    for text in says:
        assert text in err, err
    assert not out.exists()  # nothing partial, not even the directory
