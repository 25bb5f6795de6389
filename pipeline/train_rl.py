"""train-rl: PPO (stable-baselines3) on ``l2m/Explore-v0`` or ``l2m/Navigate-v0`` (paper §4.1, Chen et al. 2019).

    report = train_rl(RLTrainConfig(env=RLEnvConfig(task="exploration"), steps=200_000), "runs/rl")

``n_envs`` environments step in ``n_workers`` processes, several to a process
(:class:`~l2m.pipeline.rl.vec_env.WorkerVecEnv`; 0 workers steps them in this
process); the policy takes one batch of ``n_envs`` observations per vector step
and it and its updates run here on one torch thread (two threads on two shared
cores oversubscribe). The run directory holds:

- ``rl_config.json``: the recipe; ``--resume`` refuses a different one (``steps`` may grow, ``n_workers`` and ``keep_checkpoints`` change);
- ``checkpoints/ppo_<N>_steps.zip``: every ``checkpoint_every`` env steps, written atomically; the newest
  ``keep_checkpoints`` stay (a 2M-step run would otherwise keep 200 files of 5.8 MB);
- ``tb/PPO_1/``: SB3's TensorBoard logs (``rollout/ep_rew_mean`` is the training curve);
- ``ppo.zip``: the final policy, the file ``evaluate --rl-model`` takes;
- ``train_rl.json``: samples (env steps), wall time, env steps/s, the mean return of the last episodes,
  and the training curve (``rollout/ep_rew_mean`` against env steps, read back from the TensorBoard logs);
- ``curve.png``: that curve, once an episode has finished.

``resume`` continues from the newest checkpoint (or ``ppo.zip``, when the last
run got further) with its step count, optimiser state and TensorBoard run; the environments restart their episodes (their state
is not in a checkpoint), so a resumed run is not bit-identical to an
uninterrupted one.
"""

from __future__ import annotations

import json
import re
import time
from functools import partial
from pathlib import Path
from typing import Any

from l2m.datasets.files import atomic_path, write_json_atomic

from .executor import describe
from .rl import RLError, require_rl
from .rl.config import RLEnvConfig, RLTrainConfig
from .stage import RecipeMismatch, locks_output, mismatch_message, recipe_of

CONFIG, REPORT, FINAL, CHECKPOINTS, CURVE, TENSORBOARD = "rl_config.json", "train_rl.json", "ppo.zip", "checkpoints", "curve.png", "tb"
CURVE_TAG = "rollout/ep_rew_mean"  # SB3's mean return of the last RETURN_WINDOW episodes, logged every rollout
CHECKPOINT_NAME = re.compile(r"^ppo_(\d+)_steps\.zip$")
RETURN_WINDOW = 100  # episodes in the reported mean return (SB3's ep_info_buffer)
FREE_ON_RESUME = {"steps": None, "n_workers": None, "keep_checkpoints": None}  # recipe fields a resume may change


def _make_env(config: RLEnvConfig):
    """One environment (in a worker process: numpy and OpenCV only, one thread each)."""
    import cv2

    from .rl.envs import L2MEnv

    cv2.setNumThreads(1)  # the workers already fill the cores
    return L2MEnv(config)


def _checkpoints(out: Path) -> list[tuple[int, Path]]:
    found = [(int(m.group(1)), p) for p in (out / CHECKPOINTS).glob("ppo_*_steps.zip") if (m := CHECKPOINT_NAME.match(p.name))]
    return sorted(found)


def _resume_point(out: Path) -> tuple[int, Path] | None:
    """The newest of the checkpoints and the last run's ``ppo.zip`` (which also holds the optimiser), by env steps.

    A run ends on a whole rollout, past its last checkpoint: resuming from ``ppo.zip`` loses none of it."""
    from .rl.agent import model_samples

    found = _checkpoints(out) + ([(model_samples(out / FINAL), out / FINAL)] if (out / FINAL).is_file() else [])
    return max(found, default=None)


def _check_recipe(config: RLTrainConfig, out: Path, resume: bool) -> None:
    """A fresh run needs an empty OUT; a resumed one the recorded recipe (``steps`` aside)."""
    path = out / CONFIG
    if not resume:
        if path.exists() or _checkpoints(out):
            raise RLError(f"{out} already holds a PPO run: pass --resume to continue it, or a new --out")
        return
    if not path.exists():
        raise RLError(f"{path}: no run to resume (start without --resume)")
    recorded = json.loads(path.read_text())
    message = mismatch_message(path, recorded | FREE_ON_RESUME, recipe_of(config) | FREE_ON_RESUME)
    if message is not None:
        raise RecipeMismatch(message.replace("use --overwrite or another --out", "resume with the recorded options or use another --out"))


