"""One read of a bag's MCAP files: the messages of chosen topics, and the bag's sha256 of the same bytes.

    digests = {}
    for key, topic, log_time_ns, data in read_mcap(path, 0, {"/tf"}, digests): ...
    sha = combine(bag, digests)  # once the iteration has ended

The import reads every byte of a bag once (docs/design.md §14). Each storage
file is memory-mapped and walked front to back, record by record; the bytes are
hashed as the walk reaches them, and the wanted messages are sliced out of the
same mapped bytes: no copy for an uncompressed chunk (rosbags decodes the CDR
from the slice); zstd and lz4 chunks are decompressed and their CRC checked.
Mapped pages behind the walk are handed back every ``RELEASE_BYTES``, so the
process's memory stays flat however large the file is.

Each message comes with an order key ``(file, log time, chunk offset, position
in the chunk)``: sorted by it, the messages come in the order rosbags' reader
yields them (file by file; by log time, ties by chunk, then by position), which
the colour/depth pairing depends on.
"""

from __future__ import annotations

import hashlib
import io
import mmap
import os
import struct
import zlib
from collections.abc import Collection, Iterator, Mapping
from pathlib import Path

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel

from .bag import Bag, Ros2Error

MAGIC = b"\x89MCAP0\r\n"
RELEASE_BYTES = 8 << 20  # mapped bytes the walk leaves behind before it hands their pages back
_RECORD = struct.Struct("<BQ")  # opcode, record length
_CHUNK = struct.Struct("<QQQI")  # message start and end time, uncompressed size and CRC (then compression, records)
_MESSAGE = struct.Struct("<HIQ")  # channel id, sequence, log time (then publish time, data)
_MESSAGE_PREFIX = 2 + 4 + 8 + 8
_U32, _U64 = struct.Struct("<I"), struct.Struct("<Q")
_ZSTD = zstandard.ZstdDecompressor()

Key = tuple[int, int, int, int]


def bag_files(path: Path) -> list[Path]:
    """The files a bag's sha256 covers, in its order: the file, or a directory's files by name."""
    return [path] if path.is_file() else sorted(p for p in path.iterdir() if p.is_file())


def file_sha256(file: Path) -> bytes:
    with open(file, "rb") as f:
        return hashlib.file_digest(f, "sha256").digest()


def combine(path: Path, digests: Mapping[Path, bytes]) -> str:
    """The bag's sha256 from its files' sha256 digests (name and digest of each, in name order); a file
    missing from ``digests`` is read here."""
    digest = hashlib.sha256()
    for file in bag_files(path):
        if path.is_dir():
            digest.update(file.name.encode() + b"\0")
        digest.update(digests[file] if file in digests else file_sha256(file))
    return digest.hexdigest()


def bag_sha256(path: str | Path) -> str:
    """sha256 of a bag: of the file, or of a directory's files (name and bytes, in name order)."""
    return combine(Path(path), {})


class _Damaged(Exception):
    """A record that does not fit the file or its chunk (turned into one :class:`Ros2Error` line)."""


def read_mcap(path: Path, index: int, topics: Collection[str], digests: dict[Path, bytes], *,
              zstd_messages: bool = False) -> Iterator[tuple[Key, str, int, memoryview]]:
    """``(order key, topic, log time [ns], CDR bytes)`` of the messages of ``topics`` in one MCAP file, in file
    order; at the end, the file's sha256 digest goes into ``digests[path]``. ``zstd_messages``: each message is
    zstd-compressed (a rosbag2 of ``compression_mode: message``). Data slices the mapped file: use it before the next."""
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        if size < 2 * len(MAGIC):
            raise Ros2Error(f"{path}: truncated or damaged MCAP ({size} bytes)")
        mapped = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    view = memoryview(mapped)
    digest = hashlib.sha256()
    channels: dict[int, str] = {}  # wanted channel id -> topic
    hashed = released = 0
    pos = len(MAGIC)
    try:
        if view[:pos] != MAGIC:
            raise _Damaged("no MCAP magic at the start")
        while True:
            if pos + _RECORD.size > size:
                raise _Damaged(f"the file ends inside a record header at byte {pos}")
            opcode, length = _RECORD.unpack_from(view, pos)
            body, end = pos + _RECORD.size, pos + _RECORD.size + length
            if end > size:
                raise _Damaged(f"the file ends inside a record of {length} bytes at byte {pos}")
            if opcode == Opcode.CHUNK:
                digest.update(view[hashed:end])  # hashed before its messages are used: the same bytes
                hashed = end
                for key, topic, log_time, data in _chunk_messages(view[body:end], pos, channels, topics):
                    yield (index, *key), topic, log_time, _unzstd(data) if zstd_messages else data
            elif opcode == Opcode.MESSAGE:
                channel, _, log_time = _MESSAGE.unpack_from(view, body)
                if channel in channels:
                    digest.update(view[hashed:end])
                    hashed = end
                    data = view[body + _MESSAGE_PREFIX : end]
                    yield (index, log_time, pos, 0), channels[channel], log_time, _unzstd(data) if zstd_messages else data
            elif opcode == Opcode.CHANNEL:
                _register(view[body:end], channels, topics)
            elif opcode == Opcode.FOOTER:
                if view[end : end + len(MAGIC)] != MAGIC:
                    raise _Damaged("no MCAP magic after the footer")
                break
            pos = end
            if hashed - released >= RELEASE_BYTES:
                page = hashed - hashed % mmap.PAGESIZE
                mapped.madvise(mmap.MADV_DONTNEED, released, page - released)
                released = page
        digest.update(view[hashed:])
        digests[path] = digest.digest()
    except (_Damaged, struct.error, zstandard.ZstdError, RuntimeError) as exc:  # lz4 raises RuntimeError
        raise Ros2Error(f"{path}: truncated or damaged MCAP ({exc})") from None


