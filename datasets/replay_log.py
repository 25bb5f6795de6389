"""Evaluation replays: a walk log plus what the planner thought, step by step (docs/design.md §4).

A replay is a walk log written by :class:`ReplayWriter`, the collect stage's
:class:`~l2m.datasets.walk_log.WalkLogWriter`, one episode (one walk) per file, one
tick per step: a camera frame every ``replay_every`` steps and a motion tick
(poses, monsters, the step's action, feedback and events; no images) at the steps
between, so every message of a step has the step's sim time as its log time. Its
``/walk/events`` schema (``l2m.EpisodeEvent``) adds how the episode ended:
``reached``, ``died``, ``timeout``, ``stuck`` or ``stopped``
(:meth:`~l2m.pipeline.evaluation.scoring.EpisodeScore.end_kind`). And five more topics:

| topic | schema | content |
|---|---|---|
| ``/nav/costmap`` | foxglove.Grid | the agent's fused global cost map, cropped to what it has observed, at each re-plan; one ``uint8`` field ``cost``: 0 unobserved, 1 free .. 254 dearest hazard, 255 obstacle |
| ``/nav/costmap_local`` | foxglove.Grid | the same cost map in a window around the agent, every logged step (what a re-plan reacts to, at a fraction of the bytes) |
| ``/nav/path`` | foxglove.SceneUpdate | the current plan, a line strip on the floor |
| ``/nav/goal`` | foxglove.SceneUpdate | the current goal, a disc on the floor |
| ``/nav/affordance`` | foxglove.RawImage ``rgb8`` | the camera image tinted red by the predicted P(non-navigable) |

:class:`PlanLogWriter` writes the collect logs of actively sampled walks: the
contract plus ``/walk/costmap`` (the entropy cost map the walk planned on, same
encoding as ``/nav/costmap``) and ``/walk/plan`` (its path, as ``/nav/path``),
once per walk at its first frame.

All four are in the ``world`` frame (the affordance image in ``camera``), so
Foxglove's 3D panel shows the cost map under the ground-truth scene and both
poses. The cost map and the path are the agent's, built at its *estimated*
pose; the ground truth beside them is what lets a viewer see drift.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from foxglove_schemas_protobuf.Grid_pb2 import Grid
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap_protobuf.schema import build_file_descriptor_set

from . import topics as T
from .mcap.writer import ChunkedMcapWriter
from .walk_log import WalkLogWriter

COSTMAP = "/nav/costmap"
COSTMAP_LOCAL = "/nav/costmap_local"
PATH = "/nav/path"
GOAL = "/nav/goal"
AFFORDANCE = "/nav/affordance"

NAV_TOPICS: dict[str, type] = {COSTMAP: Grid, COSTMAP_LOCAL: Grid, PATH: SceneUpdate, GOAL: SceneUpdate, AFFORDANCE: RawImage}

COST_UNKNOWN, COST_OBSTACLE = 0, 255  # the two reserved values of the uint8 cost field
OVERLAY_SHADES = 8  # P(non-navigable) steps in the affordance overlay (0, 1/8, .., 1)
_PATH_RGBA = (1.0, 0.1, 0.9, 1.0)
_GOAL_RGBA = (0.1, 0.9, 0.2, 0.8)


def register_nav_topics(writer: ChunkedMcapWriter) -> dict[str, int]:
    """Register the /nav/ schemas and channels on ``writer``; return topic -> channel id."""
    schemas: dict[str, int] = {}
    channels = {}
    for topic, cls in NAV_TOPICS.items():
        name = cls.DESCRIPTOR.full_name
        if name not in schemas:
            data = build_file_descriptor_set(cls).SerializeToString()
            schemas[name] = writer.register_schema(name, "protobuf", data)
        channels[topic] = writer.register_channel(topic, "protobuf", schemas[name])
    return channels


def costmap_bytes(
    cost: np.ndarray,
    known: np.ndarray,
    origin: tuple[float, float],
    cell_size: float,
    max_cost: float,
    t_ns: int,
    window: tuple[int, int, int, int] | None = None,
) -> bytes:
    """A Grid of the cost map, cropped to the bounding box of ``known`` cells (or to ``window``).

    cost: (rows, cols) float32, ``inf`` = obstacle, rows along +y from ``origin``
    (the corner of cell (0, 0), world frame [m]); costs 1..``max_cost`` map to 1..254.
    window: (row0, col0, row1, col1), half-open, non-empty, inside the grid.
    """
    if window is not None:
        rows, cols = np.arange(window[0], window[2]), np.arange(window[1], window[3])
    elif not known.any():
        rows = cols = np.array([0])
    else:
        rows = np.flatnonzero(known.any(axis=1))
        cols = np.flatnonzero(known.any(axis=0))
    win = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
    c = cost[win]
    scaled = np.clip(1.0 + 253.0 * (np.where(np.isfinite(c), c, max_cost) - 1.0) / max(max_cost - 1.0, 1e-6), 1, 254)
    data = np.where(np.isinf(c), COST_OBSTACLE, scaled).astype(np.uint8)
    data[~known[win]] = COST_UNKNOWN
    msg = Grid(frame_id=T.WORLD_FRAME, column_count=data.shape[1], row_stride=data.shape[1], cell_stride=1)
    msg.timestamp.seconds, msg.timestamp.nanos = divmod(t_ns, 10**9)
    msg.pose.position.x = origin[0] + cols[0] * cell_size
    msg.pose.position.y = origin[1] + rows[0] * cell_size
    msg.pose.position.z = 0.01  # just above the floor, under the scene's patches
    msg.pose.orientation.w = 1.0
    msg.cell_size.x = msg.cell_size.y = cell_size
    msg.fields.append(PackedElementField(name="cost", offset=0, type=PackedElementField.UINT8))
    msg.data = np.ascontiguousarray(data).tobytes()
    return msg.SerializeToString()


def path_corners(path_xy: np.ndarray) -> np.ndarray:
    """(N, 2) -> (M, 2): the path without the points that lie on the segment between their neighbours.

    The same line for a viewer: A* paths run straight across many cells, and the
    dropped points were 3/4 of a plan's bytes.
    """
    p = np.asarray(path_xy, np.float64)
    if len(p) < 3:
        return p
    before, after = p[1:-1] - p[:-2], p[2:] - p[1:-1]
    turns = np.abs(before[:, 0] * after[:, 1] - before[:, 1] * after[:, 0]) > 1e-9
    backs = (before * after).sum(axis=1) <= 0  # a point where the path reverses is a corner too
    keep = np.concatenate([[True], turns | backs, [True]])
    return p[keep]


def path_bytes(path_xy: np.ndarray | None, t_ns: int) -> bytes:
    """A SceneUpdate with the plan as a line strip through its corners (entity ``path``; empty when there is none)."""
    update = SceneUpdate()
    entity = update.entities.add(frame_id=T.WORLD_FRAME, id="path")
    entity.timestamp.seconds, entity.timestamp.nanos = divmod(t_ns, 10**9)
    if path_xy is not None and len(path_xy) >= 2:
        line = entity.lines.add(type=0, thickness=0.05)  # LINE_STRIP, metres
        line.pose.orientation.w = 1.0
        line.color.r, line.color.g, line.color.b, line.color.a = _PATH_RGBA
        for x, y in path_corners(path_xy).tolist():
            p = line.points.add()
            p.x, p.y, p.z = x, y, 0.03
    return update.SerializeToString()


def goal_bytes(goal_xy: tuple[float, float] | None, t_ns: int) -> bytes:
    """A SceneUpdate with the goal as a flat disc (entity ``goal``; empty when there is none)."""
    update = SceneUpdate()
    entity = update.entities.add(frame_id=T.WORLD_FRAME, id="goal")
    entity.timestamp.seconds, entity.timestamp.nanos = divmod(t_ns, 10**9)
    if goal_xy is not None:
        cyl = entity.cylinders.add()
        cyl.pose.position.x, cyl.pose.position.y, cyl.pose.position.z = float(goal_xy[0]), float(goal_xy[1]), 0.05
        cyl.pose.orientation.w = 1.0
        cyl.size.x = cyl.size.y = 0.5
        cyl.size.z = 0.1
        cyl.bottom_scale = cyl.top_scale = 1.0
        cyl.color.r, cyl.color.g, cyl.color.b, cyl.color.a = _GOAL_RGBA
    return update.SerializeToString()


def affordance_overlay(rgb: np.ndarray, p_nonnav: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8: the camera image blended toward red where P(non-navigable) is high, in 9 shades.

    Blending a continuous P left every pixel a little different, and the image cost 9x
    the camera's compressed bytes; eighths of P look the same to a viewer and compress like the camera.
    """
    a = (0.7 / OVERLAY_SHADES * np.round(OVERLAY_SHADES * np.clip(p_nonnav, 0.0, 1.0)))[..., None]
    red = np.array([255.0, 0.0, 0.0])
    return (rgb.astype(np.float32) * (1.0 - a) + red * a).astype(np.uint8)


