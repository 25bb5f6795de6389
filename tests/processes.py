"""Process helpers for the tests that kill a parent and check what its children do (Linux /proc)."""

from __future__ import annotations

from pathlib import Path


def alive(pid: int | str) -> bool:
    """Whether ``pid`` runs: a zombie (exited, not yet reaped by whoever adopted it) counts as gone."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"
