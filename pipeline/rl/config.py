"""The RL baseline's configs, apart from Gymnasium and torch so that the command line reads them without the extra.

- :class:`InputConfig`: the shape of the policy's inputs;
- :class:`RLEnvConfig`: one environment (task, maps, rewards, inputs);
- :class:`RLTrainConfig`: an environment's fields plus PPO's, the options of
  ``train-rl`` (so ``--task`` and ``--maps`` are the environment's own fields).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

from l2m.errors import ConfigError, invalid
from l2m.sim.camera import PinholeCamera
from l2m.sim.maps import MapSpecError, parse_map_spec
from l2m.sim.types import EnvConfig

from ..evaluation.protocol import EvalConfig
from ..stage import recipe_of

RL_TASKS = ("exploration", "navigation")
PROTOCOL = EvalConfig()  # the evaluation's protocol: step limits, death, success radius


@dataclass(frozen=True)
class InputConfig:
    """The shape of the policy's inputs (the map itself is the default ``MapConfig``, the planners' own)."""

    image: str = "48x36"  # rgb and depth are resized to this WxH [px] (the camera may render larger)
    max_depth: float = 10.0  # depth is clipped to this [m] (the scanline's trusted range)
    small_crop: float = 8.0  # side of the small-scale map crop [m]
    large_crop: float = 40.0  # side of the large-scale map crop [m]
    crop_pixels: int = 32  # side of both crops [px]
    trail_radius: float = 0.25  # a visited pose marks the cells within this radius [m] (the body's)

    def __post_init__(self) -> None:
        problems = []
        try:
            w, h = self.image_size
            if w < 8 or h < 8:
                problems.append(f"image must be at least 8x8, got {self.image}")
        except ValueError:
            problems.append(f"image must be WxH (e.g. 48x36), got {self.image!r}")
        if self.max_depth <= 0:
            problems.append(f"max_depth must be > 0, got {self.max_depth}")
        if not 0 < self.small_crop <= self.large_crop:
            problems.append(f"crops must satisfy 0 < small_crop <= large_crop, got {self.small_crop}, {self.large_crop}")
        if self.crop_pixels < 8:
            problems.append(f"crop_pixels must be >= 8, got {self.crop_pixels}")
        invalid("InputConfig", problems)

    @property
    def image_size(self) -> tuple[int, int]:
        w, h = (int(v) for v in self.image.lower().split("x"))
        return w, h


@dataclass(frozen=True)
class RLEnvConfig:
    """Everything that shapes an RL episode besides the seed (the options of ``gymnasium.make``)."""

    task: str = "exploration"  # exploration or navigation
    maps: str = "train"  # map spec the episodes draw from: train, test, A-B or A,B,C
    random_start: bool = True  # start anywhere free (True) or at the map's start (the protocol's)
    resolution: str = PROTOCOL.resolution  # camera image WxH; the policy sees inputs.image
    monsters: bool = True  # spawn the maps' monsters (the dynamic hazards)
    area_reward: float = 0.1  # reward per m² of newly explored area
    damage_penalty: float = 0.02  # penalty per point of damage (death at 100 costs 2, ~20 m² of exploring)
    progress_reward: float = 0.1  # navigation: reward per m of progress towards the goal estimate
    success_reward: float = 10.0  # navigation: reward for reaching the goal
    inputs: InputConfig = field(default_factory=InputConfig)

    def __post_init__(self) -> None:
        problems = []
        if self.task not in RL_TASKS:
            problems.append(f"task must be exploration or navigation, got {self.task!r}")
        try:
            parse_map_spec(self.maps)
        except MapSpecError as exc:
            problems.append(str(exc))
        try:
            self.sim
        except ConfigError as exc:
            problems.append(str(exc))
        for name in ("area_reward", "damage_penalty", "progress_reward", "success_reward"):
            if getattr(self, name) < 0:
                problems.append(f"{name} must be >= 0, got {getattr(self, name)}")
        invalid(type(self).__name__, problems)

    @property
    def sim(self) -> EnvConfig:
        """The sim's config: the camera at ``resolution``, monsters on or off."""
        camera = PinholeCamera.from_resolution(self.resolution)
        return EnvConfig(width=camera.width, height=camera.height, monsters=self.monsters)

    @property
    def max_steps(self) -> int:
        """The protocol's step limit of this task [steps]."""
        return PROTOCOL.exploration_steps if self.task == "exploration" else PROTOCOL.navigation_steps

    @property
    def max_damage(self) -> float:
        return PROTOCOL.exploration_max_damage if self.task == "exploration" else PROTOCOL.navigation_max_damage

    def to_json(self) -> dict[str, Any]:
        """The environment's recipe (JSON-able), which a saved policy carries."""
        return recipe_of(self.env_config)

    @property
    def env_config(self) -> "RLEnvConfig":
        """This config's environment fields alone (an ``RLTrainConfig`` holds them and more)."""
        return RLEnvConfig(**{f.name: getattr(self, f.name) for f in fields(RLEnvConfig)})

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> "RLEnvConfig":
        """The config :meth:`to_json` wrote."""
        return RLEnvConfig(**{k: v for k, v in data.items() if k != "inputs"}, inputs=InputConfig(**data.get("inputs", {})))


@dataclass(frozen=True)
class RLTrainConfig(RLEnvConfig):
    """Options of train-rl: the environment's fields, then PPO's (defaults after SB3's Atari settings, on 2 cores).

    Its recipe (every field) is stored in the run directory; ``--resume`` needs the
    same one, except ``steps``, which may grow, and ``n_workers``, which only sets the speed.
    """

    steps: int = 200_000  # env steps (samples) in all; the paper used 2M
    n_envs: int = 8  # environments: the policy's forward pass takes one observation of each per vector step
    n_workers: int = 2  # processes that step them, at most n_envs (0: this process); sets the speed, not the run
    n_steps: int = 128  # rollout length per environment between updates [steps]
    batch_size: int = 256  # samples per PPO minibatch
    n_epochs: int = 4  # passes over each rollout
    learning_rate: float = 2.5e-4  # Adam learning rate
    gamma: float = 0.99  # discount per step
    gae_lambda: float = 0.95  # GAE lambda
    clip_range: float = 0.1  # PPO's ratio clip
    ent_coef: float = 0.01  # entropy bonus weight
    vf_coef: float = 0.5  # value loss weight
    checkpoint_every: int = 10_000  # env steps between checkpoints
    keep_checkpoints: int = 5  # newest checkpoints kept, older ones deleted (0: keep all; 5.8 MB each); not part of the run
    seed: int = 0  # seed of the policy's weights, the environments and the action sampling

    def __post_init__(self) -> None:
        problems = []
        try:
            super().__post_init__()
        except ConfigError as exc:
            problems.append(str(exc).removeprefix("invalid RLTrainConfig: "))
        for name in ("steps", "n_envs", "n_steps", "batch_size", "n_epochs", "checkpoint_every"):
            if getattr(self, name) < 1:
                problems.append(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("n_workers", "keep_checkpoints"):
            if getattr(self, name) < 0:
                problems.append(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.batch_size > self.n_steps * self.n_envs:
            problems.append(f"batch_size {self.batch_size} exceeds a rollout of n_steps x n_envs = {self.n_steps * self.n_envs}")
        if not 0 < self.gamma <= 1 or not 0 < self.gae_lambda <= 1:
            problems.append("gamma and gae_lambda must be in (0, 1]")
        if self.learning_rate <= 0 or self.clip_range <= 0:
            problems.append("learning_rate and clip_range must be > 0")
        invalid("RLTrainConfig", problems)
