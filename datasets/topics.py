"""The MCAP topic contract (DESIGN.md §4): topics, schemas, frames and the codecs of their messages.

Every message of a walk log is built here, and decoded here, so the format lives
in one place. Images and poses use the Foxglove protobuf schemas
(``foxglove-schemas-protobuf``, schemas described by ``mcap-protobuf-support``'s
file-descriptor sets); the agent's action, its feedback and the walk events are
JSON channels with a JSON schema, which Foxglove plots and tabulates directly.

Frames (``frame_id`` tree): ``world`` -> ``agent`` (estimated, odometry) and
``world`` -> ``agent_true`` (ground truth); ``agent`` -> ``camera`` (optical:
x right, y down, z forward, at the mount height). The odometry frame equals the
world frame at each walk's reset, so both poses share the ``world`` root.

Log time of every message = ``LOG_EPOCH_NS + tick * STEP_NS`` where ``tick``
counts frames within the file: logs are byte-deterministic.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap_protobuf.schema import build_file_descriptor_set

from l2m.sim.camera import PinholeCamera
from l2m.sim.types import ACTIONS
from l2m.sim.world import (
    BARREL_HEIGHT,
    BARREL_RADIUS,
    GRID_RES,
    LEDGE_HEIGHT,
    MONSTER_HEIGHT,
    MONSTER_RADIUS,
    WALL_HEIGHT,
    Floor,
    WorldMap,
)

from .mcap_writer import ChunkedMcapWriter

LOG_EPOCH_NS = 1_700_000_000 * 10**9  # fixed epoch of every log (2023-11-14T22:13:20Z) [ns]
STEP_NS = 100_000_000  # one step = 0.1 s of simulated time [ns]
DEPTH_MM_PER_M = 1000.0  # /camera/depth is 16UC1 millimetres; 0 = no reading

WORLD_FRAME = "world"
AGENT_FRAME = "agent"  # estimated (odometry) pose
AGENT_TRUE_FRAME = "agent_true"  # ground truth pose
CAMERA_FRAME = "camera"

RGB = "/camera/rgb"
DEPTH = "/camera/depth"
CALIBRATION = "/camera/calibration"
TF = "/tf"
ODOMETRY = "/agent/odometry"
ACTION = "/agent/action"
FEEDBACK = "/agent/feedback"
GOAL = "/walk/goal"
EVENTS = "/walk/events"
SCENE = "/gt/scene"  # static map geometry, once per file (with the first walk)
MONSTERS = "/gt/monsters"  # monsters, every step (own topic: a seek in Foxglove backfills one message per topic)
NAVIGABILITY = "/gt/navigability"

EVENT_KINDS = ("start", "damage", "bump", "reached", "timeout", "stuck")
END_KINDS = ("reached", "timeout", "stuck")

_ACTION_SCHEMA = {
    "title": "l2m.Action",
    "description": "The action the agent took after this frame.",
    "type": "object",
    "properties": {
        "walk_id": {"type": "string"},
        "step": {"type": "integer", "description": "frame index within the walk (0 = reset)"},
        "action": {"type": "integer", "enum": list(range(len(ACTIONS)))},
        "name": {"type": "string", "enum": list(ACTIONS)},
    },
    "required": ["walk_id", "step", "action", "name"],
}
_FEEDBACK_SCHEMA = {
    "title": "l2m.Feedback",
    "description": "What the previous action did to the agent (zeros at step 0).",
    "type": "object",
    "properties": {
        "walk_id": {"type": "string"},
        "step": {"type": "integer"},
        "damage": {"type": "number", "description": "health lost in the last step"},
        "bump": {"type": "boolean", "description": "a forward moved less than the bump fraction"},
        "health": {"type": "number"},
    },
    "required": ["walk_id", "step", "damage", "bump", "health"],
}
_EVENT_SCHEMA = {
    "title": "l2m.WalkEvent",
    "description": "Walk start and end, damage and bumps.",
    "type": "object",
    "properties": {
        "walk_id": {"type": "string"},
        "walk_index": {"type": "integer"},
        "step": {"type": "integer"},
        "kind": {"type": "string", "enum": list(EVENT_KINDS)},
        "damage": {"type": "number"},
    },
    "required": ["walk_id", "walk_index", "step", "kind", "damage"],
}


@dataclass(frozen=True)
class TopicSpec:
    """One channel of the contract: its schema and encodings, and whether a walk reader needs it."""

    topic: str
    schema_name: str
    schema_encoding: str  # "protobuf" (FileDescriptorSet) or "jsonschema"
    message_encoding: str  # "protobuf" or "json"
    required: bool


def _proto(topic: str, cls: Any, required: bool) -> TopicSpec:
    return TopicSpec(topic, cls.DESCRIPTOR.full_name, "protobuf", "protobuf", required)


def _json(topic: str, schema: dict, required: bool) -> TopicSpec:
    return TopicSpec(topic, schema["title"], "jsonschema", "json", required)


TOPICS: tuple[TopicSpec, ...] = (
    _proto(CALIBRATION, CameraCalibration, True),
    _proto(SCENE, SceneUpdate, False),
    _proto(GOAL, PoseInFrame, False),
    _json(EVENTS, _EVENT_SCHEMA, True),
    _proto(RGB, RawImage, True),
    _proto(DEPTH, RawImage, True),
    _proto(NAVIGABILITY, RawImage, False),
    _proto(TF, FrameTransforms, True),
    _proto(ODOMETRY, PoseInFrame, True),
    _json(FEEDBACK, _FEEDBACK_SCHEMA, True),
    _json(ACTION, _ACTION_SCHEMA, True),
    _proto(MONSTERS, SceneUpdate, False),
)
TOPIC_SPECS: dict[str, TopicSpec] = {spec.topic: spec for spec in TOPICS}
REQUIRED_TOPICS: tuple[str, ...] = tuple(spec.topic for spec in TOPICS if spec.required)

_PROTO_CLASSES = {cls.DESCRIPTOR.full_name: cls for cls in (CameraCalibration, SceneUpdate, PoseInFrame, RawImage, FrameTransforms)}
_JSON_SCHEMAS = {s["title"]: s for s in (_ACTION_SCHEMA, _FEEDBACK_SCHEMA, _EVENT_SCHEMA)}


def register_topics(writer: ChunkedMcapWriter) -> dict[str, int]:
    """Register every schema and channel of the contract on ``writer``; return topic -> channel id."""
    schema_ids: dict[str, int] = {}
    channels: dict[str, int] = {}
    for spec in TOPICS:
        if spec.schema_name not in schema_ids:
            if spec.schema_encoding == "protobuf":
                data = build_file_descriptor_set(_PROTO_CLASSES[spec.schema_name]).SerializeToString()
            else:
                data = json.dumps(_JSON_SCHEMAS[spec.schema_name], sort_keys=True).encode()
            schema_ids[spec.schema_name] = writer.register_schema(spec.schema_name, spec.schema_encoding, data)
        channels[spec.topic] = writer.register_channel(spec.topic, spec.message_encoding, schema_ids[spec.schema_name])
    return channels


def yaw_quaternion(theta: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``theta`` [rad] about +z."""
    return (0.0, 0.0, math.sin(theta / 2.0), math.cos(theta / 2.0))


