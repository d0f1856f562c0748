"""Gymnasium environments; importing :mod:`sb3_wp` registers them under the ``sb3_wp/`` namespace."""

import gymnasium

from sb3_wp.envs.quadratic_bowl_v0 import QuadraticBowlEnv

_ENVS = {
    "sb3_wp/QuadraticBowl-v0": dict(entry_point="sb3_wp.envs.quadratic_bowl_v0:QuadraticBowlEnv"),
}


def register_envs() -> None:
    """Register every env id with gymnasium (idempotent: a second import changes nothing)."""
    for env_id, kwargs in _ENVS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, **kwargs)


__all__ = ["QuadraticBowlEnv", "register_envs"]