def _chunk_messages(chunk: memoryview, offset: int, channels: dict[int, str], topics: Collection[str]) -> Iterator[tuple[tuple[int, int, int], str, int, memoryview]]:
    """The wanted messages of one chunk record (its body, at file ``offset``): ((log time, offset, position), topic, log time, data)."""
    _, _, size, crc = _CHUNK.unpack_from(chunk, 0)
    (n,) = _U32.unpack_from(chunk, _CHUNK.size)
    compression = bytes(chunk[_CHUNK.size + 4 : _CHUNK.size + 4 + n]).decode()
    start = _CHUNK.size + 4 + n + 8
    (stored,) = _U64.unpack_from(chunk, start - 8)
    records = chunk[start : start + stored]
    if len(records) != stored:
        raise _Damaged(f"a chunk at byte {offset} holds {len(records)} of its {stored} bytes")
    if compression == "":
        data = records
    elif compression == "zstd":
        data = memoryview(_ZSTD.decompress(records, max_output_size=size))
    elif compression == "lz4":
        import lz4.frame  # mcap's dependency, loaded for lz4 bags only

        data = memoryview(lz4.frame.decompress(records))
    else:
        raise _Damaged(f"a chunk at byte {offset} is compressed with {compression!r} (zstd, lz4 or none)")
    if len(data) != size or (crc and zlib.crc32(data) != crc):
        raise _Damaged(f"a chunk at byte {offset} does not match its size or CRC")
    pos = position = 0
    while pos < size:
        opcode, length = _RECORD.unpack_from(data, pos)
        body, end = pos + _RECORD.size, pos + _RECORD.size + length
        if end > size:
            raise _Damaged(f"a record overruns its chunk at byte {offset}")
        if opcode == Opcode.MESSAGE:
            channel, _, log_time = _MESSAGE.unpack_from(data, body)
            if channel in channels:
                yield (log_time, offset, position), channels[channel], log_time, data[body + _MESSAGE_PREFIX : end]
        elif opcode == Opcode.CHANNEL:
            _register(data[body:end], channels, topics)
        pos, position = end, position + 1


def _register(body: memoryview, channels: dict[int, str], topics: Collection[str]) -> None:
    channel = Channel.read(ReadDataStream(io.BytesIO(bytes(body))))
    if channel.topic in topics:
        channels[channel.id] = channel.topic


def _unzstd(data: memoryview) -> memoryview:
    return memoryview(_ZSTD.decompressobj().decompress(data))  # a frame may not record its size


class BagRead:
    """One read of a whole bag: iterate for ``(order key, topic, log time [ns], CDR bytes)`` of ``topics`` (see
    :func:`read_mcap`; ``Bag.decode`` decodes them); afterwards ``sha256`` is the bag's, of the bytes the iteration read.

    A bag of ``compression_mode: file`` is the exception: rosbags decompresses its files into temporary ones
    as it opens it, which are what is read, so its own (compressed) files are hashed separately.
    """

    def __init__(self, bag: Bag, topics: Collection[str]) -> None:
        self.bag, self.topics = bag, frozenset(topics)
        self.sha256 = ""

    def __iter__(self) -> Iterator[tuple[Key, str, int, memoryview]]:
        files, compression_mode = self.bag.storage_files()
        digests: dict[Path, bytes] = {}
        for index, file in enumerate(files):
            yield from read_mcap(file, index, self.topics, digests, zstd_messages=compression_mode == "message")
        self.sha256 = combine(self.bag.path, digests)
