"""The RL baseline: registered Gymnasium environments, their reward and inputs, and a tiny PPO run end to end."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
import warnings

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium", reason="the rl extra is not installed: pip install '.[rl]'")
pytest.importorskip("stable_baselines3", reason="the rl extra is not installed: pip install '.[rl]'")

import l2m  # noqa: E402,F401  registers the environments
from gymnasium.utils.env_checker import check_env  # noqa: E402
from l2m.pipeline.evaluate import EvalConfig, EvaluateError, evaluate  # noqa: E402
from l2m.pipeline.evaluation.episode import build_rl_agent  # noqa: E402
from l2m.pipeline.nav.agents import AgentConfig  # noqa: E402
from l2m.pipeline.nav.mapping import GlobalMap, MapConfig  # noqa: E402
from l2m.pipeline.stage import RecipeMismatch  # noqa: E402
from l2m.pipeline.rl import RLError, require_rl  # noqa: E402
from l2m.pipeline.rl import envs as rl_envs  # noqa: E402
from l2m.pipeline.rl.config import InputConfig, RLEnvConfig, RLTrainConfig  # noqa: E402
from l2m.pipeline.rl.envs import L2MEnv  # noqa: E402
from l2m.pipeline.rl.policy_input import egocentric_crop  # noqa: E402
from l2m.pipeline.train_rl import CURVE_TAG, train_rl, training_curve, write_curve_plot  # noqa: E402
from l2m.sim.env import Env  # noqa: E402
from l2m.sim.rooms import build_room  # noqa: E402
from l2m.sim.types import FORWARD, LEFT, StepInfo  # noqa: E402

TINY = dict(resolution="32x24", inputs=InputConfig(image="32x24", crop_pixels=16))


@pytest.mark.parametrize("env_id", ["l2m/Explore-v0", "l2m/Navigate-v0"])
def test_registered_env_passes_check_env(env_id):
    env = gym.make(env_id, maps="1,2", render_mode="rgb_array", **TINY)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a checker warning is a failure here
        check_env(env.unwrapped)
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"rgb", "depth", "map_small", "map_large"} | ({"goal"} if "Navigate" in env_id else set())
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape == (24, 32 + 2 * 24, 3)


def test_import_without_gymnasium_registers_nothing():
    code = "import sys; sys.modules['gymnasium'] = None; import l2m; print('ok')"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "ok"


def test_missing_extra_names_the_install_command(monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "stable_baselines3" else real(name, *a))
    with pytest.raises(RLError, match=r"stable_baselines3: pip install '\.\[rl\]'"):
        require_rl()


def rollout(env, seed: int, actions: list[int]):
    obs, _ = env.reset(seed=seed)
    frames, rewards = [obs], []
    for a in actions:
        obs, reward, terminated, truncated, _ = env.step(a)
        frames.append(obs)
        rewards.append(reward)
        if terminated or truncated:
            break
    return frames, rewards


def same(a: list[dict], b: list[dict]) -> bool:
    return len(a) == len(b) and all(x.keys() == y.keys() and all(np.array_equal(x[k], y[k]) for k in x) for x, y in zip(a, b))


def test_same_seed_same_episode():
    actions = [FORWARD] * 10 + [LEFT] * 3 + [FORWARD] * 10
    make = lambda: L2MEnv(RLEnvConfig(task="navigation", maps="0-9", **TINY))  # noqa: E731
    a, ra = rollout(make(), 7, actions)
    b, rb = rollout(make(), 7, actions)
    c, _ = rollout(make(), 8, actions)
    assert same(a, b) and ra == rb
    assert not same(a, c)


class RecordingEnv(Env):
    """The sim, keeping what each step handed out (to recompute the reward without the gym env)."""

    def reset(self, **kw):
        obs, info = super().reset(**kw)
        self.record = [(obs, None)]
        return obs, info

    def step(self, action):
        obs, feedback, info = super().step(action)
        self.record.append((obs, feedback))
        return obs, feedback, info


def test_reward_is_new_area_minus_damage_penalty(monkeypatch):
    """A scripted walk into lava: every reward is area_reward x the explored area's increase on a map built
    from the sensor data, minus damage_penalty x the damage; the episode terminates at 100 damage."""
    room = build_room(10, 5, start=(1.0, 2.5, 0.0), lava=[(4.0, 0.0, 10.0, 5.0)])
    monkeypatch.setattr(rl_envs, "generate_map", lambda seed: room)
    monkeypatch.setattr(rl_envs, "Env", RecordingEnv)
    config = RLEnvConfig(maps="5", random_start=False, monsters=False, **TINY)
    env = L2MEnv(config)
    _, rewards = rollout(env, 0, [LEFT, LEFT, FORWARD] + [FORWARD] * 40)
    sim = env._sim
    scored = GlobalMap(MapConfig(), sim.record[0][0].odometry[:2])
    scored.integrate(sim.record[0][0].depth, sim.record[0][0].odometry, sim.camera)
    expected, damage = [], 0.0
    for obs, feedback in sim.record[1:]:
        before = scored.explored_area()
        scored.integrate(obs.depth, obs.odometry, sim.camera)
        expected.append(config.area_reward * (scored.explored_area() - before) - config.damage_penalty * feedback.damage)
        damage += feedback.damage
    assert rewards == pytest.approx(expected, abs=1e-9)
    assert damage >= config.max_damage and len(rewards) < 43  # terminated by death in the lava
    assert min(rewards) < 0 < max(rewards)


class TamperedEnv(Env):
    """The sim with every ground-truth-only output falsified: the StepInfo (true pose, per-pixel navigability,
    monster list, damage source). The renderer, the physics and the sensors are untouched: they are the
    world the camera sees, not a channel to the agent."""

    def _observe(self, damage_source):
        obs, info = super()._observe(damage_source)
        x, y, th = info.true_pose
        fake = StepInfo(info.step, (x + 3.0, y - 2.0, th + 1.0), ~info.navigability, info.monsters + 50.0, "lava")
        return obs, fake


@pytest.mark.parametrize("task", ["exploration", "navigation"])
def test_observations_carry_no_ground_truth(monkeypatch, task):
    actions = [FORWARD] * 8 + [LEFT] * 4 + [FORWARD] * 8
    make = lambda: L2MEnv(RLEnvConfig(task=task, maps="3", **TINY))  # noqa: E731
    honest, honest_rewards = rollout(make(), 11, actions)
    monkeypatch.setattr(rl_envs, "Env", TamperedEnv)
    tampered, tampered_rewards = rollout(make(), 11, actions)
    assert same(honest, tampered)
    if task == "exploration":  # navigation's success test reads the true pose, by design (it is the scorer's)
        assert honest_rewards == tampered_rewards


def test_egocentric_crop_is_heading_up():
    """A mark 2 m ahead lands 8 px above the centre, one 2 m to the left 8 px left of it, whatever the heading."""
    cell, n, centre = 0.125, 128, 15.5
    for heading in (0.0, 1.0, -2.5):
        pose = (8.0, 8.0, heading)
        for fwd, left, expected in ((2.0, 0.0, (centre - 8, centre)), (0.0, 2.0, (centre, centre - 8))):
            window = np.zeros((n, n, 1), np.uint8)
            x = pose[0] + fwd * math.cos(heading) - left * math.sin(heading)
            y = pose[1] + fwd * math.sin(heading) + left * math.cos(heading)
            window[int(y / cell) - 1 : int(y / cell) + 2, int(x / cell) - 1 : int(x / cell) + 2] = 255
            crop = egocentric_crop(window, (0.0, 0.0), cell, pose, 8.0, 32)[..., 0].astype(float)
            rows, cols = np.mgrid[:32, :32]
            seen = ((crop * rows).sum() / crop.sum(), (crop * cols).sum() / crop.sum())
            assert seen == pytest.approx(expected, abs=1.0)


def test_ppo_trains_saves_resumes_and_is_evaluated(tmp_path):
    config = RLTrainConfig(maps="1", **TINY, steps=64, n_envs=1, n_workers=0, n_steps=32, batch_size=32, n_epochs=1, checkpoint_every=32)
    out = tmp_path / "rl"
    first = train_rl(config, out, quiet=True)
    assert first["samples"] == 64 and (out / "ppo.zip").is_file()
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["ppo_32_steps.zip", "ppo_64_steps.zip"]
    with pytest.raises(RLError, match="--resume"):
        train_rl(config, out, quiet=True)
    with pytest.raises(RecipeMismatch, match="recorded with seed 0, this run has 1"):
        train_rl(dataclasses.replace(config, steps=128, seed=1), out, resume=True, quiet=True)
    second = train_rl(dataclasses.replace(config, steps=128, keep_checkpoints=3), out, resume=True, quiet=True)
    assert second["samples"] == 128 and second["resumed_from"] == 64 and second["samples_this_run"] == 64
    # keep_checkpoints may change on resume; the oldest beyond it go, the newest (the resume point) stays
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["ppo_128_steps.zip", "ppo_64_steps.zip", "ppo_96_steps.zip"]
    recorded = json.loads((out / "train_rl.json").read_text())
    assert recorded["samples"] == 128 and recorded["curve"] == training_curve(out / "tb")
    runs = list((out / "tb").iterdir())
    assert len(runs) == 1 and any(p.name.startswith("events.out.tfevents") for p in runs[0].iterdir())

    eval_config = EvalConfig(
        maps="1000", tasks=("exploration",), runs=1, exploration_steps=20, exploration_agents=("random",),
        resolution="32x24", replays=False,
    )
    report = evaluate(eval_config, None, tmp_path / "eval", quiet=True, rl_models=(out / "ppo.zip",))
    row = report["exploration"]["all"]["ppo"]
    assert row["runs"] == 1 and row["area_mean"] > 0
    assert report["samples"] == {"ppo": {"learned": "PPO policy", "samples": 128, "unit": "env steps"}}
    assert "| ppo | PPO policy | 128 env steps |" in (tmp_path / "eval" / "report.md").read_text()
    again = evaluate(eval_config, None, tmp_path / "eval-again", quiet=True, rl_models=(out / "ppo.zip",))
    assert again["exploration"] == report["exploration"]  # seeded action sampling: the same episodes
    with pytest.raises(EvaluateError, match="ppo needs its model"):
        evaluate(dataclasses.replace(eval_config, exploration_agents=("ppo",)), None, tmp_path / "eval2", quiet=True)
    with pytest.raises(EvaluateError, match="two ppo models"):
        evaluate(eval_config, None, tmp_path / "eval3", quiet=True, rl_models=(out / "ppo.zip", out / "ppo.zip"))


def test_the_trail_follows_the_map_when_it_grows_past_its_first_96_m():
    # An exploration episode that went 48 m from its start grew the map and crashed the crop (the trail kept
    # the first grid's shape): train-rl died 90k steps into an hour's run.
    from l2m.pipeline.rl.policy_input import PolicyInput
    from l2m.sim.camera import PinholeCamera
    from l2m.sim.types import Observation

    camera = PinholeCamera(32, 24, 60.0, 0.5)
    inputs = PolicyInput(InputConfig(image="32x24", crop_pixels=16), camera, (0.0, 0.0, 0.0))
    first = inputs.map.grid.shape
    rgb, depth = np.zeros((24, 32, 3), np.uint8), np.full((24, 32), 5.0, np.float32)
    for x in np.arange(0.0, 60.0, 0.25):
        x_obs = inputs.observe(Observation(rgb=rgb, depth=depth, odometry=(float(x), 0.0, 0.0)))
    assert inputs.map.grid.shape[1] > first[1]  # it grew
    start = inputs.map.grid.to_cell(np.array([0.0, 0.0]))
    assert inputs.map.visited[start[0], start[1]]  # the trail from before the growth is where it was
    behind = x_obs["map_small"][..., 2]  # heading up: the trail runs from the centre to the bottom edge
    assert behind[-1].max() > 0 and behind[0].max() == 0


def test_training_curve_continues_across_a_resumed_runs_logs(tmp_path):
    from torch.utils.tensorboard import SummaryWriter

    for run, points in (("PPO_1", [(256, 1.0), (512, 2.5)]), ("PPO_2", [(512, 3.0), (768, 4.0)])):
        writer = SummaryWriter(str(tmp_path / "tb" / run))
        for step, value in points:
            writer.add_scalar(CURVE_TAG, value, step)
            writer.add_scalar("train/loss", -value, step)  # other tags are not the curve
        writer.close()
    curve = training_curve(tmp_path / "tb")
    assert curve == {"samples": [256, 512, 768], "mean_episode_return": [1.0, 3.0, 4.0]}
    assert training_curve(tmp_path / "no-such-dir") == {"samples": [], "mean_episode_return": []}
    write_curve_plot(curve, "exploration", tmp_path / "curve.png")
    assert (tmp_path / "curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _vec_run(venv, steps: int) -> list:
    """Every transition of ``steps`` vector steps of fixed actions from reset (seed 5): obs, rewards, dones, infos."""
    venv.seed(5)
    record = [venv.reset()]
    rng = np.random.default_rng(0)
    for _ in range(steps):
        record.append(venv.step(rng.integers(2, size=venv.num_envs)))
    venv.close()
    return record


def _equal(a, b) -> bool:
    """Nested observations, tuples, lists and info dicts equal down to the array bytes."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b)
    return type(a) is type(b) and a == b


