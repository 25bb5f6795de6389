"""ROS 2 bags for the tests, written with mcap-ros2-support's writer (not rosbags, which import-ros2 reads with).

The message definitions are the standard ROS 2 ones, written out here, so the
bag's schemas and CDR come from another code base than the reader's. The scene
is analytic: a robot drives along +x over a flat floor, its RealSense-style
camera pitched down on a mount; the depth image is the floor's Z along the
optical axis, so a test knows every pixel's range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

SEP = "=" * 80
DEFS = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "std_msgs/Bool": "bool data",
    "std_msgs/Float32": "float32 data",
    "sensor_msgs/Image": "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data",
    "sensor_msgs/RegionOfInterest": "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify",
    "sensor_msgs/CameraInfo": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\nfloat64[9] k\n"
        "float64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\nsensor_msgs/RegionOfInterest roi"
    ),
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Quaternion": "float64 x\nfloat64 y\nfloat64 z\nfloat64 w",
    "geometry_msgs/Transform": "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation",
    "geometry_msgs/TransformStamped": "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform",
    "geometry_msgs/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation",
    "geometry_msgs/PoseStamped": "std_msgs/Header header\ngeometry_msgs/Pose pose",
    "tf2_msgs/TFMessage": "geometry_msgs/TransformStamped[] transforms",
}


def msgdef(name: str) -> str:
    """The concatenated definition of ``name`` and everything it uses (the rosbag2 MCAP ``ros2msg`` schema)."""
    order, todo = [], [name]
    while todo:
        current = todo.pop(0)
        if current in order:
            continue
        order.append(current)
        todo += [line.split()[0].split("[")[0] for line in DEFS[current].splitlines() if "/" in line.split()[0]]
    return "\n".join([DEFS[name], *(f"{SEP}\nMSG: {dep}\n{DEFS[dep]}" for dep in order[1:])])


@dataclass(frozen=True)
class Scene:
    """A robot's bag: what to write, and the options that break it for the bad-input tests."""

    width: int = 192  # the bag's image size [px]: 3x the tests' 64x48, so a resized pixel's centre is a source pixel's
    height: int = 144
    fx: float = 156.0
    fy: float = 164.4
    cx: float = 101.3  # ROS pixel convention (centres at integers): off centre
    cy: float = 66.0
    distortion: tuple[float, ...] = (0.0,) * 5
    mount: tuple[float, float, float] = (0.1, 0.0, 0.3)  # base_link -> camera_link translation [m]
    pitch_deg: float = 15.0  # camera_link pitch, REP 103 (down)
    frames: int = 24
    fps: float = 10.0
    odom_hz: float = 35.0
    speed: float = 0.2  # m/s along +x
    colour_encoding: str = "bgr8"
    depth_encoding: str = "16UC1"
    depth_delay: float = 0.004  # depth stamps after colour stamps [s]
    optical_frame: str = "camera_color_optical_frame"
    depth_frame: str = ""  # the depth images' frame_id ("" = the colour's: aligned depth)
    compression: str = "zstd"  # the MCAP chunks': zstd, lz4 or none
    tf_static: bool = True
    bump_at: tuple[int, ...] = (20,)  # frame indices with a bump message
    walk_starts: tuple[int, ...] = (0, 12)
    start_ns: int = 1_700_000_000 * 10**9
    topics: dict = field(default_factory=lambda: {
        "rgb": "/camera/color/image_raw", "depth": "/camera/aligned_depth_to_color/image_raw",
        "info": "/camera/color/camera_info", "bump": "/bump", "start": "/goal_pose",
    })

    def but(self, **changes) -> "Scene":
        return replace(self, **changes)

    def frame_ns(self, i: int) -> int:
        return self.start_ns + int(round(i / self.fps * 1e9))

    def pose(self, t_ns: int) -> tuple[float, float, float]:
        t = (t_ns - self.start_ns) / 1e9
        return (self.speed * t, 0.05 * t, 0.02 * t)

    def axial_depth(self) -> np.ndarray:
        """(H, W) floor Z [m] along the optical axis (0 above the horizon), pixel centres at integers (ROS)."""
        u = np.arange(self.width, dtype=np.float64)
        v = np.arange(self.height, dtype=np.float64)
        ty = ((v - self.cy) / self.fy)[:, None]
        phi = math.radians(self.pitch_deg)
        down = math.sin(phi) + ty * math.cos(phi) + 0 * u[None, :]  # metres down per metre of Z
        with np.errstate(divide="ignore"):
            return np.where(down > 1e-3, self.mount[2] / np.where(down > 1e-3, down, 1.0), 0.0)


def _stamp(t_ns: int) -> dict:
    return {"sec": t_ns // 10**9, "nanosec": t_ns % 10**9}


def _q_yaw(yaw: float) -> dict:
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}


