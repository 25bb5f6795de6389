"""Stage 2, label: MCAP walk logs -> Parquet shards of back-projected partial labels (docs/design.md §5, §6, §12).

    report = label(LabelConfig(workers=2), "runs/logs", "runs/dataset")

Work unit = one log = one shard, ``data/shard-<log stem>.parquet``, written
under a temporary name and renamed when complete. A shard's footer records its
recipe (:func:`shard_recipe`: the schema version, the source log's sha256 and
the label config). A re-run skips every shard whose recipe matches and labels
the missing ones, so a killed run, resumed, ends with the same bytes; a shard
with another recipe is refused, before anything is written, with one line
naming it and the first differing field, or relabelled with ``overwrite``. The
manifest is written last, after the card and ``label.json``, and only when every
log labelled: a run with a failed log leaves its shards for a re-run but no
dataset.

The labels come from agent-side data only (:func:`agent_inputs`: depth,
intrinsics, estimated poses, damage and bump feedback). The log is read once
with its ground truth, which goes only into the ``gt_navigability`` column and
the label-quality counts, never into the labeller.

A log that cannot be read (not MCAP, a missing topic, an image size that
disagrees with the calibration) fails alone with a one-line error naming it;
the others go on, and the report lists the failures. A truncated log is
labelled up to its cut, with its warning in the report.
"""

from __future__ import annotations

import os
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from l2m.datasets.dataset_card import write_card
from l2m.datasets.errors import DatasetError, LogError, TruncatedLogWarning
from l2m.datasets.files import TMP_SUFFIX, write_json_atomic
from l2m.datasets.manifest import (
    DATA_DIR,
    MANIFEST_NAME,
    REPORT_NAME,
    SCHEMA_VERSION,
    ShardFile,
    sha256_file,
    write_manifest,
)
from l2m.datasets.shards import (
    ShardWriter,
    label_quality,
    read_counts,
    shard_name,
)
from l2m.datasets.walk_log import Walk, read_walks
from l2m.errors import L2MError
from l2m.sim.camera import PinholeCamera

from .executor import UnitFailure
from .labels.backproject import LabelConfig, label_walk
from .progress import stage_progress
from .stage import is_done, run_stage, unit_output


class LabelError(L2MError):
    """The label stage cannot start: no logs, or an output directory it must not write into."""


@dataclass(frozen=True)
class LabelUnit:
    """One log to label into one shard (plain values: picklable for any executor)."""

    log: str  # path of the MCAP walk log
    shard: str  # path of the shard to write
    config: dict  # LabelConfig.to_dict()
    overwrite: bool = False  # replace a shard of another recipe (LabelConfig.overwrite, not in to_dict)


def agent_inputs(walk: Walk) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, PinholeCamera]:
    """What the labeller may see of a walk: depth (F, H, W), estimated poses (F, 3), damage (F,), bump (F,), camera.

    Nothing of the ground truth (true pose, navigability) passes through here.
    """
    frames = walk.frames
    depth = np.stack([f.depth for f in frames])
    poses = np.array([f.pose for f in frames], dtype=np.float64)
    damage = np.array([f.feedback.damage for f in frames], dtype=np.float64)
    bump = np.array([f.feedback.bump for f in frames], dtype=bool)
    return depth, poses, damage, bump, walk.camera


def shard_recipe(schema_version: str, extra: dict) -> dict:
    """What a shard is made from: the schema version, the source log's sha256 and the label config."""
    return {"schema_version": schema_version, "source_sha256": extra.get("source_sha256"), "label_config": extra.get("label_config")}


def label_unit(unit: LabelUnit) -> dict:
    """Label one log into its shard (the stage driver skips a finished one: :func:`finished_label`). Never raises
    on bad input.

    Returns ``{"log", "shard", "ok", "skipped", "error", "truncated", "frames", "seconds", "entry", "counts"}``.
    """
    log, shard = Path(unit.log), Path(unit.shard)
    start = time.perf_counter()
    try:
        extra = {"source_log": log.name, "source_sha256": sha256_file(log), "label_config": unit.config}
        _write_shard(log, shard, LabelConfig.from_dict(unit.config), extra, overwrite=unit.overwrite)
        done = read_counts(shard)
    except DatasetError as exc:
        return _result(unit, error=str(exc))
    except OSError as exc:
        return _result(unit, error=f"{log}: {exc.strerror or exc}")
    return _result(unit, done, frames=done["rows"], seconds=time.perf_counter() - start)