def test_worker_vec_env_steps_like_sb3s_dummy_vec_env():
    """3 environments in 2 worker processes (2 + 1) give SB3's in-process transitions: seeds by environment,
    auto-reset with terminal_observation and TimeLimit.truncated (CartPole ends episodes within the run)."""
    from functools import partial

    from l2m.pipeline.rl.vec_env import WorkerVecEnv
    from stable_baselines3.common.vec_env import DummyVecEnv

    fns = [partial(gym.make, "CartPole-v1")] * 3
    workers = WorkerVecEnv(fns, n_workers=2)
    assert [list(part) for part in workers.slices] == [[0, 1], [2]]
    assert workers.get_attr("spec", indices=[2, 0])[0].id == "CartPole-v1"
    with pytest.raises(AttributeError):  # an error in a worker is raised here, and the worker goes on
        workers.env_method("no_such_method", indices=[1])
    workers.reset()
    with pytest.raises(AssertionError, match="invalid"):  # CartPole refuses action 5 in the second worker
        workers.step(np.array([0, 1, 5]))
    ours, theirs = _vec_run(workers, 60), _vec_run(DummyVecEnv(fns), 60)
    assert sum(int(done.sum()) for _, _, done, _ in ours[1:]) >= 3  # episodes ended and were reset
    assert _equal(ours, theirs)


