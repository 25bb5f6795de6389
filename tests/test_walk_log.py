"""The MCAP walk-log format: write synthetic walks, read them back with our reader and with mcap's."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from l2m.datasets import topics as T
from l2m.datasets.errors import DatasetError, LogError, TruncatedLogWarning
from l2m.datasets.mcap import codec, scene
from l2m.datasets.mcap.reader import read_metadata
from l2m.datasets.walk_log import WalkEvent, WalkLogWriter, read_walks, step_events, walk_id
from l2m.sim.camera import PinholeCamera, camera_to_world
from l2m.sim.types import Feedback, Observation, StepInfo
from l2m.sim.world import Floor, WorldMap
from mcap.reader import make_reader

CAMERA = PinholeCamera(64, 48)


def tiny_world(seed: int = 5) -> WorldMap:
    floor = np.full((40, 40), Floor.ROOM, np.uint8)
    floor[5:9, 10:20] = Floor.LAVA
    floor[20:30, 3:6] = Floor.DECOR + 1
    return WorldMap(
        seed=seed, size=(5.0, 5.0),
        walls=np.array([[0, 0, 5, 0], [5, 0, 5, 5]], np.float32), wall_colour=np.zeros(2, np.uint8),
        ledges=np.array([[1, 1, 2, 1]], np.float32), barrels=np.array([[3.0, 3.0]], np.float32),
        floor=floor, navigable=floor >= Floor.ROOM, passable=floor >= Floor.ROOM,
        start=(1.0, 1.0, 0.0), nav_goal=(4.0, 4.0), monster_spawns=np.array([[2.0, 2.0]], np.float32),
        palette=np.zeros((4, 16, 3), np.uint8), hazard_density=0.1, rooms=np.array([[0, 0, 5, 5]], np.float32),
    )


def synthetic_frame(rng: np.random.Generator, step: int, cam: PinholeCamera = CAMERA):
    rgb = rng.integers(0, 256, (cam.height, cam.width, 3), dtype=np.uint8)
    depth = rng.uniform(0.3, 30.0, (cam.height, cam.width)).astype(np.float32)
    odom = (0.1 * step, -0.2 * step, math.remainder(0.3 * step, math.tau))
    true = (0.1 * step + 0.01, -0.2 * step, math.remainder(0.3 * step + 0.02, math.tau))
    obs = Observation(rgb=rgb, depth=depth, odometry=odom)
    info = StepInfo(step=step, true_pose=true, navigability=depth > 10, monsters=rng.uniform(0, 5, (3, 2)).astype(np.float32), damage_source="")
    feedback = Feedback(damage=20.0 if step % 4 == 3 else 0.0, bump=step % 5 == 2, health=100.0 - step)
    return obs, info, feedback


def write_log(path, walks=((0, 6), (1, 9)), flush_every=4, seed=0):
    """Write walks given as (walk index, frames); returns what was written, per walk."""
    rng = np.random.default_rng(seed)
    written = []
    with WalkLogWriter(path, camera=CAMERA, map_seed=7, config={"test": True}, world=tiny_world(), flush_every=flush_every) as log:
        for index, n in walks:
            log.begin_walk(index, goal=(1.0, 2.0, 0.5))
            frames = []
            for step in range(n):
                obs, info, fb = synthetic_frame(rng, step)
                action = None if step == n - 1 else step % 3
                events = [WalkEvent(step, "damage", fb.damage)] if fb.damage else []
                events += [WalkEvent(step, "bump")] if fb.bump else []
                events += [WalkEvent(step, "timeout")] if action is None else []
                log.write_frame(step, obs, fb, info, action, events)
                frames.append((obs, info, fb, action, events))
            written.append(frames)
    return written


def test_round_trip_frames_events_and_camera(tmp_path):
    path = tmp_path / "log.mcap"
    written = write_log(path)
    walks = list(read_walks(path))
    assert [w.walk_id for w in walks] == [walk_id(7, 0), walk_id(7, 1)] == ["m0007-w0000", "m0007-w0001"]
    for walk, frames in zip(walks, written):
        assert walk.map_seed == 7 and walk.source == "log.mcap"
        assert walk.camera == CAMERA and np.array_equal(walk.K, CAMERA.K)
        assert [f.step for f in walk.frames] == list(range(len(frames)))
        assert walk.events == [e for *_, events in frames for e in events]
        for frame, (obs, info, fb, action, _) in zip(walk.frames, frames):
            assert np.array_equal(frame.rgb, obs.rgb)
            assert frame.depth.dtype == np.float32 and np.abs(frame.depth - obs.depth).max() < 0.00051  # mm rounding + float32
            assert np.allclose(frame.pose, obs.odometry, atol=1e-12)
            assert frame.action == action and frame.feedback == fb
            assert frame.gt_navigability is None and frame.true_pose is None
        assert walk.frames[-1].action is None
        assert np.diff([f.log_time_ns for f in walk.frames]).tolist() == [T.STEP_NS] * (len(frames) - 1)


def test_motion_ticks_between_frames_carry_their_step_and_no_frame(tmp_path):
    path = tmp_path / "log.mcap"
    rng = np.random.default_rng(1)
    with WalkLogWriter(path, camera=CAMERA, map_seed=7, config={}, flush_every=2) as log:
        log.begin_walk(0)
        for step in range(7):
            obs, info, fb = synthetic_frame(rng, step)  # damage at step 3, a bump at step 2
            if step % 3 == 0 or step == 6:
                end = [WalkEvent(step, "timeout")] if step == 6 else []
                log.write_frame(step, obs, fb, info, None if step == 6 else 0, step_events(step, fb) + end)
            else:
                log.write_motion(step, obs, fb, info, step % 3, step_events(step, fb))
        with pytest.raises(RuntimeError, match="before begin_walk"):
            log.write_motion(7, obs, fb, info, 0)
    (walk,) = read_walks(path, ground_truth=True)
    assert [f.step for f in walk.frames] == [0, 3, 6]
    assert [(f.log_time_ns - walk.frames[0].log_time_ns) // T.STEP_NS for f in walk.frames] == [0, 3, 6]
    assert walk.events == [WalkEvent(2, "bump"), WalkEvent(3, "damage", 20.0), WalkEvent(6, "timeout")]  # the motion tick's bump too
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        steps = {topic: [] for topic in (T.ACTION, T.FEEDBACK, T.EVENTS)}
        for _, channel, message in reader.iter_messages(topics=list(steps)):
            msg = json.loads(message.data)
            if msg.get("kind") != "start":
                steps[channel.topic].append(((message.log_time - T.LOG_EPOCH_NS) // T.STEP_NS, msg["step"]))
    counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
    assert counts[T.TF] == counts[T.MONSTERS] == counts[T.FEEDBACK] == 7 and counts[T.RGB] == counts[T.ODOMETRY] == 3
    # every step's action, feedback and events at that step's log time
    assert steps[T.ACTION] == [(k, k) for k in range(6)] and steps[T.FEEDBACK] == [(k, k) for k in range(7)]
    assert steps[T.EVENTS] == [(2, 2), (3, 3), (6, 6)]


def test_ground_truth_only_on_request(tmp_path):
    path = tmp_path / "log.mcap"
    written = write_log(path, walks=((3, 5),))
    (walk,) = read_walks(path, ground_truth=True)
    for frame, (_, info, *_rest) in zip(walk.frames, written[0]):
        assert np.array_equal(frame.gt_navigability, info.navigability)
        assert np.allclose(frame.true_pose, info.true_pose, atol=1e-12)


def test_mcap_reader_sees_the_contract(tmp_path):
    path = tmp_path / "log.mcap"
    write_log(path)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        channels = {ch.topic: ch for ch in summary.channels.values()}
        assert set(channels) == {spec.topic for spec in T.TOPICS}
        for spec in T.TOPICS:
            ch = channels[spec.topic]
            schema = summary.schemas[ch.schema_id]
            assert (schema.name, schema.encoding, ch.message_encoding) == (spec.schema_name, spec.schema_encoding, spec.message_encoding)
        assert summary.schemas[channels[T.RGB].schema_id].name == "foxglove.RawImage"
        assert (channels[T.ACTION].message_encoding, summary.schemas[channels[T.ACTION].schema_id].encoding) == ("json", "jsonschema")
        assert all(c.compression == "zstd" for c in summary.chunk_indexes)
        images = calibrations = 0
        for _, channel, message in reader.iter_messages(topics=[T.RGB, T.DEPTH, T.NAVIGABILITY, T.CALIBRATION]):
            if channel.topic == T.CALIBRATION:
                cal = CameraCalibration.FromString(message.data)
                assert np.allclose(np.reshape(cal.K, (3, 3)), CAMERA.K)
                assert np.allclose(np.reshape(cal.P, (3, 4)), CAMERA.P)
                assert np.allclose(np.reshape(cal.R, (3, 3)), np.eye(3)) and not any(cal.D)
                assert (cal.width, cal.height, cal.frame_id) == (64, 48, "camera")
                calibrations += 1
            else:
                img = RawImage.FromString(message.data)
                assert len(img.data) == img.step * img.height
                assert (img.width, img.height, img.frame_id) == (64, 48, "camera")
                assert img.encoding == {T.RGB: "rgb8", T.DEPTH: "16UC1", T.NAVIGABILITY: "mono8"}[channel.topic]
                images += 1
        assert calibrations == 2 and images == 3 * 15
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert metadata["l2m"]["map_seed"] == "7" and metadata["l2m"]["config"] == '{"test": true}'
    assert metadata["l2m.counts"] == {"walks": "2", "frames": "15", "damage": "3", "bump": "3", "reached": "0", "timeout": "2", "stuck": "0"}
    assert read_metadata(path) == metadata


def test_pre_serialised_messages_equal_protobuf_built_ones():
    enc = codec.MessageEncoder(CAMERA)
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    t = T.LOG_EPOCH_NS + 7 * T.STEP_NS
    expected = RawImage(frame_id="camera", width=64, height=48, encoding="rgb8", step=192, data=rgb.tobytes())
    expected.timestamp.seconds, expected.timestamp.nanos = divmod(t, 10**9)
    assert RawImage.FromString(enc.rgb(rgb, t)) == expected
    positions = np.array([[1.5, -2.0], [0.0, 4.25]], np.float32)
    update = SceneUpdate.FromString(enc.monsters(positions, t))
    (entity,) = update.entities
    assert (entity.id, entity.frame_id, entity.timestamp.seconds) == ("monsters", "world", t // 10**9)
    assert [(c.pose.position.x, c.pose.position.y) for c in entity.cylinders] == [(1.5, -2.0), (0.0, 4.25)]


def test_optical_rotation_matches_the_camera_model():
    x, y, z, w = T.OPTICAL_ROTATION
    rot = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    points_cam = np.array([[0.3, -0.2, 2.0], [1.0, 0.5, 4.0]])
    # agent at the origin facing +x: the /tf chain agent -> camera must agree with camera_to_world
    via_tf = points_cam @ rot.T + np.array([0.0, 0.0, CAMERA.mount_height])
    assert np.allclose(via_tf, camera_to_world(points_cam, (0.0, 0.0, 0.0), CAMERA.mount_height))


def test_static_scene_covers_the_hazard_patches_exactly():
    world = tiny_world()
    mask = world.floor == Floor.LAVA
    covered = np.zeros_like(mask)
    for ix0, iy0, ix1, iy1 in scene._rectangles(mask):
        assert not covered[iy0:iy1, ix0:ix1].any()
        covered[iy0:iy1, ix0:ix1] = True
    assert np.array_equal(covered, mask)
    t = T.LOG_EPOCH_NS + 3 * T.STEP_NS
    (entity,) = SceneUpdate.FromString(scene.StaticScene(world).encode(t)).entities
    assert (entity.id, entity.frame_id, entity.timestamp.seconds, entity.timestamp.nanos) == ("map", "world", t // 10**9, t % 10**9)
    assert len(entity.cubes) == 2 + 1 + 1 + 1  # walls, ledge, one lava rectangle, one decor rectangle
    assert len(entity.cylinders) == 1


def test_truncated_log_yields_walks_before_the_cut_and_warns(tmp_path):
    path = tmp_path / "log.mcap"
    write_log(path, walks=[(i, 10) for i in range(5)])
    cut = tmp_path / "cut.mcap"
    data = path.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.6)])
    with pytest.warns(TruncatedLogWarning, match="cut.mcap: truncated") as record:
        walks = list(read_walks(cut))
    assert "whole walks" in str(record[0].message)
    full = list(read_walks(path))
    assert 2 <= len(walks) < 5
    for got, want in zip(walks[:-1], full):
        assert got.walk_id == want.walk_id and len(got.frames) == len(want.frames)
        assert all(np.array_equal(a.rgb, b.rgb) for a, b in zip(got.frames, want.frames))
    assert 0 < len(walks[-1].frames) <= len(full[len(walks) - 1].frames)


def test_a_killed_writer_loses_at_most_flush_every_frames(tmp_path):
    path = tmp_path / "log.mcap"
    rng = np.random.default_rng(0)
    log = WalkLogWriter(path, camera=CAMERA, map_seed=1, config={}, flush_every=4)
    log.begin_walk(0)
    for step in range(11):
        obs, info, fb = synthetic_frame(rng, step)
        log.write_frame(step, obs, fb, info, 0)
    # read the file as a killed process would leave it: no footer, the open chunk unwritten
    snapshot = tmp_path / "snapshot.mcap"
    snapshot.write_bytes(path.read_bytes())
    with pytest.warns(TruncatedLogWarning):
        (walk,) = read_walks(snapshot)
    assert len(walk.frames) == 8
    log.finish()
    log.finish()  # safe twice
    (walk,) = read_walks(path)
    assert len(walk.frames) == 11


def test_an_exception_inside_the_writer_leaves_an_unfinished_file(tmp_path):
    path = tmp_path / "log.mcap"
    with pytest.raises(RuntimeError, match="boom"):
        with WalkLogWriter(path, camera=CAMERA, map_seed=1, config={}) as log:
            log.begin_walk(0)
            raise RuntimeError("boom")
    with pytest.warns(TruncatedLogWarning, match="no walk was readable"):
        assert list(read_walks(path)) == []


def test_garbage_and_foreign_mcap_raise_one_line_errors(tmp_path, write_foreign_mcap):
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"this is not an mcap file at all")
    with pytest.raises(LogError, match="garbage.mcap: not an MCAP file") as err:
        list(read_walks(garbage))
    assert "\n" not in str(err.value) and isinstance(err.value, DatasetError)

    foreign = write_foreign_mcap(tmp_path / "foreign.mcap")
    with pytest.raises(LogError, match="foreign.mcap: not a walk log, it lacks the topics /camera/calibration"):
        list(read_walks(foreign))


def test_image_size_disagreeing_with_the_calibration_is_an_error(tmp_path):
    path = tmp_path / "log.mcap"
    rng = np.random.default_rng(0)
    with WalkLogWriter(path, camera=CAMERA, map_seed=1, config={}) as log:
        log._encoder.camera = PinholeCamera(32, 24)  # the calibration now claims another size
        log.begin_walk(0)
        obs, info, fb = synthetic_frame(rng, 0)
        log.write_frame(0, obs, fb, info, None)
    with pytest.raises(LogError, match=r"/camera/rgb is 64x48 rgb8, calibration says 32x24"):
        list(read_walks(path))


def test_foxglove_layout_shows_only_topics_of_the_contract():
    import json
    import re
    from pathlib import Path

    layout = json.loads((Path(T.__file__).parent / "foxglove_layout.json").read_text())
    text = json.dumps(layout["configById"])
    referenced = set(re.findall(r'"(/[a-z_/]+)', text))
    assert referenced <= {spec.topic for spec in T.TOPICS + T.PLAN_TOPICS}
    assert {T.WALK_COSTMAP, T.WALK_PLAN} <= referenced  # shown when an actively sampled log has them
    assert {T.RGB, T.DEPTH, T.NAVIGABILITY, T.SCENE, T.MONSTERS, T.CALIBRATION, T.FEEDBACK} <= referenced

    def panels(node):
        return [node] if isinstance(node, str) else panels(node["first"]) + panels(node["second"])

    assert sorted(panels(layout["layout"])) == sorted(layout["configById"])
    transforms = layout["configById"]["3D!scene"]["transforms"]
    assert transforms["frame:agent"]["visible"] and transforms["frame:agent_true"]["visible"]


def test_every_message_decodes_with_the_schema_stored_in_the_file(tmp_path):
    import json

    from mcap_protobuf.decoder import DecoderFactory

    path = tmp_path / "log.mcap"
    write_log(path)
    seen = set()
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        protobuf_topics = [s.topic for s in T.TOPICS if s.message_encoding == "protobuf"]
        for schema, channel, _, decoded in reader.iter_decoded_messages(topics=protobuf_topics):
            assert type(decoded).DESCRIPTOR.full_name == schema.name  # a class rebuilt from the file's descriptors
            seen.add(channel.topic)
        for _, channel, message in reader.iter_messages(topics=[s.topic for s in T.TOPICS if s.message_encoding == "json"]):
            assert isinstance(json.loads(message.data), dict)
            seen.add(channel.topic)
    assert seen == {s.topic for s in T.TOPICS}