def write_bag(path: Path, scene: Scene = Scene()) -> Path:
    """Write ``scene`` as one ``.mcap`` file (ros2 profile) at ``path``; returns ``path``."""
    from mcap.writer import CompressionType
    from mcap_ros2.writer import Writer

    path.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(3)
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=256 * 1024, compression=CompressionType[scene.compression.upper()])  # several frames a chunk
        schemas = {name: w.register_msgdef(name.replace("/", "/msg/"), msgdef(name)) for name in DEFS}
        T = scene.topics

        def put(topic, kind, msg, t_ns):
            w.write_message(topic, schemas[kind], msg, log_time=t_ns, publish_time=t_ns)

        t0 = scene.start_ns
        if scene.tf_static:
            phi = math.radians(scene.pitch_deg)
            links = [
                ("base_link", "camera_link", scene.mount, {"x": 0.0, "y": math.sin(phi / 2), "z": 0.0, "w": math.cos(phi / 2)}),
                ("camera_link", scene.optical_frame, (0.0, 0.0, 0.0), {"x": -0.5, "y": 0.5, "z": -0.5, "w": 0.5}),
            ]
            put("/tf_static", "tf2_msgs/TFMessage", {"transforms": [
                {"header": {"stamp": _stamp(t0), "frame_id": parent}, "child_frame_id": child,
                 "transform": {"translation": dict(zip("xyz", xyz)), "rotation": q}} for parent, child, xyz, q in links]}, t0)
        k = [scene.fx, 0.0, scene.cx, 0.0, scene.fy, scene.cy, 0.0, 0.0, 1.0]
        depth = scene.axial_depth()
        end = scene.frame_ns(scene.frames - 1) + 10**8
        events = []  # (t, order, callable) merged in time order
        n_odom = int((end - t0) / 1e9 * scene.odom_hz) + 2
        for j in range(n_odom):
            t = t0 + int(j / scene.odom_hz * 1e9) - 30_000_000
            x, y, yaw = scene.pose(t)
            msg = {"transforms": [{"header": {"stamp": _stamp(t), "frame_id": "odom"}, "child_frame_id": "base_link",
                                   "transform": {"translation": {"x": x, "y": y, "z": 0.0}, "rotation": _q_yaw(yaw)}}]}
            events.append((t, 0, "/tf", "tf2_msgs/TFMessage", msg))
        for i in range(scene.frames):
            t = scene.frame_ns(i)
            header = {"stamp": _stamp(t), "frame_id": scene.optical_frame}
            if i in scene.walk_starts:
                x, y, yaw = scene.pose(t)
                events.append((t - 1, 1, T["start"], "geometry_msgs/PoseStamped", {"header": header, "pose": {
                    "position": {"x": x, "y": y, "z": 0.0}, "orientation": _q_yaw(yaw)}}))
            events.append((t, 2, T["info"], "sensor_msgs/CameraInfo", {
                "header": header, "height": scene.height, "width": scene.width, "distortion_model": "plumb_bob",
                "d": list(scene.distortion), "k": k, "r": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], "p": k[:3] + [0.0] + k[3:6] + [0.0] + k[6:] + [0.0],
                "binning_x": 0, "binning_y": 0, "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}}))
            colour = rng.integers(0, 256, (scene.height, scene.width, 3), dtype=np.uint8)
            channels = 3 if scene.colour_encoding in ("rgb8", "bgr8") else 2
            events.append((t, 3, T["rgb"], "sensor_msgs/Image", {
                "header": header, "height": scene.height, "width": scene.width, "encoding": scene.colour_encoding,
                "is_bigendian": 0, "step": scene.width * channels, "data": colour[..., :channels].tobytes()}))
            td = t + int(scene.depth_delay * 1e9)
            if scene.depth_encoding == "16UC1":
                pixels, step = np.round(depth * 1000.0).astype("<u2"), 2 * scene.width
            else:
                pixels, step = np.where(depth > 0, depth, np.nan).astype("<f4"), 4 * scene.width
            events.append((td, 4, T["depth"], "sensor_msgs/Image", {
                "header": {"stamp": _stamp(td), "frame_id": scene.depth_frame or scene.optical_frame}, "height": scene.height, "width": scene.width,
                "encoding": scene.depth_encoding, "is_bigendian": 0, "step": step, "data": pixels.tobytes()}))
            if i in scene.bump_at:
                events.append((t + 2_000_000, 5, T["bump"], "std_msgs/Bool", {"data": True}))
        for t, _, topic, kind, msg in sorted(events, key=lambda e: (e[0], e[1])):
            put(topic, kind, msg, max(t, t0))
        w.finish()
    return path


def import_args(bag: Path, out: Path, scene: Scene = Scene(), resolution: str = "64x48") -> list[str]:
    """The import-ros2 command line for a bag of ``scene``."""
    T = scene.topics
    bumps = ["--bump-topic", T["bump"]] if any(i < scene.frames for i in scene.bump_at) else []
    return [
        "import-ros2", str(bag), "--out", str(out), "--quiet", "--resolution", resolution,
        "--rgb-topic", T["rgb"], "--depth-topic", T["depth"], "--camera-info-topic", T["info"],
        "--walk-start-topic", T["start"], *bumps,
    ]