def affordance_bytes(rgb: np.ndarray, p_nonnav: np.ndarray, t_ns: int) -> bytes:
    """RawImage rgb8 of :func:`affordance_overlay`, in the ``camera`` frame."""
    img = affordance_overlay(rgb, p_nonnav)
    h, w = img.shape[:2]
    msg = RawImage(frame_id=T.CAMERA_FRAME, width=w, height=h, encoding="rgb8", step=3 * w, data=img.tobytes())
    msg.timestamp.seconds, msg.timestamp.nanos = divmod(t_ns, 10**9)
    return msg.SerializeToString()


class PlanLogWriter(WalkLogWriter):
    """A walk log of actively sampled walks: the contract plus ``/walk/costmap`` and ``/walk/plan``
    (``topics.PLAN_TOPICS``), encoded as the replays' cost map and path."""

    def __init__(self, path: str | Path, **options) -> None:
        """Same options as :class:`WalkLogWriter`."""
        super().__init__(path, extra_topics=T.PLAN_TOPICS, **options)

    def write_plan(
        self, cost: np.ndarray, known: np.ndarray, origin: tuple[float, float], cell_size: float, max_cost: float, path_xy: np.ndarray
    ) -> None:
        """Log the walk's cost map (as :func:`costmap_bytes` takes it) and planned path at the next frame's time
        (call it after ``begin_walk``, before the walk's first ``write_frame``)."""
        t = self.log_time_ns
        self._add(T.WALK_COSTMAP, t, costmap_bytes(cost, known, origin, cell_size, max_cost, t))
        self._add(T.WALK_PLAN, t, path_bytes(path_xy, t))


