"""Walk logs: one MCAP file holds one map's block of walks, logged back to back (docs/design.md §4).

Writing: :class:`WalkLogWriter` (a context manager) logs each walk's frames with
the topics of :mod:`l2m.datasets.topics`; a chunk is closed every few frames and at
each walk's end, so a killed writer loses at most those frames.

Reading: :func:`read_walks` streams a log one :class:`Walk` at a time, reading
records in file order (never the whole file), and still reads a truncated log
up to its cut. :class:`LogStream` is the record layer underneath, shared with
``inspect``.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np
from l2m.sim.camera import PinholeCamera
from l2m.sim.types import Feedback, Observation, StepInfo
from l2m.sim.world import WorldMap

import l2m
from l2m.errors import ConfigError

from . import topics as T
from .encoding import depth_from_mm
from .errors import LogError, TruncatedLogWarning
from .mcap import codec, scene
from .mcap.reader import LogStream, open_stream, read_summary
from .mcap.tee import Mirror, TeeWriter
from .mcap.writer import ChunkedMcapWriter

METADATA_NAME = "l2m"  # keys: map_seed, config (JSON), code_version; ground_truth "false" in a log without it
GROUND_TRUTH_KEY = "ground_truth"
COUNTS_NAME = "l2m.counts"  # written at finish: walks, frames, and event counts
LIBRARY = f"l2m/{l2m.__version__}"
FRAME_TOPICS = (T.RGB, T.DEPTH, T.ODOMETRY, T.FEEDBACK)  # the topics of every frame
SENSOR_TOPICS = (T.RGB, T.DEPTH, T.ODOMETRY)  # a tick with none of these is a motion tick (see WalkLogWriter.write_motion)


def walk_id(map_seed: int, walk_index: int) -> str:
    """The id of a walk, e.g. ``m0007-w0003``."""
    return f"m{map_seed:04d}-w{walk_index:04d}"


@dataclass(frozen=True)
class WalkEvent:
    """Something that happened in a walk. kind in topics.EVENT_KINDS; damage is 0 unless kind == "damage"."""

    step: int
    kind: str
    damage: float = 0.0


def step_events(step: int, feedback: Feedback) -> list[WalkEvent]:
    """The events a step's feedback reports: ``damage`` (with the health lost), then ``bump``."""
    damage = [WalkEvent(step, "damage", float(feedback.damage))] if feedback.damage > 0 else []
    return damage + ([WalkEvent(step, "bump")] if feedback.bump else [])


@dataclass(frozen=True)
class Frame:
    """One logged frame of a walk.

    step: 0 = the frame at reset
    log_time_ns: MCAP log time [ns]
    rgb: (H, W, 3) uint8, read-only
    depth: (H, W) float32 horizontal range [m], 0 = no reading
    pose: estimated (odometry) pose (x, y, theta) [m, m, rad]
    action: the action taken after this frame; None for a walk's last frame and in a robot's log
    feedback: result of the previous action (zeros at step 0)
    gt_navigability: (H, W) bool ground truth, only with ``ground_truth=True`` and a log that has it; for measuring only
    true_pose: ground-truth pose, likewise
    """

    step: int
    log_time_ns: int
    rgb: np.ndarray
    depth: np.ndarray
    pose: tuple[float, float, float]
    action: int | None
    feedback: Feedback
    gt_navigability: np.ndarray | None = None
    true_pose: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class Walk:
    """One walk: its frames and events (a replay's events of the steps between its frames too).
    ``camera`` is rebuilt from the logged calibration ``K``."""

    walk_id: str
    map_seed: int
    walk_index: int
    camera: PinholeCamera
    K: np.ndarray
    frames: list[Frame]
    events: list[WalkEvent]
    source: str


