"""ChunkedMcapWriter writes the bytes mcap's own Writer writes, and mcap's readers read them back."""

from __future__ import annotations

import io

import numpy as np
import pytest
from l2m.datasets.mcap.writer import ChunkedMcapWriter
from mcap.reader import NonSeekingReader, SeekingReader
from mcap.writer import CompressionType, Writer


def _script(writer, flush) -> None:
    """The same calls on either writer: metadata before and after the channels, interleaved channels,
    out-of-order log times within a chunk, a chunk with one channel only, a channel without messages,
    and a last chunk left for finish to close."""
    rng = np.random.default_rng(0)
    writer.start(profile="", library="test")
    writer.add_metadata("first", {"a": "1", "b": "two"})
    s1 = writer.register_schema("s.One", "jsonschema", b'{"type": "object"}')
    s2 = writer.register_schema("s.Two", "protobuf", bytes(rng.integers(0, 256, 300, dtype=np.uint8)))
    a = writer.register_channel("/a", "json", s1)
    b = writer.register_channel("/b", "protobuf", s2, {"k": "v"})
    writer.register_channel("/silent", "json", s1)
    t = 1_000_000
    for chunk in range(5):
        for i in range(7):
            writer.add_message(b, t + 10 * i, bytes(rng.integers(0, 256, 50 + 40 * i, dtype=np.uint8)), t + 10 * i)
            if chunk != 2:
                writer.add_message(a, t + 10 * i - 3, b'{"i": %d}' % i, t + 10 * i - 3, sequence=i)
        t += 1000
        if chunk < 4:
            flush(writer)
    writer.add_metadata("last", {"n": "35"})
    writer.finish()


def test_same_bytes_as_mcap_writer():
    ours = io.BytesIO()
    _script(ChunkedMcapWriter(ours, zstd_level=3), lambda w: w.flush())
    reference = io.BytesIO()
    # mcap's chunks close on flush() only with a size cap the script never reaches; mcap compresses at level 3
    _script(Writer(reference, chunk_size=2**40, compression=CompressionType.ZSTD), lambda w: w.flush())
    assert ours.getvalue() == reference.getvalue()


@pytest.mark.parametrize("reader", [SeekingReader, NonSeekingReader])
def test_mcap_readers_read_it_back(reader):
    buf = io.BytesIO()
    _script(ChunkedMcapWriter(buf, zstd_level=1), lambda w: w.flush())
    buf.seek(0)
    messages = [(channel.topic, message.log_time, message.sequence, len(message.data)) for _, channel, message in reader(buf).iter_messages(log_time_order=False)]
    assert len(messages) == 5 * 7 + 4 * 7
    assert {topic for topic, *_ in messages} == {"/a", "/b"}
    assert messages[:2] == [("/b", 1_000_000, 0, 50), ("/a", 1_000_000 - 3, 0, len(b'{"i": 0}'))]
    buf.seek(0)
    summary = SeekingReader(buf).get_summary()
    assert summary.statistics.message_count == 63
    assert summary.statistics.chunk_count == 5
    assert [c.topic for c in summary.channels.values()] == ["/a", "/b", "/silent"]
    buf.seek(0)
    assert [m.name for m in SeekingReader(buf).iter_metadata()] == ["first", "last"]