def finished_label(unit: LabelUnit) -> dict | None:
    """The result of a unit whose shard is complete and made from this very recipe (skipped), None if the log
    must be labelled. A shard of another recipe raises ``RecipeMismatch`` unless ``unit.overwrite``."""
    log, shard = Path(unit.log), Path(unit.shard)
    if not shard.is_file():
        return None
    try:
        done = read_counts(shard)
        extra = {"source_log": log.name, "source_sha256": sha256_file(log), "label_config": unit.config}
    except (DatasetError, OSError):
        return None  # a damaged shard is labelled again; an unreadable log fails in its unit, by name
    if not is_done(shard, shard_recipe(done["schema_version"], done["extra"]), shard_recipe(SCHEMA_VERSION, extra), overwrite=unit.overwrite):
        return None
    if done["extra"].get("source_log") != log.name:
        return None  # the same recipe from a log of another name: its rows name the other log
    return _result(unit, done, skipped=True)


def _result(unit: LabelUnit, done: dict | None = None, *, error: str = "", skipped: bool = False, frames: int = 0, seconds: float = 0.0) -> dict:
    """A unit's result: a failure (``error``), or its shard's counts ``done`` with the manifest entry."""
    log, shard = Path(unit.log), Path(unit.shard)
    result = {"log": log.name, "shard": shard.name, "ok": False, "skipped": skipped, "error": error, "truncated": "", "frames": frames}
    if done is None:
        return result
    result.update(ok=True, truncated=done["extra"].get("truncated", ""), counts=done, seconds=seconds)
    result["entry"] = ShardFile(
        path=f"{DATA_DIR}/{shard.name}",
        rows=done["rows"],
        bytes=shard.stat().st_size,
        sha256=sha256_file(shard),
        walks=tuple(done["walks"]),
        map_seeds=tuple(done["map_seeds"]),
        row_groups=done["row_groups"],
        source_log=log.name,
    )
    return result


def _counts(shard: Path) -> dict | None:
    """The counts of a complete shard at ``shard``, None if there is none or it is damaged (labelled again)."""
    if not shard.is_file():
        return None
    try:
        return read_counts(shard)
    except DatasetError:
        return None


def stored_recipe(shard: Path) -> dict | None:
    """The recipe of a complete shard at ``shard``, None if there is none or it is damaged."""
    done = _counts(shard)
    return None if done is None else shard_recipe(done["schema_version"], done["extra"])


def _write_shard(log: Path, shard: Path, config: LabelConfig, extra: dict, *, overwrite: bool) -> None:
    """Stream the log's walks through the labeller into ``shard`` (atomically)."""
    recipe = shard_recipe(SCHEMA_VERSION, extra)
    with unit_output(shard, stored_recipe, recipe, overwrite=overwrite) as tmp, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", TruncatedLogWarning)
        writer: ShardWriter | None = None
        try:
            for walk in read_walks(log, ground_truth=True):
                if writer is None:
                    writer = ShardWriter(tmp, width=walk.camera.width, height=walk.camera.height, K=walk.K, label_config=config.to_dict())
                    first = walk
                elif walk.camera != first.camera or not np.array_equal(walk.K, first.K):
                    raise LogError(f"{log}: walk {walk.walk_id} has camera {walk.camera.resolution} K={walk.K.ravel().tolist()}, unlike walk {first.walk_id}")
                depth, poses, damage, bump, camera = agent_inputs(walk)
                truth = [f.gt_navigability for f in walk.frames]
                if truth[0] is None:  # a robot's log (import-ros2): no ground truth; the footer and the report say so
                    extra["ground_truth"] = False
                labels, weights, _ = label_walk(depth, poses, damage, bump, camera, config)
                writer.write_walk(
                    walk_id=walk.walk_id,
                    map_seed=walk.map_seed,
                    steps=np.array([f.step for f in walk.frames]),
                    log_time_ns=np.array([f.log_time_ns for f in walk.frames]),
                    rgb=np.stack([f.rgb for f in walk.frames]),
                    depth_m=depth,
                    label=labels,
                    weight=weights,
                    pose=poses,
                    source_log=log.name,
                    gt_navigability=np.zeros(depth.shape, bool) if truth[0] is None else np.stack(truth),  # measuring only
                )
            truncated = [str(w.message) for w in caught if issubclass(w.category, TruncatedLogWarning)]
            if writer is None:
                raise LogError(truncated[0] if truncated else f"{log}: no frames to label")
            writer.finish({**extra, "truncated": in_logs_dir(truncated[0], log.parent) if truncated else ""})
        finally:
            if writer is not None:
                writer.close()
    for w in caught:
        if not issubclass(w.category, TruncatedLogWarning):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)