class WalkLogWriter:
    """Write one walk log. Use as a context manager; :meth:`finish` is safe to call twice.

    ``CONTRACT`` and ``EVENT_KINDS``: the topics it registers and the event kinds it takes (a replay's
    :class:`~l2m.datasets.replay_log.ReplayWriter` has its own).

    path: the file to write (collect passes ``atomic_path``'s temporary name)
    camera: the camera model of every frame
    map_seed, config: recorded in the ``l2m`` metadata with the code version
    world: the map, for the static ``/gt/scene`` logged with the first walk (None: no scene)
    flush_every: close a chunk after this many frames (a killed writer loses at most these)
    extra_topics: optional topics registered after the contract's (e.g. ``topics.PLAN_TOPICS``)
    mirror: also hand every schema, channel and message to this (the live view), see :mod:`l2m.datasets.mcap.tee`
    ground_truth: False for a log without ground truth (a robot's, imported): frames are written with
        ``info=None``, and the ``l2m`` metadata says ``ground_truth: false`` so that readers know
    """

    CONTRACT: tuple[T.TopicSpec, ...] = T.TOPICS
    EVENT_KINDS: tuple[str, ...] = T.EVENT_KINDS

    def __init__(
        self,
        path: str | Path,
        *,
        camera: PinholeCamera,
        map_seed: int,
        config: dict,
        world: WorldMap | None = None,
        flush_every: int = 8,
        extra_topics: Sequence[T.TopicSpec] = (),
        mirror: Mirror | None = None,
        ground_truth: bool = True,
    ) -> None:
        if flush_every < 1:
            raise ValueError(f"flush_every must be >= 1, got {flush_every}")
        self.path = Path(path)
        self.map_seed = map_seed
        self._flush_every = flush_every
        self._encoder = codec.MessageEncoder(camera)
        self._world = world
        self._file: BinaryIO = open(self.path, "wb")
        # zstd level 1: walk logs are dominated by noisy 16-bit depth, which level 1 compresses
        # 1.4x faster than mcap's level 3 for ~5 % more bytes (sim frames at 96x72).
        self._writer = ChunkedMcapWriter(self._file, zstd_level=1)
        if mirror is not None:
            self._writer = TeeWriter(self._writer, mirror)
        self._writer.start(profile="", library=LIBRARY)
        metadata = {"map_seed": str(map_seed), "config": json.dumps(config, sort_keys=True), "code_version": l2m.__version__}
        self.ground_truth = ground_truth
        if not ground_truth:
            metadata[GROUND_TRUTH_KEY] = "false"
        self._writer.add_metadata(METADATA_NAME, metadata)
        self._channels = codec.register_topics(self._writer, self.CONTRACT + tuple(extra_topics))
        self._tick = 0
        self._stamp_ns: int | None = None  # the next frame's log time, when the caller sets it (see stamp)
        self._last_ns: int | None = None
        self._unflushed = 0
        self._walk_id: str | None = None
        self._walk_index = 0
        self._frame_step: int | None = None  # a frame begun and not yet ended (see begin_frame)
        self._frame_monsters: np.ndarray | None = None
        self.counts = {"walks": 0, "frames": 0} | {kind: 0 for kind in self.EVENT_KINDS if kind != "start"}
        self._finished = False

    def __enter__(self) -> WalkLogWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.finish()
        else:
            self._file.close()

    @property
    def log_time_ns(self) -> int:
        """Log time of the next frame: the one :meth:`stamp` set, else the sim's ``LOG_EPOCH_NS + tick * STEP_NS``."""
        if self._stamp_ns is not None:
            return self._stamp_ns
        return T.LOG_EPOCH_NS + self._tick * T.STEP_NS

    def stamp(self, t_ns: int) -> None:
        """Log the next frame (and a walk begun before it) at ``t_ns`` [ns], e.g. a robot image's ``header.stamp``.
        Stamps must increase: the reader groups a frame's messages by their log time."""
        if self._last_ns is not None and t_ns <= self._last_ns:
            raise ValueError(f"log time {t_ns} ns does not follow the previous frame's {self._last_ns} ns")
        self._stamp_ns = t_ns

    def _add(self, topic: str, t_ns: int, data: bytes) -> None:
        self._writer.add_message(self._channels[topic], t_ns, data, t_ns)

    def begin_walk(self, walk_index: int, goal: tuple[float, float, float] | None = None) -> str:
        """Start a walk at the next frame: calibration, goal, the ``start`` event (and, for the first walk of
        the file, the static scene). Returns the walk's id."""
        t = self.log_time_ns
        self._walk_id, self._walk_index = walk_id(self.map_seed, walk_index), walk_index
        self._add(T.CALIBRATION, t, self._encoder.calibration(t))
        if self._world is not None and self.counts["walks"] == 0:
            # Once per file: 50-100 kB of primitives; a Foxglove seek backfills the latest message per topic.
            self._add(T.SCENE, t, scene.StaticScene(self._world).encode(t))
        if goal is not None:
            self._add(T.GOAL, t, self._encoder.pose(goal, t))
        self._event(t, WalkEvent(0, "start"))
        self.counts["walks"] += 1
        return self._walk_id

    def _event(self, t_ns: int, event: WalkEvent) -> None:
        msg = {"walk_id": self._walk_id, "walk_index": self._walk_index, "step": event.step, "kind": event.kind, "damage": event.damage}
        self._add(T.EVENTS, t_ns, codec.encode_json(msg))

    def write_frame(
        self,
        step: int,
        obs: Observation,
        feedback: Feedback,
        info: StepInfo | None,
        action: int | None,
        events: Sequence[WalkEvent] = (),
        *,
        last: bool | None = None,
    ) -> None:
        """Log one frame: what the agent sensed, the feedback of its last action, the action it takes next
        (None ends the walk, unless ``last`` says otherwise: a robot's log has no discrete actions), the
        frame's events, and the ground truth under ``/gt/``."""
        self.begin_frame(step, obs, feedback, info)
        self.end_frame(action, events, last=last)

    def begin_frame(self, step: int, obs: Observation, feedback: Feedback, info: StepInfo | None) -> None:
        """The first half of :meth:`write_frame`: the frame's messages up to its action.

        Teleop logs a frame in two halves, so that a mirror shows the frame
        before the person chooses the action that ends it.
        """
        if self._walk_id is None:
            raise RuntimeError("write_frame before begin_walk")
        if self._frame_step is not None:
            raise RuntimeError("begin_frame twice without end_frame")
        t = self.log_time_ns
        enc = self._encoder
        self._add(T.RGB, t, enc.rgb(obs.rgb, t))
        self._add(T.DEPTH, t, enc.depth(obs.depth, t))
        if (info is None) == self.ground_truth:
            raise ValueError("a frame's ground truth (info) must be given exactly when the log has ground truth")
        if info is not None:
            self._add(T.NAVIGABILITY, t, enc.navigability(info.navigability, t))
        self._add(T.TF, t, enc.transforms(obs.odometry, None if info is None else info.true_pose, t))
        self._add(T.ODOMETRY, t, enc.pose(obs.odometry, t))
        self._add(T.FEEDBACK, t, codec.feedback_json(self._walk_id, step, feedback.damage, feedback.bump, feedback.health))
        self._frame_step, self._frame_monsters = step, None if info is None else info.monsters

    def end_frame(self, action: int | None, events: Sequence[WalkEvent] = (), *, last: bool | None = None) -> None:
        """The second half of :meth:`write_frame`: the action (None ends the walk unless ``last`` is False), the monsters, the events."""
        if self._frame_step is None:
            raise RuntimeError("end_frame without begin_frame")
        self._end_tick(action, events)
        self.counts["frames"] += 1
        self._unflushed += 1
        ends = action is None if last is None else last
        if ends:
            self._walk_id = None
        if ends or self._unflushed >= self._flush_every:
            self._writer.flush()
            self._unflushed = 0

    def write_motion(self, step: int, obs: Observation, feedback: Feedback, info: StepInfo, action: int, events: Sequence[WalkEvent] = ()) -> None:
        """Log a step that is not a frame, at the next tick: the poses (``/tf``), the step's feedback, its action,
        the monsters and its events; no images.

        A replay logs every k-th step as a frame and the steps between this way:
        the 3D view moves at the simulation's rate, and the action, feedback and events of
        every step are there at the step's own log time, for a few per cent of a frame's bytes
        (the noisy depth image dominates those). :func:`read_walks` takes such a tick's events and no frame.
        """
        if self._walk_id is None:
            raise RuntimeError("write_motion before begin_walk")
        if self._frame_step is not None:
            raise RuntimeError("write_motion inside a begun frame")
        t = self.log_time_ns
        self._add(T.TF, t, self._encoder.transforms(obs.odometry, info.true_pose, t))
        self._add(T.FEEDBACK, t, codec.feedback_json(self._walk_id, step, feedback.damage, feedback.bump, feedback.health))
        self._frame_step, self._frame_monsters = step, info.monsters
        self._end_tick(action, events)

    def _end_tick(self, action: int | None, events: Sequence[WalkEvent]) -> None:
        """Log the begun tick's action (None: none), monsters and events; move to the next tick."""
        for event in events:
            if event.kind not in self.EVENT_KINDS[1:]:  # "start" is begin_walk's
                raise ValueError(f"event kind must be one of {', '.join(self.EVENT_KINDS[1:])}, got {event.kind!r}")
        t = self.log_time_ns
        if action is not None:
            self._add(T.ACTION, t, codec.action_json(self._walk_id, self._frame_step, action))
        if self._frame_monsters is not None:
            self._add(T.MONSTERS, t, self._encoder.monsters(self._frame_monsters, t))
        self._frame_step, self._frame_monsters = None, None
        for event in events:
            self._event(t, event)
            self.counts[event.kind] += 1
        self._tick += 1
        self._last_ns, self._stamp_ns = t, None

    def finish(self) -> None:
        """Write the counts, the summary and the footer, and close the file."""
        if self._finished:
            return
        self._writer.add_metadata(COUNTS_NAME, {k: str(v) for k, v in self.counts.items()})
        self._writer.finish()
        self._file.close()
        self._finished = True


