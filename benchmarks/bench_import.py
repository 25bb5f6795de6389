"""import-ros2 on one core: frames/s for 640x480 RGB-D resized to 96x72, peak memory for two bag sizes, and decode speed.

    .venv/bin/python benchmarks/bench_import.py [--frames 150 600]

Writes one synthetic RealSense-style bag per size with rosbags (640x480 rgb8 +
16UC1 aligned depth at 30 fps, camera info per frame, /tf at 30 Hz, /tf_static;
uncompressed MCAP, cached under ``runs/bench_import/``), then imports each in a
fresh process (workers=1) so that its peak RSS (``resource.getrusage``) is its
own. The bag is streamed, so memory must not grow with its size. The import's
time includes its one read of the bag (hashed as it is read: the recipe), the
spooled images and the walk-log write.
Best of a few repeats for the rate; ``frames_per_cpu_s`` divides by the
process's CPU time instead of the wall clock. Target: >= 500 frames/s per core.

rosbags' writer leaves the chunk CRCs out; rosbag2's own writer (and mcap's)
writes them, and the import checks them (zlib's crc32 over every byte). So the
smallest size is also imported as one ``.mcap`` rewritten by mcap's writer with
chunk CRCs (``"chunk_crcs": true``).

A last line compares the two ROS 2 decoders on the larger bag: rosbags (what
import-ros2 uses to decode) and mcap-ros2-support, messages/s over every message.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPEATS = 3
CACHE = Path(__file__).resolve().parents[1] / "runs" / "bench_import"
W, H, FPS = 640, 480, 30.0


def bag_for(frames: int) -> Path:
    """A bag of ``frames`` RGB-D frames (written once, then reused)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    out = CACHE / f"bag-{frames}"
    if (out / "metadata.yaml").is_file():
        return out
    ts = get_typestore(Stores.ROS2_HUMBLE)
    t = ts.types
    CACHE.mkdir(parents=True, exist_ok=True)
    tmp = CACHE / f".tmp-{frames}"
    if tmp.exists():
        import shutil

        shutil.rmtree(tmp)

    def header(t_ns, frame):
        return t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id=frame)

    def transform(t_ns, parent, child, xyz, q):
        return t["geometry_msgs/msg/TransformStamped"](header=header(t_ns, parent), child_frame_id=child, transform=t["geometry_msgs/msg/Transform"](
            translation=t["geometry_msgs/msg/Vector3"](x=xyz[0], y=xyz[1], z=xyz[2]), rotation=t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])))

    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rgb = np.stack([(u * 255 // W), (v * 255 // H), ((u + v) % 256)], axis=-1).astype(np.uint8)
    down = np.sin(0.26) + (v - 240.0) / 610.0 * np.cos(0.26)
    depth = np.where(down > 1e-3, 0.3 / np.maximum(down, 1e-3) * 1000.0, 0).clip(0, 10000).astype("<u2")
    k = np.array([615.0, 0.0, 322.0, 0.0, 610.0, 238.0, 0.0, 0.0, 1.0])
    roi = t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    optical = "camera_color_optical_frame"
    with Writer(tmp / f"bag-{frames}", version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        c = {name: writer.add_connection(topic, msgtype, typestore=ts) for name, topic, msgtype in (
            ("rgb", "/camera/color/image_raw", "sensor_msgs/msg/Image"), ("depth", "/camera/aligned_depth_to_color/image_raw", "sensor_msgs/msg/Image"),
            ("info", "/camera/color/camera_info", "sensor_msgs/msg/CameraInfo"), ("tf", "/tf", "tf2_msgs/msg/TFMessage"),
            ("static", "/tf_static", "tf2_msgs/msg/TFMessage"))}
        t0 = 1_700_000_000 * 10**9
        static = [transform(t0, "base_link", "camera_link", (0.1, 0.0, 0.3), (0.0, 0.1296, 0.0, 0.9916)),
                  transform(t0, "camera_link", optical, (0.0, 0.0, 0.0), (-0.5, 0.5, -0.5, 0.5))]
        writer.write(c["static"], t0, ts.serialize_cdr(t["tf2_msgs/msg/TFMessage"](transforms=static), "tf2_msgs/msg/TFMessage"))
        for i in range(frames + 1):
            tn = t0 + int(i / FPS * 1e9)
            pose = transform(tn - 5_000_000, "odom", "base_link", (0.01 * i, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
            writer.write(c["tf"], tn, ts.serialize_cdr(t["tf2_msgs/msg/TFMessage"](transforms=[pose]), "tf2_msgs/msg/TFMessage"))
            if i == frames:
                break
            h = header(tn, optical)
            info = t["sensor_msgs/msg/CameraInfo"](header=h, height=H, width=W, distortion_model="plumb_bob", d=np.zeros(5), k=k,
                                                   r=np.eye(3).ravel(), p=np.hstack([k.reshape(3, 3), np.zeros((3, 1))]).ravel(), binning_x=0, binning_y=0, roi=roi)
            writer.write(c["info"], tn, ts.serialize_cdr(info, "sensor_msgs/msg/CameraInfo"))
            for name, pixels, enc in (("rgb", rgb, "rgb8"), ("depth", depth, "16UC1")):
                data = pixels.reshape(-1).view(np.uint8)
                img = t["sensor_msgs/msg/Image"](header=h, height=H, width=W, encoding=enc, is_bigendian=0, step=len(data) // H, data=data)
                writer.write(c[name], tn, ts.serialize_cdr(img, "sensor_msgs/msg/Image"))
    (tmp / f"bag-{frames}").rename(out)
    tmp.rmdir()
    return out


def with_crcs(bag: Path) -> Path:
    """``bag``'s MCAP rewritten as one ``.mcap`` by mcap's writer, with chunk CRCs (written once, then reused)."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    out = bag.with_name(f"{bag.name}-crc.mcap")
    if out.is_file():
        return out
    tmp = out.with_suffix(".tmp")
    with open(next(bag.glob("*.mcap")), "rb") as src, open(tmp, "wb") as dst:
        reader = make_reader(src)
        summary = reader.get_summary()
        writer = Writer(dst, compression=CompressionType.NONE, enable_crcs=True)
        writer.start(profile="ros2", library="bench_import")
        schemas = {i: writer.register_schema(s.name, s.encoding, s.data) for i, s in summary.schemas.items()}
        channels = {i: writer.register_channel(c.topic, c.message_encoding, schemas[c.schema_id], c.metadata) for i, c in summary.channels.items()}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            writer.add_message(channels[channel.id], message.log_time, message.data, message.publish_time, message.sequence)
        writer.finish()
    tmp.rename(out)
    return out


def run_once(bag: Path) -> dict:
    """Import ``bag`` in this process; the caller runs this in a fresh interpreter."""
    from l2m.pipeline.ros2.config import Ros2ImportConfig
    from l2m.pipeline.ros2.import_bag import import_ros2

    best = None
    for _ in range(REPEATS):
        with tempfile.TemporaryDirectory() as tmp:
            cpu0, t0 = time.process_time(), time.perf_counter()
            report = import_ros2(Ros2ImportConfig(), [bag], Path(tmp), quiet=True)
            seconds, cpu = time.perf_counter() - t0, time.process_time() - cpu0
        if best is None or seconds < best[1]:
            best = (report, seconds, cpu)
    report, seconds, cpu = best
    return {
        "frames": report["frames"],
        "seconds": round(seconds, 3),
        "frames_per_s": round(report["frames"] / seconds, 1),
        "frames_per_cpu_s": round(report["frames"] / cpu, 1),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1),
    }


def decoders(bag: Path) -> dict:
    """Messages/s decoding every message of ``bag`` with rosbags and with mcap-ros2-support (best of REPEATS)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    def with_rosbags() -> int:
        n = 0
        with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
            for connection, _, raw in reader.messages():
                reader.deserialize(raw, connection.msgtype)
                n += 1
        return n

    def with_mcap_ros2() -> int:
        n = 0
        with open(next(bag.glob("*.mcap")), "rb") as f:
            for _ in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
                n += 1
        return n

    rates = {}
    for name, fn in (("rosbags", with_rosbags), ("mcap_ros2", with_mcap_ros2)):
        best = 0.0
        for _ in range(REPEATS):
            t0 = time.perf_counter()
            n = fn()
            best = max(best, n / (time.perf_counter() - t0))
        rates[f"{name}_messages_per_s"] = round(best, 1)
    return rates


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, nargs="+", default=[150, 600], help="RGB-D frames in the bag of each size")
    parser.add_argument("--run", type=Path, help=argparse.SUPPRESS)  # internal: import this bag and print the figures
    args = parser.parse_args()
    if args.run is not None:
        print(json.dumps(run_once(args.run)))
        return
    bags = [(frames, bag_for(frames), False) for frames in args.frames]
    bags.append((min(args.frames), with_crcs(bag_for(min(args.frames))), True))
    for frames, bag, crcs in bags:
        out = subprocess.run([sys.executable, __file__, "--run", str(bag)], capture_output=True, text=True, check=True)
        figures = json.loads(out.stdout.strip().splitlines()[-1])
        bag_mb = sum(p.stat().st_size for p in ([bag] if bag.is_file() else bag.iterdir())) / 1e6
        print(json.dumps({"bench": "import-ros2", "source": f"{W}x{H}", "resolution": "96x72", "bag_frames": frames, "bag_mb": round(bag_mb, 1),
                          "chunk_crcs": crcs, **figures}), flush=True)
    bag = bag_for(max(args.frames))
    print(json.dumps({"bench": "import-ros2-decode", "bag_frames": max(args.frames), **decoders(bag)}), flush=True)


if __name__ == "__main__":
    main()
