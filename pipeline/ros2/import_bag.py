"""``import-ros2``: a rosbag2 of a robot's RGB-D camera, odometry and feedback -> one walk log in the topic contract.

    report = import_ros2(Ros2ImportConfig(), ["runs/bags/hall"], "runs/robot-logs")

Work unit = one bag = one walk log ``<bag stem>.mcap``, written under a
temporary name and renamed when complete. Its recipe (the bag's sha256 and the
import options, :func:`recipe`) is the log's ``config`` metadata: a re-run skips
a log whose recipe matches, refuses one with another recipe (or re-imports it
with ``overwrite``), before anything is written.

One read of the bag (docs/design.md, "ROS 2 bags"; :mod:`.stream`): its bytes
are hashed as they are read, the small topics (``/tf_static``, the poses, the
feedback, the walk starts) go into tracks, and every image is resized as it is
read and spooled to an unnamed temporary file beside the log (uncompressed:
48 kB a frame at 96x72, 3 % of a 640x480 RGB-D bag). The log is written after
the read, when the bag's sha256 (the recipe, the map seed) and every pose are
known, so memory does not grow with the bag. Only the first camera info is read
before, for the image checks and the undistortion. A frame is a colour image
and the depth image nearest its ``header.stamp`` (within ``pair_tolerance``), at the pose
interpolated to that stamp; its log time is the colour stamp. The depth, along
the optical axis in the bag, becomes the contract's range
(:meth:`l2m.sim.camera.PinholeCamera.range_from_axial`).
"""

from __future__ import annotations

import bisect
import itertools
import json
import os
import tempfile
import time
from array import array
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from l2m.datasets.errors import DatasetError
from l2m.datasets.files import atomic_path, write_json_atomic
from l2m.datasets.mcap.reader import read_metadata
from l2m.datasets.walk_log import METADATA_NAME, WalkLogWriter, step_events
from l2m.pipeline.executor import UnitFailure, run_units
from l2m.pipeline.progress import stage_progress
from l2m.pipeline.stage import is_done, recipe_of
from l2m.sim.camera import PinholeCamera
from l2m.sim.types import Feedback, Observation

from .bag import Bag, Ros2Error, open_bag
from .config import Ros2ImportConfig
from .images import Undistorter, colour_image, depth_image, depth_metres, resize_colour, resize_depth
from .stream import BagRead, Key, bag_sha256
from .tf import PoseTrack, StaticTree, stamp_ns

REPORT_NAME = "import-ros2.json"
TOPIC_KINDS = {  # option -> what its topic must carry (bag.TYPES)
    "rgb_topic": "image", "depth_topic": "depth", "camera_info_topic": "camera_info", "odom_topic": "odometry",
    "bump_topic": "bool", "damage_topic": "float", "takeover_topic": "bool",
}
TF, TF_STATIC = "/tf", "/tf_static"
DISTORTION_MODELS = ("plumb_bob", "rational_polynomial")  # the OpenCV model, 5 or 8 coefficients
NS = 1_000_000_000


def recipe(config: Ros2ImportConfig, bag: Path, sha256: str) -> dict:
    """What a walk log imported from ``bag`` is made from (stored as its ``config`` metadata)."""
    return {"stage": "import-ros2", "bag": bag.name, "bag_sha256": sha256, "import": recipe_of(config)}


def output_name(bag: Path) -> str:
    return f"{bag.stem if bag.is_file() else bag.name}.mcap"


@dataclass(frozen=True)
class ImportUnit:
    """One bag to import into one walk log (plain values: picklable for any executor)."""

    bag: str
    log: str
    sha256: str  # the bag's, where its log was there to check; "" = the import computes it
    config: Ros2ImportConfig


@dataclass
class _Frame:
    t_ns: int
    rgb: np.ndarray
    depth: np.ndarray  # range [m]
    pose: tuple[float, float, float]
    walk: int


