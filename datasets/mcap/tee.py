"""One logging path, two sinks: every record written to an MCAP file is also handed to a mirror.

The mirror (the live Foxglove server of :mod:`l2m.pipeline.live`) sees the same
schemas, channels and message bytes as the file, in the same order, so what a
viewer watches live is what the replay holds. The file's bytes do not depend on
the mirror.
"""

from __future__ import annotations

from typing import Protocol

from .writer import ChunkedMcapWriter


class Mirror(Protocol):
    """What a mirror takes: the message half of :class:`ChunkedMcapWriter`'s calls (ids are its own)."""

    def register_schema(self, name: str, encoding: str, data: bytes) -> int: ...

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int: ...

    def add_message(self, channel_id: int, log_time: int, data: bytes) -> None: ...


class TeeWriter:
    """:class:`ChunkedMcapWriter`'s calls, written to ``writer`` and, schemas, channels and messages, to ``mirror``."""

    def __init__(self, writer: ChunkedMcapWriter, mirror: Mirror) -> None:
        self._writer = writer
        self._mirror = mirror
        self._schemas: dict[int, int] = {}  # file schema id -> mirror schema id
        self._channels: dict[int, int] = {}  # file channel id -> mirror channel id

    def start(self, profile: str = "", library: str = "") -> None:
        self._writer.start(profile, library)

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema_id = self._writer.register_schema(name, encoding, data)
        self._schemas[schema_id] = self._mirror.register_schema(name, encoding, data)
        return schema_id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str] | None = None) -> int:
        channel_id = self._writer.register_channel(topic, message_encoding, schema_id, metadata)
        self._channels[channel_id] = self._mirror.register_channel(topic, message_encoding, self._schemas[schema_id])
        return channel_id

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        self._writer.add_message(channel_id, log_time, data, publish_time, sequence)
        self._mirror.add_message(self._channels[channel_id], log_time, data)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, data)

    def flush(self) -> None:
        self._writer.flush()

    def finish(self) -> None:
        self._writer.finish()