def quaternion_yaw(x: float, y: float, z: float, w: float) -> float:
    """Yaw [rad] of a quaternion (rotation about +z of its x axis)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


# agent (x forward, y left, z up) -> optical camera (x right, y down, z forward)
OPTICAL_ROTATION = (-0.5, 0.5, -0.5, 0.5)


def _set_stamp(stamp: Any, t_ns: int) -> None:
    stamp.seconds, stamp.nanos = divmod(t_ns, 10**9)


def _set_quaternion(q: Any, xyzw: tuple[float, float, float, float]) -> None:
    q.x, q.y, q.z, q.w = xyzw


# Per-step messages are assembled from pre-serialised parts. A protobuf message's
# bytes are the concatenation of its fields' bytes (concatenated messages merge),
# so the static fields are serialised once and only the changing ones (timestamp,
# pixels, positions) are encoded per step: assigning a 20 kB bytes field to a
# protobuf object costs ~13 us, joining bytes ~1 us.


def _varint(n: int) -> bytes:
    out = bytearray()
    while n > 0x7F:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


def _field_key(cls: Any, name: str) -> bytes:
    """Key of a length-delimited field (wire type 2) of message class ``cls``."""
    return _varint(cls.DESCRIPTOR.fields_by_name[name].number << 3 | 2)


def _length_delimited(key: bytes, body: bytes) -> bytes:
    return key + _varint(len(body)) + body


def _timestamp_body(t_ns: int) -> bytes:
    """google.protobuf.Timestamp bytes: seconds (field 1), nanos (field 2, omitted when 0)."""
    seconds, nanos = divmod(t_ns, 10**9)
    return b"\x08" + _varint(seconds) + (b"\x10" + _varint(nanos) if nanos else b"")


class _ImageCodec:
    """RawImage bytes = timestamp field + pre-serialised header fields + data field."""

    def __init__(self, camera: PinholeCamera, encoding: str, bytes_per_pixel: int) -> None:
        w, h = camera.width, camera.height
        header = RawImage(frame_id=CAMERA_FRAME, width=w, height=h, encoding=encoding, step=bytes_per_pixel * w)
        self._stamp_key = _field_key(RawImage, "timestamp")
        self._head = header.SerializeToString() + _field_key(RawImage, "data") + _varint(w * h * bytes_per_pixel)
        self.nbytes = w * h * bytes_per_pixel

    def encode(self, pixels: bytes, stamp: bytes) -> bytes:
        if len(pixels) != self.nbytes:
            raise ValueError(f"image has {len(pixels)} bytes, the camera's need {self.nbytes}")
        return b"".join((self._stamp_key, _varint(len(stamp)), stamp, self._head, pixels))


class _MonsterCodec:
    """SceneUpdate of M monster cylinders; positions are patched into pre-serialised cylinder bytes.

    The cylinders are serialised once with distinct marker coordinates; the
    byte offsets of the markers' float64 values are then overwritten per step
    (a double is a fixed 8-byte field, so the layout never shifts).
    """

    _MARK = -1.0e9  # marker x of cylinder k = _MARK - 2k, y = _MARK - 2k - 1: never a real coordinate

    def __init__(self, count: int) -> None:
        cylinders = SceneEntity()
        for k in range(count):
            cyl = cylinders.cylinders.add()
            cyl.pose.position.x, cyl.pose.position.y = self._MARK - 2 * k, self._MARK - 2 * k - 1
            cyl.pose.position.z = MONSTER_HEIGHT / 2.0
            cyl.pose.orientation.w = 1.0
            cyl.size.x = cyl.size.y = 2.0 * MONSTER_RADIUS
            cyl.size.z = MONSTER_HEIGHT
            cyl.bottom_scale = cyl.top_scale = 1.0
            cyl.color.r, cyl.color.g, cyl.color.b, cyl.color.a = 0.85, 0.1, 0.1, 0.9
        raw = cylinders.SerializeToString()
        offsets = []
        for k in range(2 * count):
            pattern = np.float64(self._MARK - k).tobytes()
            offsets.append(raw.find(pattern))
            if offsets[-1] < 0 or raw.count(pattern) != 1:
                raise RuntimeError("monster marker coordinates are not unique in the serialised scene")
        self._template = np.frombuffer(raw, np.uint8)
        self._index = np.asarray(offsets, np.intp).reshape(-1, 1) + np.arange(8)  # (2M, 8) byte positions
        self._static = SceneEntity(frame_id=WORLD_FRAME, id="monsters").SerializeToString()
        self._stamp_key = _field_key(SceneEntity, "timestamp")
        self._entities_key = _field_key(SceneUpdate, "entities")
        self.count = count

    def encode(self, positions: np.ndarray, stamp: bytes) -> bytes:
        buf = self._template.copy()
        buf[self._index] = np.ascontiguousarray(positions, "<f8").reshape(-1, 1).view(np.uint8)
        entity = b"".join((self._stamp_key, _varint(len(stamp)), stamp, self._static, buf.tobytes()))
        return _length_delimited(self._entities_key, entity)


class MessageEncoder:
    """Serialises one camera's per-step messages from pre-built parts (no per-step protobuf allocation)."""

    def __init__(self, camera: PinholeCamera) -> None:
        self.camera = camera
        self._rgb = _ImageCodec(camera, "rgb8", 3)
        self._depth = _ImageCodec(camera, "16UC1", 2)
        self._nav = _ImageCodec(camera, "mono8", 1)
        self._monsters: _MonsterCodec | None = None
        self._tf = FrameTransforms()
        self._tf_est, self._tf_true, self._tf_cam = (self._tf.transforms.add() for _ in range(3))
        for tr, child in ((self._tf_est, AGENT_FRAME), (self._tf_true, AGENT_TRUE_FRAME)):
            tr.parent_frame_id, tr.child_frame_id = WORLD_FRAME, child
        self._tf_cam.parent_frame_id, self._tf_cam.child_frame_id = AGENT_FRAME, CAMERA_FRAME
        self._tf_cam.translation.z = camera.mount_height
        _set_quaternion(self._tf_cam.rotation, OPTICAL_ROTATION)
        self._pose = PoseInFrame(frame_id=WORLD_FRAME)
        self._stamp_t: int | None = None
        self._stamp = b""

    def _stamp_of(self, t_ns: int) -> bytes:
        if t_ns != self._stamp_t:  # the messages of one frame share their time
            self._stamp_t, self._stamp = t_ns, _timestamp_body(t_ns)
        return self._stamp

    def rgb(self, rgb: np.ndarray, t_ns: int) -> bytes:
        """(H, W, 3) uint8 -> RawImage rgb8."""
        return self._rgb.encode(np.ascontiguousarray(rgb, np.uint8).tobytes(), self._stamp_of(t_ns))

    def depth(self, depth: np.ndarray, t_ns: int) -> bytes:
        """(H, W) float32 metres -> RawImage 16UC1 millimetres (rounded, saturating at 65.535 m)."""
        mm = depth * np.float32(DEPTH_MM_PER_M)
        mm += np.float32(0.5)  # round to nearest; depth is never negative
        np.minimum(mm, np.float32(65535.0), out=mm)
        return self._depth.encode(mm.astype("<u2").tobytes(), self._stamp_of(t_ns))

    def navigability(self, navigable: np.ndarray, t_ns: int) -> bytes:
        """(H, W) bool -> RawImage mono8, 255 = navigable."""
        return self._nav.encode(np.multiply(navigable, 255, dtype=np.uint8).tobytes(), self._stamp_of(t_ns))

    def transforms(self, estimated: tuple[float, float, float], true: tuple[float, float, float], t_ns: int) -> bytes:
        """world -> agent (estimated), world -> agent_true, agent -> camera (mount)."""
        for tr, (x, y, theta) in ((self._tf_est, estimated), (self._tf_true, true)):
            _set_stamp(tr.timestamp, t_ns)
            tr.translation.x, tr.translation.y = x, y
            _set_quaternion(tr.rotation, yaw_quaternion(theta))
        _set_stamp(self._tf_cam.timestamp, t_ns)
        return self._tf.SerializeToString()

    def pose(self, pose: tuple[float, float, float], t_ns: int) -> bytes:
        """(x, y, theta) in the world frame -> PoseInFrame (odometry, walk goal)."""
        msg = self._pose
        _set_stamp(msg.timestamp, t_ns)
        msg.pose.position.x, msg.pose.position.y = pose[0], pose[1]
        _set_quaternion(msg.pose.orientation, yaw_quaternion(pose[2]))
        return msg.SerializeToString()

    def calibration(self, t_ns: int) -> bytes:
        """CameraCalibration: K, R = identity, P = [K | 0], no distortion, frame ``camera``."""
        cam = self.camera
        msg = CameraCalibration(
            frame_id=CAMERA_FRAME,
            width=cam.width,
            height=cam.height,
            distortion_model="plumb_bob",
            D=[0.0] * 5,
            K=cam.K.ravel().tolist(),
            R=np.eye(3).ravel().tolist(),
            P=cam.P.ravel().tolist(),
        )
        _set_stamp(msg.timestamp, t_ns)
        return msg.SerializeToString()

    def monsters(self, positions: np.ndarray, t_ns: int) -> bytes:
        """(M, 2) monster centres [m] -> SceneUpdate with one cylinder per monster (entity ``monsters``)."""
        if self._monsters is None or self._monsters.count != len(positions):
            self._monsters = _MonsterCodec(len(positions))
        return self._monsters.encode(positions, self._stamp_of(t_ns))