def label(config: LabelConfig, logs_dir: str | Path, out_dir: str | Path, *, quiet: bool = False) -> dict:
    """Label every ``*.mcap`` log in ``logs_dir`` into the dataset directory ``out_dir``; returns the report.

    The report (also ``out_dir/label.json``) lists failed logs under ``failed``;
    the caller decides the exit status. If every log fails, nothing is written
    and ``LabelError`` names the first failure. ``config.workers`` and
    ``config.ray`` say where the units run, never what they write.
    """
    logs_dir, out = Path(logs_dir), Path(out_dir)
    if not logs_dir.is_dir():
        raise LabelError(f"{logs_dir}: " + ("not a directory of MCAP logs" if logs_dir.exists() else "no such directory"))
    logs = sorted(p for p in logs_dir.glob("*.mcap") if p.is_file())
    if not logs:
        raise LabelError(f"{logs_dir}: no MCAP logs (*.mcap) to label")
    if out.resolve() == logs_dir.resolve():
        raise LabelError(f"{out}: the dataset directory must not be the logs directory")
    data = out / DATA_DIR
    existed = [d for d in (out, data) if d.exists()]
    units = [LabelUnit(str(log), str(out / shard_name(log.name)), config.to_dict(), config.overwrite) for log in logs]
    removed: list[str] = []
    start = time.perf_counter()
    frames_done = 0
    with stage_progress(quiet=quiet) as progress:
        task = progress.add_task("label", total=len(units), rate="")

        def begin(skipped: list) -> None:  # every recipe checked, nothing run yet
            # Until this run's manifest is written last, the directory is not a finished dataset.
            (out / MANIFEST_NAME).unlink(missing_ok=True)
            removed.extend(_remove_stale(data, {Path(u.shard).name for u in units}) if data.is_dir() else [])
            progress.update(task, advance=len(skipped))

        def show(unit: LabelUnit, result: dict | UnitFailure) -> None:
            nonlocal frames_done
            if isinstance(result, UnitFailure):  # not bad input (label_unit reports that itself): a crash, every attempt
                result = _result(unit, error=f"{unit.log}: {result.error} ({result.attempts} attempts)")
            frames_done += result["frames"]
            if result["error"]:
                progress.console.print(f"error: {result['error']}", markup=False, highlight=False, soft_wrap=True)
            elif result["truncated"]:
                progress.console.print(f"warning: {result['truncated']}", markup=False, highlight=False, soft_wrap=True)
            rate = frames_done / max(time.perf_counter() - start, 1e-9)
            progress.update(task, advance=1, rate=f"{rate:,.0f} frames/s")

        with run_stage(label_unit, units, out_dir=out, stored=finished_label, workers=config.workers, ray=config.ray,
                       on_start=begin, on_result=show) as done:
            results = done.results + [_result(u, error=f"{u.log}: {f.error} ({f.attempts} attempts)") for u, f in done.failed]
            seconds = time.perf_counter() - start

            results.sort(key=lambda r: r["log"])
            good = _one_camera([r for r in results if r["ok"]], data)
            for r in results:
                if r["error"]:  # a shard left by an earlier run of a log that now fails is no longer its label
                    (data / r["shard"]).unlink(missing_ok=True)
            failed = [{"log": r["log"], "error": r["error"]} for r in results if r["error"]]
            if not good:
                for d in (data, out):  # the directories this run made, left empty by the failed logs
                    if d not in existed and d.is_dir() and not any(d.iterdir()):
                        d.rmdir()
                raise LabelError(failure_line(failed, len(results)))
            report = _report(config, logs_dir, out, good, failed, removed, frames_done, seconds)
            write_json_atomic(out / REPORT_NAME, portable(report, logs_dir))
            if not failed:  # a dataset is complete or it is not one: the shards stay for a re-run, the manifest waits for it
                width, height, K = good[0]["counts"]["width"], good[0]["counts"]["height"], good[0]["counts"]["K"]
                entries = [r["entry"] for r in good]
                write_card(out, entries, report, width=width, height=height)
                write_manifest(out, entries, width=width, height=height, K=K, label_config=config.to_dict())
            return report