class ReplayWriter(WalkLogWriter):
    """A walk log with the /nav/ topics, whose events also say how an episode ended (``topics.REPLAY_END_KINDS``).
    Call :meth:`write_nav` for a step before its ``write_frame`` (or ``write_motion``)."""

    CONTRACT = T.REPLAY_TOPICS
    EVENT_KINDS = T.REPLAY_EVENT_KINDS

    def __init__(self, path: str | Path, **options) -> None:
        """Same options as :class:`WalkLogWriter`."""
        super().__init__(path, **options)
        self._channels.update(register_nav_topics(self._writer))

    def write_nav(
        self,
        *,
        plan: tuple[np.ndarray | None, tuple[float, float] | None] | None,
        costmap: tuple[np.ndarray, np.ndarray, tuple[float, float], float, float] | None = None,
        affordance: tuple[np.ndarray, np.ndarray] | None = None,
        local_window: tuple[int, int, int, int] | None = None,
        full_costmap: bool = True,
    ) -> None:
        """Log the planner's state at the next tick's time (a frame's or a motion tick's).

        plan: (path xy or None, goal xy or None) for ``/nav/path`` and ``/nav/goal``, or None when
        neither changed since they were last logged (a Foxglove seek shows the latest message of a topic)
        costmap: (cost, known, origin, cell_size, max_cost) as :func:`costmap_bytes` takes them, or None
        affordance: (rgb, P(non-navigable)) of the frame, or None
        local_window: (row0, col0, row1, col1) of ``costmap`` to log on ``/nav/costmap_local``, or None
        full_costmap: whether to log the whole (observed) ``costmap`` on ``/nav/costmap`` too
        """
        t = self.log_time_ns
        if plan is not None:
            self._add(PATH, t, path_bytes(plan[0], t))
            self._add(GOAL, t, goal_bytes(plan[1], t))
        if costmap is not None and local_window is not None:
            self._add(COSTMAP_LOCAL, t, costmap_bytes(*costmap, t_ns=t, window=local_window))
        if costmap is not None and full_costmap:
            self._add(COSTMAP, t, costmap_bytes(*costmap, t_ns=t))
        if affordance is not None:
            self._add(AFFORDANCE, t, affordance_bytes(*affordance, t_ns=t))
