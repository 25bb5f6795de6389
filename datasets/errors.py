"""The exceptions and warnings of the on-disk formats, under one root."""

from __future__ import annotations

from l2m.errors import L2MError


class DatasetError(L2MError):
    """Root of every error about a file this package reads or writes.

    Messages are one line that names the file and the problem.
    """


class LogError(DatasetError):
    """An MCAP walk log that cannot be read: not MCAP, a missing topic, an inconsistent message."""


class TruncatedLogWarning(UserWarning):
    """An MCAP walk log ends before its footer (writer killed); what precedes the cut was read."""


class ShardError(DatasetError):
    """A labelled-frame dataset or shard that cannot be trusted: missing, changed since its manifest, another schema."""