def failure_line(failed: list[dict], logs: int) -> str:
    """One line for the logs that failed: the error of one, else their names and the first error."""
    if len(failed) == 1:
        return f"1 of {logs} logs failed: {failed[0]['error']}"
    return f"{len(failed)} of {logs} logs failed: {', '.join(f['log'] for f in failed)}; the first: {failed[0]['error']}"


def _remove_stale(data: Path, wanted: set[str]) -> list[str]:
    """Delete shards of logs no longer in the logs directory, and temporary files of a killed run."""
    removed = []
    for path in sorted(data.glob("shard-*.parquet*")):
        if path.name not in wanted or path.name.endswith(TMP_SUFFIX):
            path.unlink()
            if not path.name.endswith(TMP_SUFFIX):
                removed.append(path.name)
    return removed


def _one_camera(good: list[dict], data: Path) -> list[dict]:
    """Keep the shards whose camera matches the first (sorted by log); the others fail by name and are removed."""
    if not good:
        return good
    first = good[0]["counts"]
    kept = []
    for r in good:
        c = r["counts"]
        if (c["width"], c["height"]) == (first["width"], first["height"]) and np.allclose(c["K"], first["K"]):
            kept.append(r)
            continue
        (data / r["shard"]).unlink(missing_ok=True)
        r.update(ok=False, error=f"{r['log']}: camera {c['width']}x{c['height']} differs from {good[0]['log']}'s {first['width']}x{first['height']}: one dataset holds one camera")
    return kept


def in_logs_dir(text: str, logs_dir: Path) -> str:
    """``text`` with the logs directory's path left out of the files it names: a dataset holds no path of the
    machine that made it (its report and shards travel with it to other machines and to the Hub)."""
    for root in {str(logs_dir), str(logs_dir.resolve())}:
        text = text.replace(root + os.sep, "")
    return text


def portable(report: dict, logs_dir: Path) -> dict:
    """The report as the dataset keeps it: its failures and warnings name logs without the logs directory's path."""
    return report | {
        "failed": [f | {"error": in_logs_dir(f["error"], logs_dir)} for f in report["failed"]],
        "truncated": [t | {"warning": in_logs_dir(t["warning"], logs_dir)} for t in report["truncated"]],
    }


def _report(config, logs_dir, out, good, failed, removed, frames_done, seconds) -> dict:
    pixels = np.sum([r["counts"]["label_pixels"] for r in good], axis=0) if good else np.zeros(3, np.int64)
    measured = [r for r in good if r["counts"]["extra"].get("ground_truth", True)]  # robot logs have no ground truth
    pixels_measured = np.sum([r["counts"]["label_pixels"] for r in measured], axis=0) if measured else np.zeros(3, np.int64)
    truly = np.sum([r["counts"]["label_gt_navigable_pixels"] for r in measured], axis=0) if measured else np.zeros(3, np.int64)
    total = max(1, int(pixels.sum()))
    frames = sum(r["counts"]["rows"] for r in good)
    return {
        "stage": "label",
        "logs_dir": Path(os.path.relpath(logs_dir.resolve(), out.resolve())).as_posix(),  # relative to the dataset
        "config": config.to_dict(),
        "logs": len(good) + len(failed),
        "shards": len(good),
        "shards_written": sum(1 for r in good if not r["skipped"]),
        "shards_skipped": sum(1 for r in good if r["skipped"]),
        "stale_shards_removed": removed,
        "failed": failed,
        "truncated": [{"log": r["log"], "warning": r["truncated"]} for r in good if r["truncated"]],
        "frames": frames,
        "frames_with_labels": sum(r["counts"]["labelled_frames"] for r in good),
        "walks": sum(len(r["counts"]["walks"]) for r in good),
        "map_seeds": sorted({m for r in good for m in r["counts"]["map_seeds"]}),
        "label_pixels": {"unknown": int(pixels[0]), "navigable": int(pixels[1]), "non_navigable": int(pixels[2])},
        "fraction_unknown": round(int(pixels[0]) / total, 6),
        "fraction_navigable": round(int(pixels[1]) / total, 6),
        "fraction_non_navigable": round(int(pixels[2]) / total, 6),
        **label_quality(pixels_measured.tolist(), truly.tolist()),
        "frames_labelled_now": frames_done,
        "seconds": round(seconds, 3),
        "frames_per_s": round(frames_done / seconds, 1) if seconds > 0 else 0.0,
    }
