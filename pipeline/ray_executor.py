"""Work units as Ray tasks: the same units, the same bytes, on one machine or on a cluster.

    for unit, result in run_units(collect_unit, units, ray="auto"): ...

``ray="local"`` starts a Ray instance on this machine (``workers`` CPUs, or
every core when ``workers`` is 1), every server of it listening on loopback
only, and stops it at the end, also when SIGTERM or Ctrl-C stops the driver
(:mod:`.signals`); ``"auto"`` joins the
cluster that ``ray start`` set up on this node; ``HOST:PORT`` or
``ray://HOST:PORT`` joins that one. A process already connected to Ray
(``ray.init`` called earlier) is used as it is and stays connected.

Each unit is one task asking for one CPU, all submitted at once so that the
scheduler (and an autoscaler) sees the whole demand. Ray runs a failing task
again up to ``retries`` times (``max_retries``: a crashed worker or a lost node;
``retry_exceptions``: an exception), except for an ``L2MError``, which the task
returns as the unit's failure after one attempt; one that fails every attempt
comes back as a :class:`~.failures.UnitFailure`. Leaving the loop early, Ctrl-C included,
cancels every task not yet finished (``force``: a unit is native code in the
sim or the labeller and cannot be interrupted politely).

Paths: a task runs in the driver's working directory where its node has it, so
relative paths mean what they mean locally. Every input and output path must be
on a file system that every node mounts at the same place (NFS, Lustre, a cloud
file share): a unit writes a temporary file and renames it, which needs a real
file system. Object storage URLs (``s3://``, ``gs://``) are not supported.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

from l2m.errors import L2MError

from .failures import ExecutorError, UnitFailure, describe

U = TypeVar("U")
R = TypeVar("R")

INSTALL = "pip install '.[ray]'"
LOOPBACK = "127.0.0.1"  # the node address of a --ray local instance
# Ray (2.61) binds each server of a node to localhost only when the node's address is a loopback one
# (else to "::" or the machine's address), and ray.init turns a loopback _node_ip_address into the
# machine's address unless Ray runs "clusterless", as it does by default on macOS and Windows
# (services.resolve_ip_for_localhost, ray_constants.ENABLE_RAY_CLUSTER). A local instance is started
# clusterless: gcs_server, the raylet, the agents and every worker then listen on loopback only
# (tests/test_ray.py lists their sockets).
CLUSTERLESS_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"  # Ray reads it once, when ray_constants is imported


def import_ray():
    """The ``ray`` module, or an :class:`ExecutorError` naming the install command."""
    try:
        import ray
    except ImportError:
        raise ExecutorError(f"--ray needs Ray, which is not installed here: {INSTALL}") from None
    return ray


@contextlib.contextmanager
def _clusterless(ray: Any) -> Iterator[None]:
    """Ray as on macOS and Windows while a local instance starts: its node address stays loopback.

    The driver reads the setting from ``ray_constants`` (imported, maybe before this
    call), the processes it starts (GCS, raylet, agents, and through the raylet every
    worker) from the environment they inherit; both are put back afterwards, so a
    later ``ray.init`` in this process may join a cluster again.
    """
    from ray._private import ray_constants  # the setting's one home in Ray; AttributeError if it moves

    saved_env, saved_constant = os.environ.get(CLUSTERLESS_ENV), ray_constants.ENABLE_RAY_CLUSTER
    os.environ[CLUSTERLESS_ENV] = "0"
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = saved_constant
        if saved_env is None:
            del os.environ[CLUSTERLESS_ENV]
        else:
            os.environ[CLUSTERLESS_ENV] = saved_env


@contextlib.contextmanager
def ray_connection(address: str, num_cpus: int | None = None, **init: Any) -> Iterator[Any]:
    """Connect this process to Ray for the block (see the module docstring); yields the ``ray`` module.

    ``num_cpus`` and ``init`` (e.g. ``object_store_memory`` [bytes]) apply to a
    ``"local"`` instance only: a running cluster has its own resources.
    """
    ray = import_ray()
    if ray.is_initialized():
        yield ray
        return
    on_term = signal.getsignal(signal.SIGTERM)
    if address == "local":
        with _clusterless(ray):  # every server of the instance on loopback (see the note at LOOPBACK)
            ray.init(address="local", num_cpus=num_cpus, include_dashboard=False, logging_level=logging.WARNING,
                     _node_ip_address=LOOPBACK, **init)
    else:
        try:
            ray.init(address=address, logging_level=logging.WARNING)
        except Exception as exc:  # noqa: BLE001 - ConnectionError, or a GCS timeout as RuntimeError: all one line
            raise ExecutorError(f"cannot join the Ray cluster at {address}: {describe(exc)}") from None
    if callable(on_term) and threading.current_thread() is threading.main_thread():
        # Ray's core worker puts its own SIGTERM handler in place, which exits at once without shutting
        # the instance down: put this process's back (pipeline/signals.py: SIGTERM stops it as Ctrl-C does).
        signal.signal(signal.SIGTERM, on_term)
    try:
        yield ray
    finally:
        ray.shutdown()


WAIT_S = 0.2  # [s] between checks for Ctrl-C while tasks run


def _task(fn: Callable[[U], R], cwd: str, unit: U) -> R | UnitFailure:
    """One unit in a Ray worker, in the driver's working directory if this node has it.

    An :class:`L2MError` (bad input, an output that cannot be written) comes back as
    the unit's failure, not raised: Ray would run the task again, as it does after a
    crash, and a second attempt cannot help (the executor's rule for local processes too).
    """
    if os.getcwd() != cwd:
        with contextlib.suppress(OSError):  # absent on this node: absolute paths still work
            os.chdir(cwd)
    try:
        return fn(unit)
    except L2MError as exc:
        return UnitFailure(describe(exc), attempts=1)


def run_on_ray(
    fn: Callable[[U], R], units: list[U], address: str, *, workers: int, retries: int
) -> Iterator[tuple[U, R | UnitFailure]]:
    """``run_units`` on Ray: yield ``(unit, result or UnitFailure)`` in completion order."""
    if not units:
        return
    with ray_connection(address, num_cpus=workers if workers > 1 else None) as ray:
        task = ray.remote(_task).options(num_cpus=1, max_retries=retries, retry_exceptions=True)
        cwd = os.getcwd()
        pending = {task.remote(fn, cwd, unit): unit for unit in units}
        try:
            while pending:
                # A bounded wait: Python runs a signal handler (Ctrl-C) only between calls, and an
                # unbounded ray.wait blocks in C until a task finishes.
                try:
                    done, _ = ray.wait(list(pending), num_returns=1, timeout=WAIT_S)
                except SystemError as exc:  # a stop signal's exception, raised in Ray's C code, comes back wrapped
                    cause = exc.__cause__
                    if cause is None or isinstance(cause, Exception):
                        raise
                    raise cause from None
                for ref in done:
                    unit = pending.pop(ref)
                    try:
                        result = ray.get(ref)
                    except Exception as exc:  # noqa: BLE001 - the unit fails alone; its error is reported by name
                        result = UnitFailure(describe(exc), 1 + retries)
                    yield unit, result
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)
