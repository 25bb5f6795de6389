"""An MCAP writer for logs of many small messages: the file ``mcap.writer.Writer`` writes, with less work per message.

mcap's Writer serialises every message field by field through a ``BytesIO``
record builder and a ``Message`` dataclass, and a walk log has 8 messages a
frame. :class:`ChunkedMcapWriter` packs a message's record header with one
``struct`` call and keeps the chunk as a list of byte strings; the rare records
(header, schemas, channels, metadata, indexes, summary, footer) are still
serialised by mcap's own record classes. Writing a 96x72 frame's messages took
0.112 ms with mcap's Writer and 0.091 ms with this one, zstd level 1 in both
(most of what is left is compressing the noisy depth image).

The output is byte-for-byte what ``Writer(stream, compression=ZSTD)`` writes
for the same calls (tests/test_mcap_writer.py checks it at zstd level 3, the
level mcap uses), with two differences of configuration, not of format:

- a chunk is closed only by :meth:`flush` (walk logs close one every few
  frames, so a killed writer loses at most those), never by size;
- the zstd level is a parameter (mcap's Writer always uses 3).

The Foxglove SDK's Rust MCAP writer (``foxglove.open_mcap``) was measured
against it on the same frames (``benchmarks/bench_live.py``, CPU time): 0.076
against 0.084 ms a frame, within the machine's noise of a frame's whole cost
(~0.7 ms in collect). Logs stay with this writer: its bytes are mcap's
reference Writer's (tested), its header names ``l2m``, and they do not change
with an SDK upgrade (the SDK writes its own version into every header) nor need
the optional ``[live]`` extra. The live view gets the same messages through
:class:`~l2m.datasets.mcap.tee.TeeWriter` instead: one logging path, two sinks.
"""

from __future__ import annotations

import struct
import zlib
from collections import defaultdict
from typing import BinaryIO

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import MCAP0_MAGIC

# A message record up to its data: opcode, record length, channel id, sequence, log time, publish time.
_MESSAGE_HEADER = struct.Struct("<BQHIQQ")
_MESSAGE_FIELDS = 2 + 4 + 8 + 8
# A chunk record up to its compressed data (the compression name, "zstd", has a fixed length).
_CHUNK_HEADER = struct.Struct("<BQQQQII4sQ")
_CHUNK_FIELDS = _CHUNK_HEADER.size - 9
_MESSAGE_INDEX_HEADER = struct.Struct("<BQHI")


def _serialised(record) -> bytes:
    """One mcap record (``mcap.records``) as bytes, by mcap's own serialiser."""
    builder = RecordBuilder()
    record.write(builder)
    return builder.end()


