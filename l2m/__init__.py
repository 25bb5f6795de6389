"""Learning to Move with Affordance Maps, as a data pipeline.

The repository's folders are installed under this namespace:
``l2m.sim`` (``sim/``), ``l2m.datasets`` (``datasets/``), ``l2m.models``
(``models/``) and ``l2m.pipeline`` (``pipeline/``).

With Gymnasium installed (the ``rl`` extra), importing ``l2m`` registers
``l2m/Explore-v0`` and ``l2m/Navigate-v0`` (``l2m.pipeline.rl.envs``, loaded on
``gymnasium.make``); without it, nothing is registered and ``l2m`` imports as usual.
"""

__version__ = "0.1.0"


def _register_envs() -> None:
    try:
        from gymnasium.envs.registration import register, registry
    except ImportError:
        return
    for env_id, entry in (("l2m/Explore-v0", "ExploreEnv"), ("l2m/Navigate-v0", "NavigateEnv")):
        if env_id not in registry:
            register(id=env_id, entry_point=f"l2m.pipeline.rl.envs:{entry}")


_register_envs()