def _camera_from_calibration(data: bytes, mount: tuple, where: str) -> tuple[PinholeCamera, np.ndarray]:
    """The camera of a walk: the logged K (any pinhole, contract pixel convention) on the logged agent -> camera mount."""
    msg = codec.decode_calibration(data)
    K = np.array(msg.K, dtype=np.float64).reshape(3, 3)
    if not (K[0, 0] > 0 and K[1, 1] > 0 and K[0, 1] == 0 and K[1, 0] == 0 and K[2].tolist() == [0.0, 0.0, 1.0]):
        raise LogError(f"{where}: calibration K={K.ravel().tolist()} is not a pinhole camera matrix")
    if any(msg.D):
        raise LogError(f"{where}: calibration has distortion D={list(msg.D)}; walk logs hold undistorted images")
    try:
        camera = PinholeCamera.from_K(msg.width, msg.height, K, **PinholeCamera.mount_from_transform(*mount))
    except ConfigError as exc:
        raise LogError(f"{where}: calibration {exc}") from None
    return camera, K


class _WalkAssembler:
    """Turns one log's ticks (messages sharing a log time) into walks."""

    def __init__(self, path: Path, map_seed: int, ground_truth: bool) -> None:
        self.path = path
        self.map_seed = map_seed
        self.ground_truth = ground_truth
        self.calibration: bytes | None = None
        self.walk: Walk | None = None
        self.walks_done = 0
        self.frames_done = 0

    def add(self, t_ns: int, msgs: dict[str, list[bytes]], strict: bool) -> Walk | None:
        """Add one tick; returns the previous walk when this tick starts a new one.

        ``strict``: a tick that lacks a frame's messages is an error (False for
        the last tick of a truncated log, which is dropped instead).
        """
        where = f"{self.path} at log time {t_ns}"
        done = None
        if T.CALIBRATION in msgs:
            self.calibration = msgs[T.CALIBRATION][-1]
        events = [codec.decode_json(m) for m in msgs.get(T.EVENTS, ())]
        for ev in events:
            if ev["kind"] == "start":
                done = self.close()
                if self.calibration is None:
                    raise LogError(f"{where}: walk {ev['walk_id']} starts without a {T.CALIBRATION} message")
                if T.TF not in msgs:
                    raise LogError(f"{where}: walk {ev['walk_id']} starts without {T.TF}")
                mount = codec.decode_transform(msgs[T.TF][0], T.CAMERA_FRAME)
                if mount is None:
                    raise LogError(f"{where}: {T.TF} lacks the agent -> camera transform")
                camera, K = _camera_from_calibration(self.calibration, mount, where)
                self.walk = Walk(ev["walk_id"], self.map_seed, int(ev["walk_index"]), camera, K, [], [], self.path.name)
        if not any(t in msgs for t in SENSOR_TOPICS):  # a motion tick (see WalkLogWriter.write_motion): its events, no frame
            if events:
                if self.walk is None:
                    raise LogError(f"{where}: events before any walk start event")
                self._add_events(events)
            return done
        missing = [t for t in FRAME_TOPICS if t not in msgs]
        if self.ground_truth:
            missing += [t for t in (T.NAVIGABILITY, T.TF) if t not in msgs]
        if missing:
            if strict:
                raise LogError(f"{where}: frame lacks {', '.join(missing)}")
            return done
        if self.walk is None:
            raise LogError(f"{where}: frame before any walk start event")
        self.walk.frames.append(self._frame(t_ns, msgs, where))
        self._add_events(events)
        self.frames_done += 1
        return done

    def _add_events(self, events: list[dict]) -> None:
        self.walk.events.extend(WalkEvent(int(e["step"]), e["kind"], float(e["damage"])) for e in events if e["kind"] != "start")

    def _frame(self, t_ns: int, msgs: dict[str, list[bytes]], where: str) -> Frame:
        walk = self.walk
        cam = walk.camera
        fb = codec.decode_json(msgs[T.FEEDBACK][0])
        if fb["walk_id"] != walk.walk_id:
            raise LogError(f"{where}: feedback of walk {fb['walk_id']} inside walk {walk.walk_id}")
        images = {}
        for topic, encoding in ((T.RGB, "rgb8"), (T.DEPTH, "16UC1"), (T.NAVIGABILITY, "mono8")):
            if topic == T.NAVIGABILITY and not self.ground_truth:
                continue
            msg = codec.decode_image(msgs[topic][0], topic, where)
            if (msg.width, msg.height) != (cam.width, cam.height) or msg.encoding != encoding:
                raise LogError(
                    f"{where}: {topic} is {msg.width}x{msg.height} {msg.encoding}, "
                    f"calibration says {cam.width}x{cam.height} ({encoding} expected)"
                )
            images[topic] = codec.image_array(msg)
        action = None
        if T.ACTION in msgs:
            action = int(codec.decode_json(msgs[T.ACTION][0])["action"])
        gt_nav = true_pose = None
        if self.ground_truth:
            gt_nav = images[T.NAVIGABILITY] > 127
            x, y, _, yaw = codec.decode_transforms(msgs[T.TF][0])[T.AGENT_TRUE_FRAME]
            true_pose = (x, y, yaw)
        return Frame(
            step=int(fb["step"]),
            log_time_ns=t_ns,
            rgb=images[T.RGB],
            depth=depth_from_mm(images[T.DEPTH]),
            pose=codec.decode_pose(msgs[T.ODOMETRY][0]),
            action=action,
            feedback=Feedback(damage=float(fb["damage"]), bump=bool(fb["bump"]), health=float(fb["health"])),
            gt_navigability=gt_nav,
            true_pose=true_pose,
        )

    def close(self) -> Walk | None:
        """End the walk in progress; returns it unless it has no frames."""
        walk, self.walk = self.walk, None
        if walk is not None and walk.frames:
            self.walks_done += 1
            return walk
        return None


