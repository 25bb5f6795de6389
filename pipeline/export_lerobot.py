"""``export-lerobot``: walk logs -> one dataset in LeRobot's layout (:mod:`l2m.datasets.lerobot`).

    report = export_lerobot(LeRobotExportConfig(), ["runs/logs/m0000-w0000-0019.mcap"], "runs/lerobot")

The walks become episodes in the order of the logs given, each log's walks in
file order (a walk without an action, stuck at its start, is left out). The recipe (every log's name and sha256, the options) is written to
``meta/l2m_recipe.json`` after everything else, so a re-run with the same
recipe skips the export, one with another is refused (``--overwrite`` exports
again), and a killed run's folder, which has no recipe yet, is written anew.
Every log is read once to check it before anything is written.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from l2m.datasets import lerobot
from l2m.datasets.files import write_json_atomic
from l2m.datasets.manifest import sha256_file
from l2m.datasets.walk_log import read_walks
from l2m.errors import L2MError

from .stage import execution, is_done, locks_output, recipe_of

RECIPE_PATH = "meta/l2m_recipe.json"
OURS = {"data", "meta", "README.md", ".lock"}  # what an export (finished or killed) leaves in its folder


class ExportError(L2MError):
    """The walk logs cannot be exported as asked; one line naming the file."""


@dataclass(frozen=True)
class LeRobotExportConfig:
    """How walk logs become a LeRobot dataset."""

    task: str = "random walk in a 2D world with lava and monsters, from RGB-D"  # the one task of every episode (meta/tasks.jsonl)
    overwrite: bool = execution(False)  # export again into a folder written with another recipe


def _stored_recipe(out: Path) -> Any:
    path = out / RECIPE_PATH
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


@locks_output("out_dir")
def export_lerobot(config: LeRobotExportConfig, logs: list[str | Path], out_dir: str | Path) -> dict[str, Any]:
    """Export the walks of ``logs`` as the LeRobot dataset ``out_dir``; returns the report."""
    out = Path(out_dir)
    paths = [Path(p) for p in logs]
    if not paths:
        raise ExportError("export-lerobot: no walk log given")
    for path in paths:
        if not path.is_file():
            raise ExportError(f"{path}: no such walk log")
    recipe = {"stage": "export-lerobot", "logs": [[p.name, sha256_file(p)] for p in paths], "export": recipe_of(config)}
    report = {"stage": "export-lerobot", "out_dir": str(out), "codebase_version": lerobot.CODEBASE_VERSION}
    stored = _stored_recipe(out)
    if stored is not None and is_done(out, stored, recipe, overwrite=config.overwrite):
        info = json.loads((out / lerobot.INFO_PATH).read_text())
        return report | {"skipped": True, "episodes": info["total_episodes"], "frames": info["total_frames"]}
    foreign = sorted(p.name for p in out.iterdir() if p.name not in OURS) if out.is_dir() else []
    if foreign and not config.overwrite:
        raise ExportError(f"{out}: holds {', '.join(foreign[:3])}, not written by export-lerobot; use --overwrite or another --out")
    sizes, acted = set(), 0
    for path in paths:  # bad input fails here, before anything is written
        for walk in read_walks(path):
            sizes.add((walk.camera.width, walk.camera.height))
            acted += any(f.action is not None for f in walk.frames)
    if sizes and not acted:
        raise ExportError(f"{', '.join(p.name for p in paths)}: no walk has an action (a robot's log has none): no episode to export")
    if len(sizes) != 1:
        raise ExportError(f"{', '.join(p.name for p in paths)}: {len(sizes) or 'no'} image sizes ({sorted(sizes)}); one dataset holds one camera")
    (width, height), episodes, frames, empty = sizes.pop(), [], 0, 0
    (out / RECIPE_PATH).unlink(missing_ok=True)
    for path in paths:
        for walk in read_walks(path):
            if all(f.action is None for f in walk.frames):  # a walk stuck at its start: one frame, no action
                empty += 1
                continue
            episode = lerobot.write_episode(out, walk, len(episodes), frames)
            episodes.append(episode)
            frames += episode.length
    wanted = {lerobot.DATA_PATH.format(episode_chunk=e.index // lerobot.CHUNK_SIZE, episode_index=e.index) for e in episodes}
    for stale in (out / "data").glob("chunk-*/*.parquet"):  # episodes of an earlier, larger export
        if stale.relative_to(out).as_posix() not in wanted:
            stale.unlink()
    lerobot.write_meta(out, episodes, config.task, width, height)
    write_json_atomic(out / RECIPE_PATH, recipe)
    return report | {"skipped": False, "episodes": len(episodes), "frames": frames, "walks_without_action": empty}
