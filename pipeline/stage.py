"""The one stage contract: a work unit carries its recipe, and is skipped only when the stored recipe matches.

A recipe is a JSON-able dict of every input that changes a unit's output: the
result-defining config fields, a code or schema version, the sha256 of input
files and of the model checkpoint. Each stage stores it with the unit's output
(collect: the MCAP metadata; label: the shard footer; train: the checkpoint;
evaluate: every episode result and report.json) and, on a re-run, compares:

- the stored recipe equals this run's: the unit is done, skip it;
- it differs: refuse with one line naming the file and the first differing
  field, unless the run says ``overwrite``, which recomputes the unit.

Config fields that never change a result (processes, threads, resume,
overwrite) are marked on the dataclass with :func:`execution`; :func:`recipe_of`
drops them, recursing into nested dataclasses, so a field added later is part
of the recipe unless it is marked, and no list has to be kept by hand. Fields
that only choose which units exist (which maps, which tasks) are marked with
:func:`selection`: they belong to a stage's recipe but not to one unit's, so a
run on fewer maps reuses the units it shares with an earlier one.

:func:`run_stage` is the one driver of every stage's units: lock the output
folder, skip by recipe, run the others on the executor, collect the failures;
:func:`failure_line` is the stage's one error line for those that failed.

One run writes into an output folder at a time: :func:`run_stage` holds
:func:`output_lock` on it while the units run and while the stage writes its
report; a command made of stages (loop, compare-sampling) or one without units
(train, train-rl) holds it itself (:func:`locks_output`). The recipe is checked
again just before each unit's result is renamed into place (:func:`check_unchanged`,
:func:`unit_output`), for a writer the lock cannot see.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import functools
import inspect
import math
import os
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any, Generic, TypeVar

from l2m.datasets.files import atomic_path
from l2m.errors import L2MError

from .executor import UnitFailure, run_units

U = TypeVar("U")
R = TypeVar("R")
C = TypeVar("C")

EXECUTION = "execution"  # the metadata key that marks a field as execution-only
SELECTION = "selection"  # the metadata key that marks a field as choosing units, not shaping one

# The help of every execution option, so that each is spelled and means the same on every command.
EXECUTION_HELP = {
    "workers": "processes running the work (1 = this process)",
    "ray": "run the units as Ray tasks: local (start Ray here, --workers CPUs), auto (join the running cluster) or HOST:PORT; needs pip install '.[ray]'",
    "batch": "episodes a worker runs in lockstep, their frames through the model in one forward pass (1 = one episode at a time)",
    "threads": "torch compute threads per process (0 = torch's default, one per core)",
    "device": "where the network runs: auto (CUDA when torch sees one), cpu or cuda; bf16 autocast where the device has it",
    "overwrite": "recompute outputs recorded with another recipe instead of refusing",
    "resume": "continue OUT/last.pt after a kill; its recipe must match this run's (or --overwrite starts again)",
    "nproc": "data-parallel training processes on this machine (torch DDP, gloo on the CPU, nccl on CUDA; 1 = this process)",
}


class RecipeMismatch(L2MError):
    """An output on disk was made from another recipe than this run's."""


def execution(default: Any) -> Any:
    """A dataclass field that never changes a result (processes, threads, resume, overwrite)."""
    return dataclasses.field(default=default, metadata={EXECUTION: True})


def selection(default: Any = dataclasses.MISSING, *, default_factory: Any = dataclasses.MISSING) -> Any:
    """A dataclass field that chooses which units a stage runs, never what one unit holds (maps, tasks)."""
    return dataclasses.field(default=default, default_factory=default_factory, metadata={SELECTION: True})


def is_execution(f: dataclasses.Field) -> bool:
    return bool(f.metadata.get(EXECUTION, False))