class _Pairs:
    """Pairs colour and depth images by nearest stamp within a tolerance, streaming (a window of pending images)."""

    def __init__(self, tolerance_ns: int) -> None:
        self.tol = tolerance_ns
        self.rgb: deque[tuple[int, np.ndarray]] = deque()
        self.depth: deque[tuple[int, np.ndarray]] = deque()
        self.latest_depth = -(1 << 62)
        self.latest_rgb = -(1 << 62)
        self.unpaired = {"rgb": 0, "depth": 0}

    def add(self, kind: str, t_ns: int, image: np.ndarray) -> None:
        if kind == "rgb":
            self.rgb.append((t_ns, image))
            self.latest_rgb = max(self.latest_rgb, t_ns)
        else:
            self.depth.append((t_ns, image))
            self.latest_depth = max(self.latest_depth, t_ns)
            while not self.rgb and self.depth and self.depth[0][0] < self.latest_rgb - self.tol:
                self.depth.popleft()  # older than every colour image still to come
                self.unpaired["depth"] += 1

    def ready(self, final: bool = False):
        """Yield (stamp, rgb, depth) for each colour image no later depth image can pair better."""
        while self.rgb and (final or self.latest_depth > self.rgb[0][0] + self.tol):
            t, rgb = self.rgb.popleft()
            while self.depth and self.depth[0][0] < t - self.tol:
                self.depth.popleft()
                self.unpaired["depth"] += 1
            best = None
            for i, (td, _) in enumerate(self.depth):
                if td > t + self.tol:
                    break
                if best is None or abs(td - t) < abs(self.depth[best][0] - t):
                    best = i
            if best is None:
                self.unpaired["rgb"] += 1
                continue
            for _ in range(best):
                self.depth.popleft()
                self.unpaired["depth"] += 1
            yield t, rgb, self.depth.popleft()[1]
        if final:
            self.unpaired["depth"] += len(self.depth)
            self.depth.clear()


class _Spool:
    """The resized images of one read, on disk (an unnamed temporary file) until the log is written, with their
    order keys: :meth:`images` gives them back in rosbags' reading order (see :mod:`.stream`)."""

    def __init__(self, file: BinaryIO, width: int, height: int) -> None:
        self.file = file
        self.shapes = {"rgb": ((height, width, 3), np.dtype(np.uint8)), "depth": ((height, width), np.dtype(np.float32))}
        self.index = array("q")  # per image: the key's four fields, the stamp [ns], the image's offset in the file
        self.kinds = bytearray()  # 0 = rgb, 1 = depth
        self.size = 0

    def add(self, key: Key, kind: str, stamp: int, image: np.ndarray) -> None:
        shape, dtype = self.shapes[kind]
        assert image.shape == shape and image.dtype == dtype, (image.shape, image.dtype)
        self.index.extend((*key, stamp, self.size))
        self.kinds.append(kind == "depth")
        self.size += self.file.write(np.ascontiguousarray(image).data)

    def images(self) -> Iterator[tuple[str, int, np.ndarray]]:
        """(kind, stamp [ns], image) of every image, in key order."""
        fd = self.file.fileno()
        f0, f1, f2, f3, stamps, offsets = np.frombuffer(self.index, dtype=np.int64).reshape(-1, 6).T
        for i in np.lexsort((f3, f2, f1, f0)).tolist():
            kind = "depth" if self.kinds[i] else "rgb"
            shape, dtype = self.shapes[kind]
            data = os.pread(fd, int(np.prod(shape)) * dtype.itemsize, int(offsets[i]))
            yield kind, int(stamps[i]), np.frombuffer(data, dtype=dtype).reshape(shape)


