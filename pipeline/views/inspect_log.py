"""``inspect FILE.mcap``: what a walk log holds, read in one streaming pass (works on truncated logs too)."""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from l2m.datasets import topics as T
from l2m.datasets.errors import LogError
from l2m.datasets.mcap.reader import open_stream
from l2m.datasets.walk_log import METADATA_NAME


@dataclass(frozen=True)
class TopicStats:
    topic: str
    schema: str  # schema name, "" for a schemaless channel
    encoding: str  # message encoding
    messages: int


@dataclass(frozen=True)
class LogSummary:
    """What :func:`inspect_log` found. ``complete`` is False for a truncated log; ``cut`` then says where."""

    path: str
    complete: bool
    cut: str
    size_bytes: int
    topics: list[TopicStats]
    duration_s: float
    walks: int
    frames: int
    events: dict[str, int]
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    def readable(self) -> str:
        """One line: how much of the log could be read."""
        kinds = ", ".join(f"{k} {v}" for k, v in sorted(self.events.items()))
        return f"{self.walks} walks, {self.frames} frames, {self.duration_s:.1f} s" + (f" (events: {kinds})" if kinds else "")

    def lines(self) -> list[str]:
        """A human-readable report."""
        out = [f"{self.path}: MCAP walk log, {self.size_bytes / 1e6:.2f} MB, " + ("complete" if self.complete else f"TRUNCATED ({self.cut})")]
        meta = self.metadata.get(METADATA_NAME, {})
        if meta:
            out.append(f"  map seed {meta.get('map_seed', '?')}, code version {meta.get('code_version', '?')}")
            try:
                config = json.loads(meta.get("config", "{}"))
            except json.JSONDecodeError:
                config = {}
            env = config.get("env", {})
            if env:
                out.append(f"  camera {env.get('width')}x{env.get('height')}, hfov {env.get('hfov_deg')} deg; policy {config.get('policy', '?')}, seed {config.get('seed', '?')}")
        out.append(f"  {self.readable()}")
        width = max((len(t.topic) for t in self.topics), default=5)
        out.append(f"  {'topic':<{width}}  {'messages':>8}  schema (encoding)")
        for t in self.topics:
            out.append(f"  {t.topic:<{width}}  {t.messages:>8}  {t.schema or '-'} ({t.encoding})")
        return out


def inspect_log(path: str | Path) -> LogSummary:
    """Stream one log and summarise it: topics, schemas, message counts, duration, walks and events.

    A truncated log gives a summary of its readable part with ``complete=False``;
    a file that is not MCAP raises :class:`LogError`.
    """
    path = Path(path)
    with open_stream(path) as stream:
        counts: Counter[str] = Counter()
        events: Counter[str] = Counter()
        first = last = None
        for topic, t_ns, data in stream.messages():
            counts[topic] += 1
            first = t_ns if first is None else min(first, t_ns)
            last = t_ns if last is None else max(last, t_ns)
            if topic == T.EVENTS:
                try:
                    events[json.loads(data)["kind"]] += 1
                except (ValueError, KeyError, TypeError):
                    raise LogError(f"{path}: malformed {T.EVENTS} message at log time {t_ns}") from None
    topics = []
    for channel in sorted(stream.channels.values(), key=lambda c: c.topic):
        schema = stream.schemas.get(channel.schema_id)
        topics.append(TopicStats(channel.topic, schema.name if schema else "", channel.message_encoding, counts[channel.topic]))
    walks = events.pop("start", 0)
    return LogSummary(
        path=str(path),
        complete=stream.complete,
        cut=stream.cut,
        size_bytes=stream.size,
        topics=topics,
        duration_s=0.0 if first is None else (last - first) / 1e9,
        walks=walks,
        frames=counts[T.RGB],
        events=dict(events),
        metadata=dict(stream.metadata),
    )