def recipe_of(config: Any, *, per_unit: bool = False) -> Any:
    """``config`` as JSON-able values without its execution fields, recursing into nested dataclasses.

    ``per_unit`` also drops the :func:`selection` fields. Tuples become lists and
    infinite floats the string ``"inf"`` (JSON has no infinity).
    """
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        return {
            f.name: recipe_of(getattr(config, f.name), per_unit=per_unit)
            for f in dataclasses.fields(config)
            if not is_execution(f) and not (per_unit and f.metadata.get(SELECTION, False))
        }
    if isinstance(config, Mapping):
        return {str(k): recipe_of(v, per_unit=per_unit) for k, v in config.items()}
    if isinstance(config, list | tuple):
        return [recipe_of(v, per_unit=per_unit) for v in config]
    if isinstance(config, float) and math.isinf(config):
        return "inf" if config > 0 else "-inf"
    return config


def config_from_recipe(cls: type[C], recipe: Mapping[str, Any]) -> C:
    """The ``cls`` config whose :func:`recipe_of` is ``recipe`` (execution fields at their defaults): how a
    folder made elsewhere is read back. Raises :class:`RecipeMismatch` if ``recipe`` is not one of ``cls``
    (a field it lacks or has more, as when another version of the code wrote it)."""
    defaults = cls()
    values = {f.name: _from_recipe_value(getattr(defaults, f.name), recipe[f.name]) for f in dataclasses.fields(cls) if f.name in recipe}
    try:
        config = cls(**values)
    except (TypeError, ValueError) as exc:
        raise RecipeMismatch(f"not a recipe of {cls.__name__}: {exc}") from None
    found = first_difference(dict(recipe), recipe_of(config))
    if found is not None:
        name, was, now = found
        raise RecipeMismatch(f"not a recipe of this version's {cls.__name__}: {name} is {_show(was)}, read back as {_show(now)}")
    return config


def _from_recipe_value(default: Any, value: Any) -> Any:
    """One field's recipe value as the type of its default: nested configs, tuples, "inf" floats."""
    if dataclasses.is_dataclass(default) and isinstance(value, Mapping):
        return config_from_recipe(type(default), value)
    if isinstance(default, tuple) and isinstance(value, list):
        floats = bool(default) and all(isinstance(v, float) for v in default)
        return tuple(float(v) if floats and v in ("inf", "-inf") else v for v in value)
    if isinstance(default, float) and value in ("inf", "-inf"):
        return float(value)
    return value


_MISSING = object()


def first_difference(stored: Any, current: Any, prefix: str = "") -> tuple[str, Any, Any] | None:
    """The first (dotted field name, stored value, current value) where two recipes differ, None if equal.

    Fields are compared in the current recipe's order, then those only the stored one has.
    """
    if isinstance(stored, dict) and isinstance(current, dict):
        for key in [*current, *(k for k in stored if k not in current)]:
            found = first_difference(stored.get(key, _MISSING), current.get(key, _MISSING), f"{prefix}{key}.")
            if found is not None:
                return found
        return None
    if stored == current and type(stored) is type(current):
        return None
    if isinstance(stored, int | float) and isinstance(current, int | float) and not isinstance(stored, bool) and not isinstance(current, bool) and stored == current:
        return None  # 2 and 2.0 read back from JSON are the same setting
    return prefix.rstrip("."), stored, current


def _show(value: Any) -> str:
    if value is _MISSING:
        return "nothing"
    if isinstance(value, str) and len(value) == 64 and all(c in "0123456789abcdef" for c in value):
        return value[:12] + "…"  # a sha256
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def mismatch_message(path: str | Path, stored: Any, current: Any) -> str | None:
    """The one-line refusal for an output at ``path`` whose stored recipe differs, None if it matches."""
    found = first_difference(stored, current)
    if found is None:
        return None
    name, was, now = found
    if stored is None:
        return f"{path}: recorded without a recipe (an older version wrote it); use --overwrite or another --out"
    return f"{path}: recorded with {name} {_show(was)}, this run has {_show(now)}; use --overwrite or another --out"


def is_done(path: str | Path, stored: Any, current: Any, *, overwrite: bool) -> bool:
    """Whether the output at ``path`` with recipe ``stored`` is this unit's: True skips it, False recomputes it.

    A differing recipe raises :class:`RecipeMismatch` unless ``overwrite``.
    """
    message = mismatch_message(path, stored, current)
    if message is None:
        return True
    if overwrite:
        return False
    raise RecipeMismatch(message)


