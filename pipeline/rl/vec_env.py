"""The training vector env: ``n_envs`` environments stepped in ``n_workers`` processes, several per process.

    venv = WorkerVecEnv([make_env] * 8, n_workers=2)  # 2 processes, 4 environments each
    obs = venv.reset()                                # dict of (8, ...) arrays: one batch for the policy

SB3's ``SubprocVecEnv`` runs one process per environment, so on two cores eight
environments (the batch the policy's forward pass needs to pay for its overhead)
mean eight processes taking turns. Here each worker process owns a contiguous
slice of the environments and steps them in turn on one command; the policy
sees one stacked batch per vector step. The semantics are SB3's: an environment
that ends is reset at once, its last observation in ``info["terminal_observation"]``,
``info["TimeLimit.truncated"]`` set for a truncation, and environment ``i`` is
seeded ``seed + i`` whatever worker holds it, so a run's transitions do not
depend on ``n_workers``.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.env_util import is_wrapped
from stable_baselines3.common.vec_env.base_vec_env import CloudpickleWrapper, VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn


def _step(env: gym.Env, action: Any) -> tuple[Any, float, bool, dict, dict]:
    """One SB3 vector step of one environment: reset on the end of an episode."""
    observation, reward, terminated, truncated, info = env.step(action)
    done = terminated or truncated
    info["TimeLimit.truncated"] = truncated and not terminated
    reset_info: dict = {}
    if done:
        info["terminal_observation"] = observation
        observation, reset_info = env.reset()
    return observation, float(reward), done, info, reset_info


def _answer(envs: list[gym.Env], cmd: str, data: Any) -> Any:
    """A worker's answer to one command (one list entry per environment addressed)."""
    if cmd == "step":
        return [_step(env, action) for env, action in zip(envs, data, strict=True)]
    if cmd == "reset":
        return [env.reset(seed=seed, **({"options": options} if options else {})) for env, (seed, options) in zip(envs, data, strict=True)]
    if cmd == "spaces":
        return envs[0].observation_space, envs[0].action_space
    if cmd == "render":
        return [env.render() for env in envs]
    local, *rest = data
    if cmd == "get_attr":
        return [envs[i].get_wrapper_attr(rest[0]) for i in local]
    if cmd == "set_attr":
        return [setattr(envs[i], rest[0], rest[1]) for i in local]
    if cmd == "env_method":
        name, args, kwargs = rest
        return [envs[i].get_wrapper_attr(name)(*args, **kwargs) for i in local]
    if cmd == "is_wrapped":
        return [is_wrapped(envs[i], rest[0]) for i in local]
    raise ValueError(f"unknown command {cmd!r}")


def _worker(remote, parent_remote, env_fns: CloudpickleWrapper) -> None:
    """A worker process: builds its environments, then answers commands on ``remote`` until ``close``.

    An exception is sent back (and raised in the trainer) instead of killing the worker silently."""
    parent_remote.close()
    envs = [fn() for fn in env_fns.var]
    try:
        while True:
            cmd, data = remote.recv()
            if cmd == "close":
                break
            try:
                remote.send((True, _answer(envs, cmd, data)))
            except Exception as exc:  # noqa: BLE001 - any environment error belongs to the trainer
                remote.send((False, exc))
    except (EOFError, KeyboardInterrupt):
        pass  # the trainer went away (or Ctrl-C reached the whole group): nothing left to answer
    finally:
        for env in envs:
            env.close()
        remote.close()


def _receive(remotes: Sequence[Any]) -> list[Any]:
    """Each remote's answer, in order; every answer is read before a worker's exception is raised, so that
    no answer is left in a pipe to be mistaken for the next command's."""
    answers = [remote.recv() for remote in remotes]
    for ok, value in answers:
        if not ok:
            raise value
    return [value for _, value in answers]


def _stack(observations: Sequence[Any]) -> VecEnvObs:
    """One batch (environments first) of Dict or array observations."""
    if isinstance(observations[0], dict):
        return {key: np.stack([o[key] for o in observations]) for key in observations[0]}
    return np.stack(observations)


class WorkerVecEnv(VecEnv):
    """A VecEnv over ``len(env_fns)`` environments in ``n_workers`` processes (contiguous slices, sizes within one)."""

    def __init__(self, env_fns: list[Callable[[], gym.Env]], n_workers: int, start_method: str = "forkserver") -> None:
        n_envs = len(env_fns)
        if not 1 <= n_workers <= n_envs:
            raise ValueError(f"n_workers must be in 1..{n_envs} (the environments), got {n_workers}")
        bounds = np.linspace(0, n_envs, n_workers + 1).round().astype(int)
        self.slices = [range(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]
        ctx = mp.get_context(start_method if start_method in mp.get_all_start_methods() else "spawn")
        self.remotes, self.processes = [], []
        for part in self.slices:
            remote, work_remote = ctx.Pipe()
            fns = CloudpickleWrapper([env_fns[i] for i in part])
            process = ctx.Process(target=_worker, args=(work_remote, remote, fns), daemon=True)  # daemon: dies with the trainer
            process.start()
            work_remote.close()
            self.remotes.append(remote)
            self.processes.append(process)
        self.waiting = self.closed = False
        self.remotes[0].send(("spaces", None))
        [spaces] = _receive(self.remotes[:1])
        super().__init__(n_envs, *spaces)

    def _gather(self) -> list:
        """Every worker's answer, in environment order."""
        self.waiting = False
        return [item for answer in _receive(self.remotes) for item in answer]

    def step_async(self, actions: np.ndarray) -> None:
        for remote, part in zip(self.remotes, self.slices):
            remote.send(("step", [actions[i] for i in part]))
        self.waiting = True

    def step_wait(self) -> VecEnvStepReturn:
        results = self._gather()
        obs, rewards, dones, infos, self.reset_infos = zip(*results)
        return _stack(obs), np.array(rewards, np.float32), np.array(dones), list(infos)

    def reset(self) -> VecEnvObs:
        for remote, part in zip(self.remotes, self.slices):
            remote.send(("reset", [(self._seeds[i], self._options[i]) for i in part]))
        obs, self.reset_infos = zip(*self._gather())
        self._reset_seeds()  # seeds and options are used once (SB3's rule)
        self._reset_options()
        return _stack(obs)

    def close(self) -> None:
        if self.closed:
            return
        if self.waiting:
            for remote in self.remotes:
                remote.recv()
        for remote in self.remotes:
            remote.send(("close", None))
        for process in self.processes:
            process.join()
        for remote in self.remotes:
            remote.close()
        self.closed = True

    def get_images(self) -> Sequence[np.ndarray | None]:
        for remote in self.remotes:
            remote.send(("render", None))
        return self._gather()

    def _per_worker(self, indices: VecEnvIndices, cmd: str, *data: Any) -> list[Any]:
        """Send ``cmd`` with each worker's local indices among ``indices``; the answers in the order of ``indices``."""
        wanted = list(self._get_indices(indices))
        asked = []
        for remote, part in zip(self.remotes, self.slices):
            local = [i - part.start for i in wanted if i in part]
            if local:
                remote.send((cmd, (local, *data)))
                asked.append((remote, [part.start + i for i in local]))
        replies = _receive([remote for remote, _ in asked])
        answers = {i: value for (_, globals_), reply in zip(asked, replies) for i, value in zip(globals_, reply)}
        return [answers[i] for i in wanted]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return self._per_worker(indices, "get_attr", attr_name)

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        self._per_worker(indices, "set_attr", attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        return self._per_worker(indices, "env_method", method_name, method_args, method_kwargs)

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return self._per_worker(indices, "is_wrapped", wrapper_class)
