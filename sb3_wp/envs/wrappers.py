"""Observation wrappers that the zoo configs name (``env_wrapper``)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np


def angle_as_cos_sin(env: gym.Env) -> gym.Env:
    """
    Replace the pole angle by its cosine and sine, ``(x, θ, ẋ, θ̇) -> (x, cos θ, sin θ, ẋ, θ̇)``.

    A network policy then sees no jump where the angle wraps; the barycentric policy wraps the angle itself.

    :param env: a swing-up env (``sb3_wp/CartPoleSwingUp-v0`` or ``-v1``)
    :return: the wrapped env
    """
    space = gym.spaces.Box(
        low=np.array([-np.inf, -1.0, -1.0, -np.inf, -np.inf]),
        high=np.array([np.inf, 1.0, 1.0, np.inf, np.inf]),
        dtype=np.float64,
    )

    def transform(obs: np.ndarray) -> np.ndarray:
        return np.array([obs[0], np.cos(obs[1]), np.sin(obs[1]), obs[2], obs[3]])

    return gym.wrappers.TransformObservation(env, transform, space)