class ChunkedMcapWriter:
    """Write one MCAP file to ``stream`` (opened for binary writing at offset 0), zstd-compressed chunks.

    The calls mirror ``mcap.writer.Writer``: :meth:`start`, :meth:`register_schema`,
    :meth:`register_channel`, :meth:`add_message`, :meth:`add_metadata`,
    :meth:`flush` and :meth:`finish`. Every chunk gets its CRC, message indexes
    and a chunk index; the summary repeats schemas and channels and holds the
    statistics and summary offsets.
    """

    def __init__(self, stream: BinaryIO, *, zstd_level: int = 3) -> None:
        self._stream = stream
        self._offset = 0  # bytes written to the stream
        self._compressor = zstandard.ZstdCompressor(level=zstd_level)
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._message_counts: dict[int, int] = defaultdict(int)
        self._message_count = 0
        self._start_time = self._end_time = 0
        # the chunk in progress: its records, their length, and per channel (log time, offset) of its messages
        self._chunk: list[bytes] = []
        self._chunk_size = 0
        self._chunk_messages = 0
        self._chunk_start = self._chunk_end = 0
        self._chunk_index: dict[int, list[int]] = {}

    def _write(self, data: bytes) -> None:
        self._stream.write(data)
        self._offset += len(data)

    def _write_record(self, record) -> int:
        """Serialise one mcap record straight to the stream; returns its length."""
        data = _serialised(record)
        self._write(data)
        return len(data)

    def _add_to_chunk(self, record) -> None:
        data = _serialised(record)
        self._chunk.append(data)
        self._chunk_size += len(data)

    def start(self, profile: str = "", library: str = "") -> None:
        self._write(MCAP0_MAGIC)
        self._write_record(Header(profile, library))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, data=data, encoding=encoding, name=name)
        self._schemas.append(schema)
        self._add_to_chunk(schema)
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str] | None = None) -> int:
        channel = Channel(id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding, schema_id=schema_id, metadata=metadata or {})
        self._channels.append(channel)
        self._add_to_chunk(channel)
        return channel.id

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        """Append one message to the chunk in progress."""
        if self._chunk_messages == 0 or log_time < self._chunk_start:
            self._chunk_start = log_time
        self._chunk_end = max(self._chunk_end, log_time)
        if self._message_count == 0 or log_time < self._start_time:
            self._start_time = log_time
        self._end_time = max(self._end_time, log_time)
        index = self._chunk_index.get(channel_id)
        if index is None:
            index = self._chunk_index[channel_id] = []
        index += (log_time, self._chunk_size)
        header = _MESSAGE_HEADER.pack(Opcode.MESSAGE, _MESSAGE_FIELDS + len(data), channel_id, sequence, log_time, publish_time)
        self._chunk += (header, data)
        self._chunk_size += len(header) + len(data)
        self._chunk_messages += 1
        self._message_count += 1
        self._message_counts[channel_id] += 1

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Write a metadata record (outside any chunk, as mcap does) and index it."""
        offset = self._offset
        length = self._write_record(Metadata(name=name, metadata=data))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def flush(self) -> None:
        """Close the chunk in progress, if it has messages, and flush the stream (no fsync)."""
        self._close_chunk()
        self._stream.flush()

    def _close_chunk(self) -> None:
        if self._chunk_messages == 0:
            return  # as in mcap, schemas and channels wait for the first chunk with messages
        data = b"".join(self._chunk)
        compressed = self._compressor.compress(data)
        chunk_offset = self._offset
        self._write(
            _CHUNK_HEADER.pack(
                Opcode.CHUNK, _CHUNK_FIELDS + len(compressed), self._chunk_start, self._chunk_end,
                len(data), zlib.crc32(data), 4, b"zstd", len(compressed),
            )
        )
        self._write(compressed)
        chunk_length = self._offset - chunk_offset
        index_start = self._offset
        offsets = {}
        for channel_id, entries in self._chunk_index.items():
            offsets[channel_id] = self._offset
            self._write(_MESSAGE_INDEX_HEADER.pack(Opcode.MESSAGE_INDEX, 6 + 8 * len(entries), channel_id, 8 * len(entries)))
            self._write(struct.pack(f"<{len(entries)}Q", *entries))
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=self._chunk_start,
                message_end_time=self._chunk_end,
                chunk_start_offset=chunk_offset,
                chunk_length=chunk_length,
                message_index_offsets=offsets,
                message_index_length=self._offset - index_start,
                compression="zstd",
                compressed_size=len(compressed),
                uncompressed_size=len(data),
            )
        )
        self._chunk, self._chunk_size, self._chunk_messages = [], 0, 0
        self._chunk_start = self._chunk_end = 0
        self._chunk_index = {}

    def finish(self) -> None:
        """Close the last chunk, write the data end, the summary, the footer and the closing magic.

        Does not close the stream.
        """
        self._close_chunk()
        self._write_record(DataEnd(0))  # no data-section CRC, as mcap's default
        summary_start = self._offset
        summary = RecordBuilder()
        offsets = []

        def group(opcode: Opcode, records) -> None:
            start = summary.count
            for record in records:
                record.write(summary)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start, group_length=summary.count - start))

        statistics = Statistics(
            attachment_count=0,
            channel_count=len(self._channels),
            channel_message_counts=self._message_counts,
            chunk_count=len(self._chunk_indexes),
            message_count=self._message_count,
            metadata_count=len(self._metadata_indexes),
            message_start_time=self._start_time,
            message_end_time=self._end_time,
            schema_count=len(self._schemas),
        )
        group(Opcode.SCHEMA, self._schemas)
        group(Opcode.CHANNEL, self._channels)
        group(Opcode.STATISTICS, [statistics])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, [])
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + summary.count
        for offset in offsets:
            offset.write(summary)
        data = summary.end()
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start), zlib.crc32(data))
        self._write(data)
        self._write_record(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc))
        self._write(MCAP0_MAGIC)
        self._stream.flush()
