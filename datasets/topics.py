"""The MCAP topic contract (docs/design.md §4): topic names, frames, schemas and time base.

This module only says *what* a log holds; :mod:`l2m.datasets.mcap.codec` builds
and parses the messages, :mod:`l2m.datasets.walk_log` and
:mod:`l2m.datasets.replay_log` write and read whole logs.

Images and poses use the Foxglove protobuf schemas (``foxglove-schemas-protobuf``);
the agent's action, its feedback and the walk events are JSON channels with a
JSON schema, which Foxglove plots and tabulates directly.

Frames (``frame_id`` tree): ``world`` -> ``agent`` (estimated, odometry) and
``world`` -> ``agent_true`` (ground truth); ``agent`` -> ``camera`` (optical:
x right, y down, z forward, at the mount height). The odometry frame equals the
world frame at each walk's reset, so both poses share the ``world`` root.

Log time of every message = ``LOG_EPOCH_NS + tick * STEP_NS`` where ``tick``
counts frames within the file (in a replay, every step: its frames and the motion
ticks between them, so a step's log time is its sim time): logs are byte-deterministic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Grid_pb2 import Grid
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from l2m.sim.camera import OPTICAL_ROTATION  # noqa: F401  agent -> optical camera (x right, y down, z forward)
from l2m.sim.types import ACTIONS

LOG_EPOCH_NS = 1_700_000_000 * 10**9  # fixed epoch of every log (2023-11-14T22:13:20Z) [ns]
STEP_NS = 100_000_000  # one step = 0.1 s of simulated time [ns]

WORLD_FRAME = "world"
AGENT_FRAME = "agent"  # estimated (odometry) pose
AGENT_TRUE_FRAME = "agent_true"  # ground truth pose
CAMERA_FRAME = "camera"

RGB = "/camera/rgb"
DEPTH = "/camera/depth"  # 16UC1 millimetres, 0 = no reading (the rule: l2m.datasets.encoding.depth_to_mm)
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
WALK_COSTMAP = "/walk/costmap"  # active walks only: the cost map the walk planned on, once per walk
WALK_PLAN = "/walk/plan"  # active walks only: the planned path, once per walk

EVENT_KINDS = ("start", "damage", "bump", "reached", "timeout", "stuck")
END_KINDS = ("reached", "timeout", "stuck")
# An evaluation replay's episode also ends by death or by a person stopping it (pipeline/evaluation/episode.py);
# its events get their own schema, so a walk log keeps its bytes.
REPLAY_END_KINDS = ("reached", "died", "timeout", "stuck", "stopped")
REPLAY_EVENT_KINDS = ("start", "damage", "bump", *REPLAY_END_KINDS)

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
def _event_schema(title: str, description: str, kinds: tuple[str, ...]) -> dict:
    return {
        "title": title,
        "description": description,
        "type": "object",
        "properties": {
            "walk_id": {"type": "string"},
            "walk_index": {"type": "integer"},
            "step": {"type": "integer"},
            "kind": {"type": "string", "enum": list(kinds)},
            "damage": {"type": "number"},
        },
        "required": ["walk_id", "walk_index", "step", "kind", "damage"],
    }


_EVENT_SCHEMA = _event_schema("l2m.WalkEvent", "Walk start and end, damage and bumps.", EVENT_KINDS)
_REPLAY_EVENT_SCHEMA = _event_schema("l2m.EpisodeEvent", "Episode start and end (how it ended), damage and bumps.", REPLAY_EVENT_KINDS)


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
# Optional topics of actively sampled walks (collect --policy active), registered only in their logs,
# so a random walk's log keeps its bytes; readers of walks ignore them.
PLAN_TOPICS: tuple[TopicSpec, ...] = (
    _proto(WALK_COSTMAP, Grid, False),
    _proto(WALK_PLAN, SceneUpdate, False),
)
TOPIC_SPECS: dict[str, TopicSpec] = {spec.topic: spec for spec in TOPICS + PLAN_TOPICS}
REQUIRED_TOPICS: tuple[str, ...] = tuple(spec.topic for spec in TOPICS if spec.required)
# An evaluation replay's contract: the walk log's, with the episode's event kinds on /walk/events.
REPLAY_TOPICS: tuple[TopicSpec, ...] = tuple(_json(EVENTS, _REPLAY_EVENT_SCHEMA, True) if spec.topic == EVENTS else spec for spec in TOPICS)

PROTO_CLASSES = {cls.DESCRIPTOR.full_name: cls for cls in (CameraCalibration, SceneUpdate, PoseInFrame, RawImage, FrameTransforms, Grid)}
JSON_SCHEMAS = {s["title"]: s for s in (_ACTION_SCHEMA, _FEEDBACK_SCHEMA, _EVENT_SCHEMA, _REPLAY_EVENT_SCHEMA)}


def yaw_quaternion(theta: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``theta`` [rad] about +z."""
    return (0.0, 0.0, math.sin(theta / 2.0), math.cos(theta / 2.0))


def quaternion_yaw(x: float, y: float, z: float, w: float) -> float:
    """Yaw [rad] of a quaternion (rotation about +z of its x axis)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