def read_walks(path: str | Path, *, ground_truth: bool = False) -> Iterator[Walk]:
    """Stream the walks of one log, one :class:`Walk` at a time.

    A truncated log yields the walks before the cut (and the whole frames of the
    walk it cuts, which then lacks its end event) and then warns with
    :class:`TruncatedLogWarning`. Raises :class:`LogError` for a file that is not
    MCAP, lacks a required topic, or holds inconsistent messages.
    ``ground_truth=True`` adds ``gt_navigability`` and ``true_pose``: for measuring only; a log
    written without ground truth (a robot's) leaves them None.
    """
    path = Path(path)
    summary = read_summary(path) if path.is_file() else None
    if summary is not None:
        present = {ch.topic for ch in summary.channels.values()}
        missing = [t for t in T.REQUIRED_TOPICS if t not in present]
        if missing:
            raise LogError(f"{path}: not a walk log, it lacks the topics {', '.join(missing)}")
    with open_stream(path) as stream:
        assembler: _WalkAssembler | None = None
        tick_time, tick = None, {}
        for topic, t_ns, data in stream.messages():
            if assembler is None:
                logged_truth = stream.metadata.get(METADATA_NAME, {}).get(GROUND_TRUTH_KEY) != "false"
                assembler = _WalkAssembler(path, _map_seed(stream, path), ground_truth and logged_truth)
            if t_ns != tick_time:
                if tick:
                    walk = _add_tick(assembler, tick_time, tick, strict=True)
                    if walk is not None:
                        yield walk
                tick_time, tick = t_ns, {}
            tick.setdefault(topic, []).append(data)
        if assembler is None:
            if stream.complete:
                raise LogError(f"{path}: a walk log without messages")
            warnings.warn(TruncatedLogWarning(f"{path}: truncated MCAP ({stream.cut}); no walk was readable"), stacklevel=2)
            return
        if tick:
            walk = _add_tick(assembler, tick_time, tick, strict=stream.complete)
            if walk is not None:
                yield walk
        last = assembler.close()
        if last is not None:
            yield last
        if not stream.complete:
            partial = last is not None and not any(e.kind in T.REPLAY_END_KINDS for e in last.events)  # a walk log's ends and a replay's
            whole = assembler.walks_done - partial
            cut_walk = f", and {len(last.frames)} frames of walk {last.walk_id} it cuts" if partial else ""
            warnings.warn(
                TruncatedLogWarning(
                    f"{path}: truncated MCAP ({stream.cut}); read {whole} whole walks{cut_walk} "
                    f"({assembler.frames_done} frames in all)"
                ),
                stacklevel=2,
            )


def _add_tick(assembler: _WalkAssembler, t_ns: int, tick: dict[str, list[bytes]], strict: bool) -> Walk | None:
    try:
        return assembler.add(t_ns, tick, strict)
    except (KeyError, ValueError, TypeError) as exc:
        # protobuf DecodeError and json errors are ValueErrors; a missing JSON key is a KeyError
        raise LogError(f"{assembler.path} at log time {t_ns}: malformed message ({type(exc).__name__}: {exc})") from None


def _map_seed(stream: LogStream, path: Path) -> int:
    meta = stream.metadata.get(METADATA_NAME)
    if meta is None or "map_seed" not in meta:
        raise LogError(f"{path}: no '{METADATA_NAME}' metadata record with the map seed before the first message")
    try:
        return int(meta["map_seed"])
    except ValueError:
        raise LogError(f"{path}: map_seed {meta['map_seed']!r} in the metadata is not an integer") from None