@locks_output("out")
def train_rl(config: RLTrainConfig, out: str | Path, *, resume: bool = False, quiet: bool = False) -> dict[str, Any]:
    """Train (or resume) PPO to ``config.steps`` env steps; write the run directory; return train_rl.json's dict."""
    require_rl()
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

    from .progress import stage_progress
    from .rl.features import L2MFeatures
    from .rl.vec_env import WorkerVecEnv

    out = Path(out)
    _check_recipe(config, out, resume)
    torch.set_num_threads(1)
    env_fns = [partial(_make_env, config.env_config) for _ in range(config.n_envs)]
    workers = min(config.n_workers, config.n_envs)
    venv = VecMonitor(WorkerVecEnv(env_fns, workers) if workers else DummyVecEnv(env_fns))

    class AtomicCheckpoint(CheckpointCallback):
        """SB3's checkpoint schedule and names, written under a temporary name and renamed (crash-safe);
        then the oldest beyond ``keep_checkpoints`` are deleted (the new one is complete before any goes)."""

        def _on_step(self) -> bool:
            if self.n_calls % self.save_freq == 0:
                with atomic_path(self._checkpoint_path(extension="zip")) as tmp:
                    self.model.save(tmp)
                if config.keep_checkpoints:
                    for _, old in _checkpoints(out)[: -config.keep_checkpoints]:
                        old.unlink(missing_ok=True)
            return True

    class Progress(BaseCallback):
        """The stage's progress bar, advanced every env step (all environments together)."""

        def __init__(self, bar) -> None:
            super().__init__()
            self.bar = bar
            self.task = bar.add_task("train-rl", total=config.steps, completed=0, rate="")

        def _on_step(self) -> bool:
            self.bar.update(self.task, completed=self.num_timesteps, rate=f"{len(self.model.ep_info_buffer)} episodes")
            return True

    try:
        found = _resume_point(out) if resume else None
        if found:
            start_steps, path = found
            try:
                model = PPO.load(path, env=venv, device="cpu")
            except Exception as exc:  # noqa: BLE001 - zipfile, torch and SB3 raise many types for a damaged file
                raise RLError(f"{path}: not a readable PPO checkpoint ({describe(exc)}); delete it to resume from the one before") from None
        else:
            start_steps = 0
            model = PPO(
                "MultiInputPolicy", venv, n_steps=config.n_steps, batch_size=config.batch_size, n_epochs=config.n_epochs,
                learning_rate=config.learning_rate, gamma=config.gamma, gae_lambda=config.gae_lambda,
                clip_range=config.clip_range, ent_coef=config.ent_coef, vf_coef=config.vf_coef,
                policy_kwargs={"features_extractor_class": L2MFeatures}, tensorboard_log=str(out / TENSORBOARD),
                seed=config.seed, device="cpu", verbose=0,
            )
        model.l2m_env = config.to_json()  # saved with the model: the agent rebuilds the same inputs
        write_json_atomic(out / CONFIG, recipe_of(config))  # once the run can start: a refused resume leaves it as it was
        checkpoint = AtomicCheckpoint(max(config.checkpoint_every // config.n_envs, 1), str(out / CHECKPOINTS), name_prefix="ppo")
        remaining = max(config.steps - model.num_timesteps, 0)
        t0 = time.perf_counter()
        with stage_progress(quiet=quiet) as bar:
            callbacks = CallbackList([checkpoint, Progress(bar)])
            model.learn(remaining, callback=callbacks, tb_log_name="PPO", reset_num_timesteps=not found)
        wall = time.perf_counter() - t0
        with atomic_path(out / FINAL) as tmp:
            model.save(tmp)
        returns = [float(info["r"]) for info in model.ep_info_buffer]
        lengths = [int(info["l"]) for info in model.ep_info_buffer]
    finally:
        venv.close()
    done = model.num_timesteps - start_steps
    report = {
        "task": config.task,
        "samples": int(model.num_timesteps),
        "samples_this_run": int(done),
        "resumed_from": start_steps if found else None,
        "wall_s": round(wall, 1),
        "env_steps_per_s": round(done / wall, 1) if wall > 0 else None,
        "episodes_in_mean": len(returns),
        "mean_episode_return": round(sum(returns) / len(returns), 4) if returns else None,
        "mean_episode_length": round(sum(lengths) / len(lengths), 1) if lengths else None,
        "model": str(out / FINAL),
        "config": recipe_of(config),
    }
    if report["env_steps_per_s"]:
        report["hours_per_2M_samples"] = round(2_000_000 / report["env_steps_per_s"] / 3600, 1)
    report["curve"] = training_curve(out / TENSORBOARD)
    if report["curve"]["samples"]:
        write_curve_plot(report["curve"], config.task, out / CURVE)
    write_json_atomic(out / REPORT, report)
    return report


def training_curve(tb_dir: Path) -> dict[str, list]:
    """``rollout/ep_rew_mean`` against env steps from every TensorBoard run directory under ``tb_dir``.

    A resumed run adds an event file to the same run directory; TensorBoard drops what the killed run logged
    past the step the resume restarts from, so the curve continues. Across run directories a later value at
    a step wins.
    """
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tb_dir = Path(tb_dir)
    points: dict[int, float] = {}
    for run in sorted(p for p in tb_dir.iterdir() if p.is_dir()) if tb_dir.is_dir() else []:
        events = EventAccumulator(str(run), size_guidance={"scalars": 0})  # 0: keep every point
        events.Reload()
        if CURVE_TAG in events.Tags()["scalars"]:
            points.update({int(e.step): round(float(e.value), 4) for e in events.Scalars(CURVE_TAG)})
    steps = sorted(points)
    return {"samples": steps, "mean_episode_return": [points[s] for s in steps]}


def write_curve_plot(curve: dict[str, list], task: str, path: Path) -> None:
    """The training curve as a PNG: mean episode return (last episodes) against env steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .views.figures import save_figure

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(curve["samples"], curve["mean_episode_return"])
    ax.set(xlabel="env steps (samples)", ylabel=f"mean return, last {RETURN_WINDOW} episodes", title=f"PPO, {task}")
    save_figure(fig, path)
