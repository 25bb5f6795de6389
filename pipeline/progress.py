"""The progress bar every long-running stage shows."""

from __future__ import annotations

from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)


def stage_progress(*, quiet: bool = False) -> Progress:
    """A rich progress bar: description, bar, done/total, a free-form ``rate`` field, elapsed and ETA.

    Update the ``rate`` field with ``progress.update(task, rate="1520 frames/s")``.
    ``quiet`` disables it (tests, notebooks that do not want output).
    """
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
        disable=quiet,
    )