def test_ppo_run_does_not_depend_on_the_worker_count(tmp_path):
    import torch
    from stable_baselines3 import PPO

    config = RLTrainConfig(maps="1,2", **TINY, steps=96, n_envs=3, n_steps=16, batch_size=24, n_epochs=1, checkpoint_every=1000)
    weights = {}
    for workers in (0, 2):
        train_rl(dataclasses.replace(config, n_workers=workers), tmp_path / str(workers), quiet=True)
        weights[workers] = PPO.load(tmp_path / str(workers) / "ppo.zip", device="cpu").policy.state_dict()
    assert all(torch.equal(weights[0][k], weights[2][k]) for k in weights[0])
    resumed = train_rl(dataclasses.replace(config, steps=144, n_workers=1), tmp_path / "2", resume=True, quiet=True)
    assert resumed["samples"] == 144  # n_workers is no part of the recipe a resume checks
    assert resumed["resumed_from"] == 96  # from ppo.zip: the run wrote no checkpoint


def test_navigation_policy_on_two_env_processes_drives_ppo_nav(tmp_path):
    config = RLTrainConfig(task="navigation", maps="1,2", **TINY, steps=64, n_envs=2, n_steps=16, batch_size=32, n_epochs=1, checkpoint_every=32)
    trained = train_rl(config, tmp_path / "rl", quiet=True)
    assert trained["samples"] == 64
    eval_config = EvalConfig(
        maps="1000", tasks=("navigation",), runs=1, navigation_steps=20, navigation_agents=("nav",), resolution="32x24", replays=False
    )
    report = evaluate(eval_config, None, tmp_path / "eval", quiet=True, rl_models=(tmp_path / "rl" / "ppo.zip",))
    assert report["navigation"]["all"]["ppo-nav"]["trials"] == 1
    assert report["samples"]["ppo-nav"]["samples"] == 64
    with pytest.raises(RLError, match="navigation model cannot drive agent ppo"):
        build_rl_agent("ppo", str(tmp_path / "rl" / "ppo.zip"), AgentConfig())
    with pytest.raises(EvaluateError, match="not a readable PPO model"):
        evaluate(eval_config, None, tmp_path / "eval2", quiet=True, rl_models=("README.md",))
