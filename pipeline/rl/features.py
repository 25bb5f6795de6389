"""The PPO policy's feature extractor for the Dict observation: small CNNs, one per input kind.

- camera: rgb (SB3 scales it to [0, 1] and puts channels first) and depth / max_depth,
  stacked as 4 channels, three strided convolutions, a linear layer to 128;
- each map crop: two strided convolutions, a linear layer to 64 (separate weights:
  one scale shows obstacles, the other where the unexplored space lies);
- goal (navigation): (forward, left) / 10 m and the distance / 10 m, a linear layer to 32.

The concatenation goes to SB3's policy and value heads (``MultiInputPolicy``).
"""

from __future__ import annotations

import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

GOAL_SCALE = 10.0  # m: goal coordinates are divided by this


def _flat_size(net: nn.Module, shape: tuple[int, ...]) -> int:
    with torch.no_grad():
        return int(net(torch.zeros(1, *shape)).shape[1])


class L2MFeatures(BaseFeaturesExtractor):
    """rgb, depth, map_small, map_large (and goal) -> one feature vector."""

    def __init__(self, observation_space: spaces.Dict, camera_dim: int = 128, map_dim: int = 64, goal_dim: int = 32) -> None:
        keys = set(observation_space.spaces)
        has_goal = "goal" in keys
        super().__init__(observation_space, features_dim=camera_dim + 2 * map_dim + (goal_dim if has_goal else 0))
        h, w = observation_space["depth"].shape
        self.max_depth = float(observation_space["depth"].high.max())
        self.camera = nn.Sequential(
            nn.Conv2d(4, 16, 5, stride=2, padding=2), nn.ReLU(),
            nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(32, 32, 3, stride=2, padding=1), nn.ReLU(),
            nn.Flatten(),
        )
        self.camera_head = nn.Sequential(nn.Linear(_flat_size(self.camera, (4, h, w)), camera_dim), nn.ReLU())
        crop_chw = observation_space["map_small"].shape  # SB3 hands the policy image spaces channels first
        self.maps = nn.ModuleDict()
        for key in ("map_small", "map_large"):
            conv = nn.Sequential(
                nn.Conv2d(crop_chw[0], 16, 3, stride=2, padding=1), nn.ReLU(),
                nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU(),
                nn.Flatten(),
            )
            self.maps[key] = nn.Sequential(conv, nn.Linear(_flat_size(conv, crop_chw), map_dim), nn.ReLU())
        self.goal = nn.Sequential(nn.Linear(3, goal_dim), nn.ReLU()) if has_goal else None

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        camera = torch.cat([obs["rgb"], obs["depth"].unsqueeze(1) / self.max_depth], dim=1)
        parts = [self.camera_head(self.camera(camera))]
        parts += [self.maps[key](obs[key]) for key in ("map_small", "map_large")]
        if self.goal is not None:
            goal = obs["goal"] / GOAL_SCALE
            parts.append(self.goal(torch.cat([goal, goal.norm(dim=1, keepdim=True)], dim=1)))
        return torch.cat(parts, dim=1)
