"""Opening a rosbag2 with ``rosbags``, and the checks that turn a bad bag into one line naming it.

A bag is a rosbag2 directory (``metadata.yaml`` beside its ``.mcap`` files) or
one ``.mcap`` file. The sqlite3 storage (``.db3``) is refused: its files are
converted with ``ros2 bag convert`` (``storage_id: mcap``). :meth:`Bag.messages`
streams messages through rosbags' reader (the bag is never loaded whole); the
import's one read of a whole bag is :mod:`.stream`, which :meth:`Bag.decode` serves.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from l2m.errors import L2MError

INSTALL_HINT = "pip install '.[ros2]'"
TYPES = {  # what each kind of topic may carry
    "image": ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"),
    "depth": ("sensor_msgs/msg/Image",),
    "camera_info": ("sensor_msgs/msg/CameraInfo",),
    "odometry": ("nav_msgs/msg/Odometry",),
    "bool": ("std_msgs/msg/Bool",),
    "float": ("std_msgs/msg/Float32",),
    "tf": ("tf2_msgs/msg/TFMessage",),
}


class Ros2Error(L2MError):
    """A bag that cannot be imported, or a walk log that cannot be exported; one line naming the bag, the topic, the problem."""


def rosbags() -> Any:
    """The ``rosbags`` package, imported here only (the ``.[ros2]`` extra): its absence is one line saying how to install it."""
    try:
        import rosbags.highlevel  # noqa: F401
        import rosbags.rosbag2  # noqa: F401
        import rosbags.typesys  # noqa: F401
    except ImportError:
        raise Ros2Error(f"the ROS 2 commands need the rosbags library: {INSTALL_HINT}") from None
    import rosbags as package

    return package


def typestore() -> Any:
    """The message definitions of ROS 2 Humble (a bag's own definitions are added as it is opened)."""
    typesys = rosbags().typesys
    return typesys.get_typestore(typesys.Stores.ROS2_HUMBLE)


def _refuse_unreadable(path: Path) -> None:
    if not path.exists():
        raise Ros2Error(f"{path}: no such bag")
    if path.is_dir():
        if any(path.glob("*.db3")) or "sqlite3" in _text(path / "metadata.yaml"):
            raise Ros2Error(f"{path}: a sqlite3 (.db3) rosbag2; convert it to MCAP first (ros2 bag convert, storage_id: mcap)")
        if not (path / "metadata.yaml").is_file():
            raise Ros2Error(f"{path}: not a rosbag2 directory (no metadata.yaml)")
        return
    if path.suffix == ".db3":
        raise Ros2Error(f"{path}: a sqlite3 (.db3) rosbag2; convert it to MCAP first (ros2 bag convert, storage_id: mcap)")
    if path.suffix != ".mcap":
        raise Ros2Error(f"{path}: not a rosbag2 (a directory with metadata.yaml, or a .mcap file)")


def _text(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except OSError:
        return ""


class Bag:
    """An open bag: its topics, and its messages streamed in file order."""

    def __init__(self, path: Path, reader: Any) -> None:
        self.path = path
        self._reader = reader
        self.connections = {c.topic: c for c in reader.connections}

    @property
    def start_ns(self) -> int:
        return int(self._reader.start_time)

    @property
    def duration_ns(self) -> int:
        return int(self._reader.duration) if self.connections else 0

    def counts(self) -> dict[str, tuple[str, int]]:
        """topic -> (message type, message count)."""
        counts: dict[str, tuple[str, int]] = {}
        for c in self._reader.connections:
            msgtype, n = counts.get(c.topic, (c.msgtype, 0))
            counts[c.topic] = (msgtype, n + int(c.msgcount))
        return counts

    def require(self, topic: str, option: str, kind: str | None) -> None:
        """Raise unless ``topic`` (named by ``option``) is in the bag with a type of ``kind`` (see :data:`TYPES`; None: any type)."""
        connection = self.connections.get(topic)
        if connection is None:
            have = ", ".join(sorted(self.connections)) or "no topics"
            raise Ros2Error(f"{self.path}: topic {topic} (--{option.replace('_', '-')}) is not in the bag; it has {have}")
        if kind is not None and connection.msgtype not in TYPES[kind]:
            raise Ros2Error(f"{self.path}: topic {topic} is {connection.msgtype}, --{option.replace('_', '-')} needs {' or '.join(TYPES[kind])}")

    def storage_files(self) -> tuple[list[Path], str]:
        """The MCAP files rosbags reads for this bag, in its order, and the rosbag2 ``compression_mode`` ("" = none)."""
        storage = self._reader.readers[0].storage  # a DirectoryReader (metadata.yaml) or one McapReader
        if hasattr(storage, "storages"):
            return [Path(s.path) for s in storage.storages], storage.metadata.compression_mode or ""
        return [Path(storage.path)], ""

    def decode(self, topic: str, raw: Any) -> Any:
        """A message of ``topic`` from its CDR bytes (bytes or a memoryview)."""
        try:
            return self._reader.deserialize(raw, self.connections[topic].msgtype)
        except Exception as exc:  # rosbags' own errors (and struct ones) for damaged bytes
            raise Ros2Error(f"{self.path}: topic {topic}: damaged message ({type(exc).__name__}: {one_line(exc)})") from None

    def messages(self, topics: list[str]) -> Iterator[tuple[str, int, Any]]:
        """(topic, bag log time [ns], decoded message) of ``topics`` in file order."""
        wanted = [c for c in self._reader.connections if c.topic in topics]
        if not wanted:
            return
        try:
            for connection, t_ns, raw in self._reader.messages(connections=wanted):
                yield connection.topic, int(t_ns), self._reader.deserialize(raw, connection.msgtype)
        except Ros2Error:
            raise
        except Exception as exc:  # rosbags raises its own errors (and struct/zstd ones) for a damaged file
            raise Ros2Error(f"{self.path}: damaged bag ({type(exc).__name__}: {one_line(exc)})") from None


def one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


@contextmanager
def open_bag(path: str | Path) -> Iterator[Bag]:
    """Open a rosbag2 (directory or ``.mcap``) for reading; a bag that is not one, or is damaged, raises :class:`Ros2Error`."""
    path = Path(path)
    _refuse_unreadable(path)
    highlevel = rosbags().highlevel
    reader = highlevel.AnyReader([path], default_typestore=typestore())
    try:
        reader.open()
    except Exception as exc:  # AnyReaderError and the storage plugins' own errors
        text = one_line(exc)
        problem = "truncated or damaged MCAP" if "magic" in text.lower() or "truncat" in text.lower() else "not a readable rosbag2"
        raise Ros2Error(f"{path}: {problem} ({text})") from None
    try:
        yield Bag(path, reader)
    finally:
        reader.close()
