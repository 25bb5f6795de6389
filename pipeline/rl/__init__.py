"""The RL baseline (paper §4.1): Gymnasium environments, the PPO policy's inputs and features, the ``ppo`` agents.

Needs the ``rl`` extra (stable-baselines3, gymnasium, tensorboard); :func:`require_rl`
fails with one line naming the install command when it is missing.
"""

from __future__ import annotations

import importlib.util

from l2m.errors import L2MError

INSTALL = "pip install '.[rl]'"


class RLError(L2MError):
    """An RL run or model that cannot be used; the message is one line."""


def require_rl() -> None:
    """Raise RLError naming the install command unless the ``rl`` extra is importable."""
    missing = [name for name in ("stable_baselines3", "gymnasium", "tensorboard") if importlib.util.find_spec(name) is None]
    if missing:
        raise RLError(f"the RL baseline needs {', '.join(missing)}: {INSTALL}")