# -- one writer per output folder ---------------------------------------------------------------

LOCK_NAME = ".lock"  # DIR/.lock: held (flock) for the whole run, holds the holder's pid


class OutputLocked(L2MError):
    """Another run is writing into this output folder."""


class OutputUnwritable(L2MError):
    """The output folder cannot be made or written (a file, a read-only mount, no permission)."""


_held: dict[Path, list] = {}  # folder -> [open lock file, depth]: a stage that runs another into its own folder re-enters


@contextlib.contextmanager
def output_lock(out_dir: str | Path) -> Iterator[Path]:
    """Hold an exclusive lock on ``out_dir`` (made if missing) for the block; yields the folder.

    ``fcntl.flock`` on ``out_dir/.lock``, which then holds this process's pid. A
    second run into a locked folder raises :class:`OutputLocked` at once, naming
    the folder and the holder's pid; the lock goes with the holder, even killed
    with SIGKILL (the kernel drops it), so a stale ``.lock`` file never blocks.
    Re-entrant within one process (a loop runs label and train into its own
    folders, compare-sampling runs loops into its). A folder that cannot be made
    or written raises :class:`OutputUnwritable` before any unit runs; a run that
    writes nothing there leaves no lock file, nor the folders it made.
    On NFS, flock is emulated with a byte-range lock on Linux >= 2.6.12 (every
    client sees it); an NFS mount without a lock manager (``nolock``) makes the
    lock local to each machine, and then only the write-time recipe check
    (:func:`check_unchanged`) stands between two machines' runs.
    """
    folder = Path(out_dir)
    key = folder.resolve()
    if key in _held:
        _held[key][1] += 1
        try:
            yield folder
        finally:
            _held[key][1] -= 1
        return
    made = [d for d in (folder, *folder.parents) if not d.exists()]  # removed again if the run writes nothing
    try:
        folder.mkdir(parents=True, exist_ok=True)
        f = open(folder / LOCK_NAME, "a+")
    except OSError as exc:
        why = "a file is in the way" if folder.exists() and not folder.is_dir() else exc.strerror or str(exc)
        raise OutputUnwritable(f"{folder}: cannot write the output folder here ({why})") from None
    try:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            pid = f.read().strip() or "unknown"
            raise OutputLocked(f"{folder}: another run (pid {pid}) is writing into this folder; wait for it to finish or use another --out") from None
        f.seek(0)
        f.truncate()
        f.write(f"{os.getpid()}\n")
        f.flush()
        _held[key] = [f, 1]
        try:
            yield folder
        finally:
            del _held[key]
            _remove_if_unused(folder, made)
    finally:
        f.close()  # closing drops the flock; a kept .lock file blocks nothing


def _remove_if_unused(folder: Path, made: list[Path]) -> None:
    """Remove the lock file, and the folders ``made`` for it, when the run wrote nothing else into ``folder``."""
    with contextlib.suppress(OSError):
        if [p.name for p in folder.iterdir()] == [LOCK_NAME]:
            (folder / LOCK_NAME).unlink()
            for d in made:
                d.rmdir()


def locks_output(parameter: str) -> Callable:
    """Decorate a stage function so that its argument ``parameter`` (the output folder) is locked for the call."""

    def decorate(stage: Callable) -> Callable:
        signature = inspect.signature(stage)

        @functools.wraps(stage)
        def locked(*args: Any, **kwargs: Any) -> Any:
            with output_lock(signature.bind(*args, **kwargs).arguments[parameter]):
                return stage(*args, **kwargs)

        return locked

    return decorate


# -- the recipe checked again when a unit's result is written -----------------------------------


def check_unchanged(path: str | Path, read_recipe: Callable[[Path], Any], recipe: Any, *, overwrite: bool) -> None:
    """Refuse to replace ``path`` if it now holds a result of another recipe (:class:`RecipeMismatch`).

    Called just before a unit's result is renamed into place: the check before
    the first unit does not see a result that another run (one without the
    lock: another machine on an NFS mount without locking) wrote since.
    ``read_recipe(path)`` gives the stored recipe (None when unreadable: then
    the file is a damaged one this unit may replace). ``overwrite`` replaces
    whatever is there.
    """
    path = Path(path)
    if overwrite or not path.exists():
        return
    stored = read_recipe(path)
    if stored is None:
        return
    message = mismatch_message(path, stored, recipe)
    if message is not None:
        raise RecipeMismatch(message.replace("; use", " (written by another run while this one ran); use"))