class _BagImport:
    """One bag's import: one read of the bag into tracks and a spool of resized images, then the frames."""

    def __init__(self, bag: Bag, config: Ros2ImportConfig) -> None:
        self.bag, self.config = bag, config
        self.info: Any = None
        self.tree = StaticTree()
        self.track = PoseTrack()
        self.feedback: list[tuple[int, str, float]] = []  # (bag time [ns], kind, value)
        self.walk_starts: list[int] = []
        self.sha256 = ""
        self.counts = {"frames": 0, "walks": 0, "unpaired_rgb": 0, "unpaired_depth": 0, "no_pose": 0, "out_of_order": 0,
                       "before_first_walk": 0, "bumps": 0, "takeovers": 0, "damage_events": 0}

    def where(self, topic: str) -> str:
        return f"{self.bag.path}: topic {topic}"

    def check_topics(self) -> None:
        cfg = self.config
        for option, topic in cfg.topics().items():
            self.bag.require(topic, option, TOPIC_KINDS.get(option))  # the walk start topic: any message type
        if not cfg.odom_topic:
            self.bag.require(TF, "odom_frame", "tf")

    def lens(self) -> tuple[PinholeCamera, Undistorter | None]:
        """The first camera info (read on its own, before the one read): the colour camera's K at full size, and
        the undistorter if one is needed. The mount waits for ``/tf_static`` (:meth:`camera`)."""
        where = self.where(self.config.camera_info_topic)
        self.info = next((msg for _, _, msg in self.bag.messages([self.config.camera_info_topic])), None)
        if self.info is None:
            raise Ros2Error(f"{where}: no CameraInfo message")
        info = self.info
        D = np.asarray(info.d, dtype=np.float64)
        undistorter = None
        if np.any(D != 0):
            if info.distortion_model not in DISTORTION_MODELS:
                raise Ros2Error(f"{where}: unsupported distortion model {info.distortion_model!r} ({' or '.join(DISTORTION_MODELS)})")
            if not self.config.undistort:
                raise Ros2Error(f"{where}: {info.distortion_model} distortion D={D.tolist()} is not zero; pass --undistort or record rectified images")
            undistorter = Undistorter(np.asarray(info.k, dtype=np.float64).reshape(3, 3), D, info.width, info.height)
        return PinholeCamera.from_ros(int(info.width), int(info.height), np.asarray(info.k)), undistorter

    def read(self, spool: _Spool, full: PinholeCamera, undistorter: Undistorter | None) -> None:
        """The one read of the bag: the tracks, and every image checked, resized and spooled; sets ``sha256``."""
        cfg = self.config
        feedback = {topic: kind for kind, topic in cfg.feedback_topics().items()}
        images = {cfg.rgb_topic: "rgb", cfg.depth_topic: "depth"}
        topics = [*images, cfg.camera_info_topic, TF_STATIC, cfg.odom_topic or TF, *feedback, *([cfg.walk_start_topic] if cfg.walk_start_topic else [])]
        small = full.resized(*cfg.camera_size)  # its K; the mount (not known yet) does not change the depth conversion
        range_per_axial = small.range_from_axial(np.ones(small.width, dtype=np.float32))  # (W,), once for every image
        msgtype = self.bag.connections[cfg.rgb_topic].msgtype
        static: list[tuple[Key, Any]] = []
        info: tuple[Key, bytes] | None = None  # the first camera info, decoded once the read is over
        read = BagRead(self.bag, topics)
        for key, topic, t_ns, raw in read:
            if topic == cfg.walk_start_topic:
                self.walk_starts.append(t_ns)
            if topic == cfg.camera_info_topic:
                if info is None or key < info[0]:
                    info = (key, bytes(raw))
                continue
            msg = self.bag.decode(topic, raw)
            kind = images.get(topic)
            if kind is not None:
                image = self._image(kind, msg, msgtype, full, (small.width, small.height), range_per_axial, undistorter)
                spool.add(key, kind, stamp_ns(msg.header), image)
            elif topic == TF_STATIC:
                static.append((key, msg.transforms))
            elif topic == TF and not cfg.odom_topic:
                for tr in msg.transforms:
                    if tr.header.frame_id == cfg.odom_frame and tr.child_frame_id == cfg.base_frame:
                        self.track.add(stamp_ns(tr.header), tr.transform.translation, tr.transform.rotation)
            elif topic == cfg.odom_topic:
                self.track.add(stamp_ns(msg.header), msg.pose.pose.position, msg.pose.pose.orientation)
            if topic in feedback:
                value = float(msg.data)  # Bool True = 1.0; a Float32 damage
                if value > 0:
                    self.feedback.append((t_ns, feedback[topic], value))
        self.sha256 = read.sha256
        if info is None or not _same_camera(self.bag.decode(cfg.camera_info_topic, info[1]), self.info):
            raise Ros2Error(f"{self.where(cfg.camera_info_topic)}: the bag changed while it was read (its first camera info differs)")
        for _, transforms in sorted(static, key=lambda s: s[0]):  # in reading order: a later link replaces an earlier one
            for tr in transforms:
                self.tree.add(tr)
        if len(self.track) < 2:
            source = f"topic {cfg.odom_topic}" if cfg.odom_topic else f"topic {TF}: {cfg.odom_frame} -> {cfg.base_frame}"
            raise Ros2Error(f"{self.bag.path}: {source} has {len(self.track)} poses; at least 2 are needed to interpolate")
        self.track.finish()
        self.feedback.sort()
        self.walk_starts.sort()

    def _image(self, kind: str, msg: Any, msgtype: str, full: PinholeCamera, size: tuple[int, int], range_per_axial: np.ndarray,
               undistorter: Undistorter | None) -> np.ndarray:
        """One image message -> the log's resized colour (uint8) or range [m] (float32): resized to ``size`` (W, H);
        a depth times ``range_per_axial`` (:meth:`~l2m.sim.camera.PinholeCamera.range_from_axial` of ones)."""
        where = self.where(self.config.rgb_topic if kind == "rgb" else self.config.depth_topic)
        frame_id = self.info.header.frame_id
        if msg.header.frame_id != frame_id:
            raise Ros2Error(f"{where}: frame_id {msg.header.frame_id} is not the camera info's {frame_id} (depth must be aligned to colour)")
        image = colour_image(msg, msgtype, where) if kind == "rgb" else depth_image(msg, where)
        if image.shape[:2] != (full.height, full.width):
            raise Ros2Error(f"{where}: image is {image.shape[1]}x{image.shape[0]}, the camera info says {full.width}x{full.height}")
        if kind == "rgb":
            return resize_colour(undistorter.colour(image) if undistorter else image, *size)
        image = undistorter.depth(image) if undistorter else image
        return np.multiply(depth_metres(resize_depth(image, *size), msg.encoding), range_per_axial, dtype=np.float32)

    def camera(self) -> PinholeCamera:
        """The walk log's camera: the camera info's, resized, on the mount of the ``/tf_static`` chain to the image's frame."""
        translation, rotation = self.tree.chain(self.config.base_frame, self.info.header.frame_id, self.where(self.config.camera_info_topic))
        mount = PinholeCamera.mount_from_transform((translation[0], translation[1], translation[2] + self.config.base_height), rotation)
        info = self.info
        return PinholeCamera.from_ros(int(info.width), int(info.height), np.asarray(info.k), **mount).resized(*self.config.camera_size)

    def frames(self, spool: _Spool):
        """The paired frames with poses, in stamp order, from the spooled images."""
        cfg = self.config
        pairs = _Pairs(int(cfg.pair_tolerance * NS))
        pose_tol = int(cfg.pose_tolerance * NS)
        last_t, first_t = None, None
        for kind, stamp, image in spool.images():
            pairs.add(kind, stamp, image)
            for t, rgb, depth in pairs.ready():
                frame, last_t, first_t = self._frame(t, rgb, depth, pose_tol, last_t, first_t)
                if frame is not None:
                    yield frame
        for t, rgb, depth in pairs.ready(final=True):
            frame, last_t, first_t = self._frame(t, rgb, depth, pose_tol, last_t, first_t)
            if frame is not None:
                yield frame
        self.counts["unpaired_rgb"], self.counts["unpaired_depth"] = pairs.unpaired["rgb"], pairs.unpaired["depth"]

    def _frame(self, t, rgb, depth, pose_tol, last_t, first_t) -> tuple[_Frame | None, int | None, int | None]:
        if last_t is not None and t <= last_t:
            self.counts["out_of_order"] += 1
            return None, last_t, first_t
        pose = self.track.at(t, pose_tol)
        if pose is None:
            self.counts["no_pose"] += 1
            return None, last_t, first_t
        if self.config.walk_start_topic:
            walk = bisect.bisect_right(self.walk_starts, t) - 1
            if walk < 0:
                self.counts["before_first_walk"] += 1
                return None, last_t, first_t
        else:
            first_t = t if first_t is None else first_t
            walk = int((t - first_t) // int(self.config.walk_seconds * NS))
        return _Frame(t, rgb, depth, pose, walk), t, first_t

    def feedback_between(self, lo_ns: float, hi_ns: float) -> tuple[float, bool, list[str]]:
        """Damage, bump and the feedback kinds of the messages stamped in (lo, hi]: those nearest one frame."""
        i = bisect.bisect_right(self.feedback, (lo_ns, "\uffff"))
        damage, bump, kinds = 0.0, False, []
        while i < len(self.feedback) and self.feedback[i][0] <= hi_ns:
            _, kind, value = self.feedback[i]
            kinds.append(kind)
            if kind == "damage":
                damage += value
            else:
                bump = True  # a bump, or a safety operator's takeover: labelled like a bump
            i += 1
        return damage, bump, kinds


def import_bag(bag_path: Path, log_path: Path, config: Ros2ImportConfig) -> dict:
    """Import one bag into the walk log ``log_path`` (atomically), reading the bag once; returns the counts, the
    camera and the bag's sha256 (of the bytes read). Bad input raises :class:`Ros2Error`."""
    with open_bag(bag_path) as bag:
        job = _BagImport(bag, config)
        job.check_topics()
        full, undistorter = job.lens()
        with atomic_path(log_path) as tmp, tempfile.TemporaryFile(dir=tmp.parent, buffering=0) as file:
            spool = _Spool(file, *config.camera_size)
            job.read(spool, full, undistorter)
            small = job.camera()
            map_seed = config.map_seed if config.map_seed >= 0 else int(job.sha256[:8], 16) % 10_000
            with WalkLogWriter(tmp, camera=small, map_seed=map_seed, config=recipe(config, bag_path, job.sha256), ground_truth=False) as log:
                _write_frames(job, log, job.frames(spool))
                if job.counts["frames"] == 0:
                    c = job.counts
                    raise Ros2Error(
                        f"{bag_path}: topic {config.rgb_topic}: no frame has a {config.depth_topic} image within "
                        f"{config.pair_tolerance} s and a pose within {config.pose_tolerance} s ({c['unpaired_rgb']} colour images unpaired, "
                        f"{c['no_pose']} without a pose, {c['before_first_walk']} before the first walk start)"
                    )
    camera = {"width": small.width, "height": small.height, "K": small.K.ravel().tolist(), **small.mount}
    return job.counts | {"camera": camera, "bag_sha256": job.sha256}


def _same_camera(a: Any, b: Any) -> bool:
    """Whether two camera infos agree in what the import takes from one: size, K, distortion, frame."""
    same = (int(a.width), int(a.height), a.distortion_model, a.header.frame_id) == (int(b.width), int(b.height), b.distortion_model, b.header.frame_id)
    return same and np.array_equal(a.k, b.k, equal_nan=True) and np.array_equal(a.d, b.d, equal_nan=True)


def _write_frames(job: _BagImport, log: WalkLogWriter, frames) -> None:
    """Write the frames, one behind: a frame's feedback (the messages nearest it) and whether it ends its walk need the next."""
    counts = job.counts
    pending: _Frame | None = None
    lo, step = -float("inf"), 0
    for frame in itertools.chain(frames, [None]):  # streamed: never a list of the bag's frames
        if pending is not None:
            last = frame is None or frame.walk != pending.walk
            hi = float("inf") if frame is None else (pending.t_ns + frame.t_ns) / 2.0
            damage, bump, kinds = job.feedback_between(lo, hi)
            lo = hi
            if step == 0:
                log.stamp(pending.t_ns)
                log.begin_walk(counts["walks"])
                counts["walks"] += 1
            else:
                log.stamp(pending.t_ns)
            feedback = Feedback(damage=damage, bump=bump, health=0.0)
            counts["bumps"] += kinds.count("bump")
            counts["takeovers"] += kinds.count("takeover")
            counts["damage_events"] += kinds.count("damage")
            obs = Observation(rgb=pending.rgb, depth=pending.depth, odometry=pending.pose)
            log.write_frame(step, obs, feedback, None, None, step_events(step, feedback), last=last)
            counts["frames"] += 1
            step = 0 if last else step + 1
        pending = frame


def import_unit(unit: ImportUnit) -> dict:
    """Import one bag, or skip it if its log is done (``unit.sha256``: known only where a log was there to check).
    Never raises on bad input: the result's ``error`` says it."""
    bag, log = Path(unit.bag), Path(unit.log)
    result = {"bag": str(bag), "log": log.name, "ok": False, "skipped": False, "error": "", "counts": {}}
    try:
        if unit.sha256 and _finished(log, recipe(unit.config, bag, unit.sha256)):
            result.update(ok=True, skipped=True)
            return result
        result["counts"] = import_bag(bag, log, unit.config)
        result["ok"] = True
    except (Ros2Error, DatasetError) as exc:
        result["error"] = str(exc)
    except OSError as exc:
        result["error"] = f"{exc.filename or bag}: {exc.strerror or exc}"
    return result


def _stored_recipe(log: Path) -> Any:
    """The recipe a finished log records; None if there is none (no file, a damaged one)."""
    if not log.is_file():
        return None
    try:
        info = read_metadata(log).get(METADATA_NAME)
    except DatasetError:
        return None
    return None if info is None else json.loads(info.get("config", "null"))


def _finished(log: Path, current: dict) -> bool:
    stored = _stored_recipe(log)
    return stored is not None and stored == current


def import_ros2(config: Ros2ImportConfig, bags: list[str | Path], out_dir: str | Path, *, quiet: bool = False) -> dict:
    """Import every bag into ``out_dir`` (one walk log each); returns the report, also ``out_dir/import-ros2.json``.

    A log recorded with another recipe is refused before anything is written (``overwrite`` re-imports it).
    Bags that fail are named in the report's ``failed``, and in a :class:`Ros2Error` raised after the others are written.
    """
    out = Path(out_dir)
    existed = out.exists()
    paths = [Path(b) for b in bags]
    names = [output_name(p) for p in paths]
    if len(set(names)) != len(names):
        raise Ros2Error(f"{out}: two bags would write the same log {next(n for n in names if names.count(n) > 1)}")
    units = []
    for path, name in zip(paths, names):
        stored = _stored_recipe(out / name)
        # Only a log that is there needs the bag's sha256 now, to skip or refuse it: a hash-only read of the bag.
        # An import hashes the bytes it reads instead, so a new log costs one read of its bag.
        sha = bag_sha256(path) if stored is not None and path.exists() else ""
        if sha:
            is_done(str(out / name), stored, recipe(config, path, sha), overwrite=config.overwrite)  # refuses another recipe
        units.append(ImportUnit(str(path), str(out / name), sha, config))
    start = time.perf_counter()
    results = []
    with stage_progress(quiet=quiet) as progress:
        task = progress.add_task("import-ros2", total=len(units), rate="")
        for unit, result in run_units(import_unit, units, config.workers, ray=config.ray):
            if isinstance(result, UnitFailure):
                result = {"bag": unit.bag, "log": Path(unit.log).name, "ok": False, "skipped": False, "counts": {},
                          "error": f"{unit.bag}: {result.error} ({result.attempts} attempts)"}
            results.append(result)
            if result["error"] and len(units) > 1:  # as it happens; the last line names them all
                progress.console.print(f"error: {result['error']}", markup=False, highlight=False, soft_wrap=True)
            progress.update(task, advance=1)
    seconds = time.perf_counter() - start
    results.sort(key=lambda r: r["bag"])
    totals: dict[str, int] = {}
    for r in results:
        for k, v in r["counts"].items():
            if isinstance(v, int):
                totals[k] = totals.get(k, 0) + v
    failed = [{"bag": r["bag"], "error": r["error"]} for r in results if r["error"]]
    report = {
        "stage": "import-ros2",
        "out_dir": str(out),
        "config": recipe_of(config),
        "bags": [{k: r[k] for k in ("bag", "log", "skipped", "counts")} for r in results if r["ok"]],
        "logs_written": sum(1 for r in results if r["ok"] and not r["skipped"]),
        "logs_skipped": sum(1 for r in results if r["skipped"]),
        "failed": failed,
        **totals,
        "seconds": round(seconds, 3),
        "frames_per_s": round(totals.get("frames", 0) / seconds, 1) if seconds > 0 else 0.0,
    }
    if any(r["ok"] for r in results):
        write_json_atomic(out / REPORT_NAME, report)
    elif not existed and out.is_dir() and not any(out.iterdir()):
        out.rmdir()  # made by this run, which wrote nothing
    if failed:
        if len(failed) == 1:
            raise Ros2Error(failed[0]["error"])
        raise Ros2Error(f"{len(failed)} of {len(results)} bags failed: {', '.join(f['bag'] for f in failed)}; the first: {failed[0]['error']}")
    return report