def encode_json(obj: dict) -> bytes:
    """A JSON channel message (compact, keys in the order given)."""
    return json.dumps(obj, separators=(",", ":")).encode()


def _number(x: float) -> str:
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"JSON has no encoding for {x}")
    return repr(x)


# The two JSON messages of every step are formatted directly: json.dumps costs ~5 us each.
# Walk ids are [a-z0-9-] only, so they need no escaping.


def feedback_json(walk_id: str, step: int, damage: float, bump: bool, health: float) -> bytes:
    """An /agent/feedback message."""
    bump_text = "true" if bump else "false"
    return f'{{"walk_id":"{walk_id}","step":{int(step)},"damage":{_number(damage)},"bump":{bump_text},"health":{_number(health)}}}'.encode()


def action_json(walk_id: str, step: int, action: int) -> bytes:
    """An /agent/action message."""
    return f'{{"walk_id":"{walk_id}","step":{int(step)},"action":{int(action)},"name":"{ACTIONS[action]}"}}'.encode()


def _rectangles(mask: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Cover a (H, W) bool raster with axis-aligned cell rectangles (ix0, iy0, ix1, iy1), ends exclusive.

    Runs of each row are merged with identical runs of the rows above, so a
    patch becomes a few rectangles rather than one box per cell.
    """
    padded = np.zeros((mask.shape[0], mask.shape[1] + 2), np.int8)
    padded[:, 1:-1] = mask
    edges = np.diff(padded, axis=1)
    open_runs: dict[tuple[int, int], int] = {}
    rects = []
    occupied = mask.any(axis=1)
    # Only rows with runs, or right after them (where runs close), can change anything.
    for iy in np.flatnonzero(occupied | np.concatenate([[False], occupied[:-1]])).tolist():
        starts = np.flatnonzero(edges[iy] == 1)
        ends = np.flatnonzero(edges[iy] == -1)
        runs = set(zip(starts.tolist(), ends.tolist()))
        for run in [r for r in open_runs if r not in runs]:
            rects.append((run[0], open_runs.pop(run), run[1], iy))
        for run in runs:
            open_runs.setdefault(run, iy)
    rects.extend((r[0], y0, r[1], mask.shape[0]) for r, y0 in open_runs.items())
    return sorted(rects)


def _add_box(entity: Any, centre: tuple[float, float, float], size: tuple[float, float, float], yaw: float, rgba: tuple) -> None:
    cube = entity.cubes.add()
    cube.pose.position.x, cube.pose.position.y, cube.pose.position.z = centre
    _set_quaternion(cube.pose.orientation, yaw_quaternion(yaw))
    cube.size.x, cube.size.y, cube.size.z = size
    cube.color.r, cube.color.g, cube.color.b, cube.color.a = rgba


_WALL_RGBA = (0.62, 0.62, 0.66, 1.0)
_LEDGE_RGBA = (0.55, 0.4, 0.25, 1.0)
_BARREL_RGBA = (0.2, 0.6, 0.2, 1.0)
_LAVA_RGBA = (1.0, 0.35, 0.0, 0.9)
_DECOR_RGBA = (0.3, 0.55, 1.0, 0.6)
_WALL_THICKNESS = 0.1  # drawn thickness of a wall segment [m]


class StaticScene:
    """The map's static ground truth as a SceneUpdate: walls, ledges, barrels, lava and decorative patches.

    Built once per map (hundreds of primitives); :meth:`encode` only prepends the timestamp.
    """

    def __init__(self, world: WorldMap) -> None:
        entity = SceneEntity(frame_id=WORLD_FRAME, id="map")
        for segments, height, rgba in ((world.walls, WALL_HEIGHT, _WALL_RGBA), (world.ledges, LEDGE_HEIGHT, _LEDGE_RGBA)):
            for x0, y0, x1, y1 in np.asarray(segments, np.float64).reshape(-1, 4).tolist():
                length = math.hypot(x1 - x0, y1 - y0)
                centre = ((x0 + x1) / 2.0, (y0 + y1) / 2.0, height / 2.0)
                _add_box(entity, centre, (length, _WALL_THICKNESS, height), math.atan2(y1 - y0, x1 - x0), rgba)
        for x, y in np.asarray(world.barrels, np.float64).reshape(-1, 2).tolist():
            cyl = entity.cylinders.add()
            cyl.pose.position.x, cyl.pose.position.y, cyl.pose.position.z = x, y, BARREL_HEIGHT / 2.0
            cyl.pose.orientation.w = 1.0
            cyl.size.x = cyl.size.y = 2.0 * BARREL_RADIUS
            cyl.size.z = BARREL_HEIGHT
            cyl.bottom_scale = cyl.top_scale = 1.0
            cyl.color.r, cyl.color.g, cyl.color.b, cyl.color.a = _BARREL_RGBA
        floor = world.floor
        patches = ((floor == Floor.LAVA, _LAVA_RGBA), ((floor >= Floor.DECOR) & (floor < Floor.ROOM), _DECOR_RGBA))
        for mask, rgba in patches:
            for ix0, iy0, ix1, iy1 in _rectangles(mask):
                centre = ((ix0 + ix1) * GRID_RES / 2.0, (iy0 + iy1) * GRID_RES / 2.0, 0.005)
                _add_box(entity, centre, ((ix1 - ix0) * GRID_RES, (iy1 - iy0) * GRID_RES, 0.01), 0.0, rgba)
        self._fields = entity.SerializeToString()
        self._stamp_key = _field_key(SceneEntity, "timestamp")
        self._entities_key = _field_key(SceneUpdate, "entities")

    def encode(self, t_ns: int) -> bytes:
        stamp = _timestamp_body(t_ns)
        return _length_delimited(self._entities_key, self._stamp_key + _varint(len(stamp)) + stamp + self._fields)


# Decoding: the reader side of the same messages.


def decode_image(data: bytes, topic: str, source: str) -> RawImage:
    """Parse a RawImage and check that its data length is step x height."""
    msg = RawImage.FromString(data)
    if len(msg.data) != msg.step * msg.height:
        raise ValueError(f"{topic} image has {len(msg.data)} bytes, expected step {msg.step} x height {msg.height}")
    return msg


def image_array(msg: RawImage) -> np.ndarray:
    """A decoded RawImage's pixels as a read-only array: rgb8 (H, W, 3) uint8, 16UC1 (H, W) uint16, mono8 (H, W) uint8."""
    if msg.encoding == "rgb8":
        return np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.width, 3)
    if msg.encoding == "16UC1":
        return np.frombuffer(msg.data, "<u2").reshape(msg.height, msg.width)
    if msg.encoding == "mono8":
        return np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.width)
    raise ValueError(f"unsupported image encoding {msg.encoding!r}")


def depth_metres(depth_mm: np.ndarray) -> np.ndarray:
    """16UC1 millimetres -> float32 metres (0 stays 0 = no reading)."""
    return depth_mm.astype(np.float32) * np.float32(1.0 / DEPTH_MM_PER_M)


def decode_pose(data: bytes) -> tuple[float, float, float]:
    """PoseInFrame -> (x, y, theta)."""
    p = PoseInFrame.FromString(data).pose
    q = p.orientation
    return (p.position.x, p.position.y, quaternion_yaw(q.x, q.y, q.z, q.w))


def decode_transforms(data: bytes) -> dict[str, tuple[float, float, float, float]]:
    """FrameTransforms -> child frame -> (x, y, z, yaw)."""
    out = {}
    for tr in FrameTransforms.FromString(data).transforms:
        t, q = tr.translation, tr.rotation
        out[tr.child_frame_id] = (t.x, t.y, t.z, quaternion_yaw(q.x, q.y, q.z, q.w))
    return out


def decode_calibration(data: bytes) -> CameraCalibration:
    return CameraCalibration.FromString(data)


def decode_json(data: bytes) -> dict:
    return json.loads(data)