@contextlib.contextmanager
def unit_output(path: str | Path, read_recipe: Callable[[Path], Any], recipe: Any, *, overwrite: bool) -> Iterator[Path]:
    """:func:`~l2m.datasets.files.atomic_path` for a unit's result, with :func:`check_unchanged` before the rename."""
    with atomic_path(path) as tmp:
        yield tmp
        check_unchanged(path, read_recipe, recipe, overwrite=overwrite)


@dataclasses.dataclass(frozen=True)
class StageRun(Generic[U, R]):
    """What :func:`run_stage` did with a stage's units, each list in the order the units came or finished."""

    skipped: list[tuple[U, R]]  # (unit, its stored output): recorded with this run's recipe
    ran: list[tuple[U, R]]  # (unit, what its run returned)
    failed: list[tuple[U, UnitFailure]]  # units that failed every attempt

    @property
    def results(self) -> list[R]:
        """The outputs of the skipped units, then those of the units run."""
        return [r for _, r in self.skipped] + [r for _, r in self.ran]


@contextlib.contextmanager
def run_stage(
    fn: Callable[[U], R],
    units: Iterable[U],
    *,
    out_dir: str | Path,
    stored: Callable[[U], R | None],
    workers: int = 1,
    ray: str | None = None,
    on_start: Callable[[list[tuple[U, R]]], None] | None = None,
    on_result: Callable[[U, R | UnitFailure], None] | None = None,
) -> Iterator[StageRun[U, R]]:
    """The stage driver: lock ``out_dir``, skip each unit whose stored output has this run's recipe, run the others.

        with run_stage(collect_unit, units, out_dir=out, stored=finished_counts) as done:
            ...  # write the stage's report from done: the folder is still this run's

    The folder is locked (:func:`output_lock`, made if missing) before any recipe
    is read and stays locked until the block ends, so what the stage writes from
    the results (a report, a manifest) is this run's too; a second run fails here
    at once (:class:`OutputLocked`), and an unwritable folder too (:class:`OutputUnwritable`).
    ``stored(unit)`` is the unit's output on disk when its recipe matches, None
    when the unit must run; it raises :class:`RecipeMismatch` (see :func:`is_done`)
    for an output of another recipe. Every unit is checked before any runs, so a
    refusal leaves nothing half done. The others go to
    :func:`~l2m.pipeline.executor.run_units` (``workers``, ``ray``); each unit checks
    its recipe again when its result is written (:func:`unit_output`), in the
    process that writes it. ``on_start(skipped)`` sees the skipped units and their
    outputs before any unit runs (a progress bar starts there, stale files of a
    killed run go); ``on_result(unit, result)`` sees each run unit's result, or its
    :class:`~l2m.pipeline.executor.UnitFailure`, as it finishes. The block gets a
    :class:`StageRun`.
    """
    with output_lock(out_dir):
        skipped, todo = [], []
        for unit in units:
            output = stored(unit)
            if output is None:
                todo.append(unit)
            else:
                skipped.append((unit, output))
        if on_start is not None:
            on_start(skipped)
        ran, failed = [], []
        for unit, result in run_units(fn, todo, workers, ray=ray or None):
            if isinstance(result, UnitFailure):
                failed.append((unit, result))
            else:
                ran.append((unit, result))
            if on_result is not None:
                on_result(unit, result)
        yield StageRun(skipped, ran, failed)


def failure_line(failed: list[tuple[str, str]], total: int, what: str) -> str:
    """The one error line of a stage whose units ``failed`` (name, error) every attempt, of ``total`` ``what``."""
    named = "; ".join(f"{name}: {error}" for name, error in failed)
    return f"{len(failed)} of {total} {what} failed after retries (the others are saved; run again to redo them): {named}"
