"""The one executor every stage hands its work units to.

A unit is a plain picklable value; ``fn(unit)`` does the work, writes its output
under a temporary name and renames it when complete, and returns a small
picklable summary. Local processes run the units today (``workers``); a Ray or
Dask executor only has to provide the same ``run_units`` signature.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import TypeVar

U = TypeVar("U")
R = TypeVar("R")


PARENT_POLL_S = 0.2  # how soon a worker notices that the process that started it is gone


def _exit_with_parent(parent_pid: int) -> None:
    """Worker initializer: exit as soon as the parent process is gone.

    A parent killed with SIGKILL cannot stop its workers, and an orphan would go
    on writing its unit's temporary file, the very file a resumed run writes
    next. Polling the parent's pid works on every POSIX system (Linux's
    PR_SET_PDEATHSIG does not exist on macOS).
    """

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def run_units(fn: Callable[[U], R], units: Iterable[U], workers: int = 1) -> Iterator[tuple[U, R]]:
    """Run ``fn`` over ``units``; yield ``(unit, result)`` as each finishes.

    ``workers <= 1`` runs in this process (easy to debug, no pickling). With more
    workers, units run in a pool of ``workers`` processes started with ``spawn``
    (safe next to torch's threads) and results arrive in completion order. An
    exception in a unit is re-raised here, after the units already running finish.
    Workers exit on their own within ``PARENT_POLL_S`` if this process is killed.
    """
    units = list(units)
    if workers <= 1 or len(units) <= 1:
        for unit in units:
            yield unit, fn(unit)
        return
    context = mp.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_exit_with_parent, initargs=(os.getpid(),)) as pool:
        pending: dict[Future, U] = {}
        todo = iter(units)
        # Keep at most 2 units per worker queued so an interrupt loses little work.
        for unit in todo:
            pending[pool.submit(fn, unit)] = unit
            if len(pending) >= 2 * workers:
                break
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                unit = pending.pop(fut)
                yield unit, fut.result()
                nxt = next(todo, None)
                if nxt is not None:
                    pending[pool.submit(fn, nxt)] = nxt
