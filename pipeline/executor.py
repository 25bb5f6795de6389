"""The one executor every stage hands its work units to.

A unit is a plain picklable value; ``fn(unit)`` does the work, writes its output
under a temporary name and renames it when complete, and returns a small
picklable summary. The units run in this process (``workers <= 1``), in a pool
of local processes (``workers > 1``), or as Ray tasks (``ray="local"``,
``"auto"`` or a cluster address; see :mod:`.ray_executor`). Where they run never
changes what they write: every unit's bytes depend on the unit alone.

A unit that raises is run again, up to ``retries`` more times, unless the
error is an ``L2MError`` (bad input, a file that cannot be written, a result of
another recipe: running it again cannot help); one that still fails comes back
as a :class:`UnitFailure` beside the results of the others,
so the stage reports it by name and a re-run (which skips finished units) does
only what failed.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import TypeVar

from l2m.errors import L2MError

from .failures import ExecutorError, UnitFailure, describe

U = TypeVar("U")
R = TypeVar("R")

RETRIES = 2  # extra attempts of a failing unit: a crashed worker or a full disk may pass, a bug fails them all
PARENT_POLL_S = 0.2  # how soon a worker notices that the process that started it is gone (where there is no PR_SET_PDEATHSIG)
PR_SET_PDEATHSIG = 1  # prctl(2): the signal this process gets when its parent ends (linux/prctl.h)
RAY_MODES = ("local", "auto")  # start a one-machine Ray instance here / join the running cluster


def execution_problems(workers: int, ray: str) -> list[str]:
    """The problems of the execution fields a stage config has, in the words every stage uses."""
    problems = [] if workers >= 1 else [f"workers must be >= 1, got {workers}"]
    problem = ray_address_problem(ray)
    return problems + ([problem] if problem else [])


def ray_address_problem(address: str | None) -> str | None:
    """Why ``address`` is not a Ray setting ("" or None: local processes; local, auto, host:port, ray://host:port), or None."""
    if not address or address in RAY_MODES or address.startswith("ray://") or ":" in address:
        return None
    return f"ray must be local, auto, HOST:PORT or ray://HOST:PORT, got {address!r}"


def exit_with_parent(parent_pid: int) -> None:
    """End this process as soon as ``parent_pid`` is no longer its parent (a worker initializer; a training rank).

    A parent killed with SIGKILL cannot stop its workers, and an orphan would go
    on writing its unit's temporary file, the very file a resumed run writes
    next. On Linux the kernel kills this process when its parent ends
    (``PR_SET_PDEATHSIG``): a watcher thread needs the GIL and a time slice,
    and a busy, niced process waited seconds for them. The signal comes when
    the parent's *thread* that started this process ends; every pool and rank
    here is started by the thread that runs its stage and waits for it. Other
    systems (macOS has no such call) poll the parent's pid every
    ``PARENT_POLL_S``.
    """
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG) failed")
        if os.getppid() != parent_pid:  # the parent ended before the call
            os._exit(1)
        return

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def run_units(
    fn: Callable[[U], R],
    units: Iterable[U],
    workers: int = 1,
    *,
    ray: str | None = None,
    retries: int = RETRIES,
) -> Iterator[tuple[U, R | UnitFailure]]:
    """Run ``fn`` over ``units``; yield ``(unit, result)`` as each finishes, in completion order.

    ``result`` is ``fn(unit)``, or a :class:`UnitFailure` once the unit has failed
    ``1 + retries`` times. ``ray`` empty (or None) runs locally: ``workers <= 1`` in this
    process (easy to debug, no pickling), else in a pool of ``workers`` processes
    started with ``spawn`` (safe next to torch's threads) that exit on their own
    within ``PARENT_POLL_S`` if this process is killed. ``ray`` set runs the units
    as Ray tasks (:func:`.ray_executor.run_on_ray`; ``workers`` is then the CPU
    count of a ``"local"`` instance). Stopping the iteration (Ctrl-C, an
    exception in the caller) cancels the units not yet finished.
    """
    units = list(units)
    problem = ray_address_problem(ray)
    if problem:
        raise ExecutorError(problem)
    if ray:
        from .ray_executor import run_on_ray

        yield from run_on_ray(fn, units, ray, workers=workers, retries=retries)
    elif workers <= 1 or len(units) <= 1:
        for unit in units:
            yield unit, _in_process(fn, unit, retries)
    else:
        yield from _in_pool(fn, units, workers, retries)


def _in_process(fn: Callable[[U], R], unit: U, retries: int) -> R | UnitFailure:
    for attempt in range(1, retries + 2):
        try:
            return fn(unit)
        except Exception as exc:  # noqa: BLE001 - the unit fails alone; its error is reported by name
            error = describe(exc)
            if isinstance(exc, L2MError):
                break
    return UnitFailure(error, attempt)


def _in_pool(fn: Callable[[U], R], units: list[U], workers: int, retries: int) -> Iterator[tuple[U, R | UnitFailure]]:
    context = mp.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=exit_with_parent, initargs=(os.getpid(),)) as pool:
        pending: dict[Future, tuple[U, int]] = {}  # future -> (unit, attempt)
        todo = iter(units)
        try:
            # Keep at most 2 units per worker queued so an interrupt loses little work.
            for unit in todo:
                pending[pool.submit(fn, unit)] = (unit, 1)
                if len(pending) >= 2 * workers:
                    break
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    unit, attempt = pending.pop(fut)
                    try:
                        result = fut.result()
                    except Exception as exc:  # noqa: BLE001
                        if attempt <= retries and not isinstance(exc, L2MError):
                            pending[pool.submit(fn, unit)] = (unit, attempt + 1)
                            continue
                        result = UnitFailure(describe(exc), attempt)
                    yield unit, result
                    nxt = next(todo, None)
                    if nxt is not None:
                        pending[pool.submit(fn, nxt)] = (nxt, 1)
        finally:
            pool.shutdown(wait=True, cancel_futures=True)  # queued units never start; running ones finish
