"""ARS's hyperparameters in weight perturbation's terms: the update ARS takes, as WeightPerturbation's knobs."""

from __future__ import annotations

import inspect
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from sb3_contrib import ARS

from sb3_wp.zoo.errors import ConfigError


def wp_hyperparams_from_ars(ars_hyperparams: dict[str, Any]) -> dict[str, Any]:
    """
    Weight perturbation's update knobs that make its update the one ARS (V2-t, sb3-contrib) takes with these
    hyperparameters, so that a comparison can tell the algorithm from its tuning.

    ARS moves by ``α / (b σ_R) Σ (R(w + νδ) - R(w - νδ)) δ`` over its ``b = n_top`` best pairs, ``δ`` standard
    normal, ``ν = delta_std``, ``σ_R`` the sample standard deviation (``ddof=1``) of those ``2b`` returns.
    Weight perturbation with antithetic pairs ``z = σδ``, ``σ = ν``, ``"std"`` shaping (``ddof=0``) and the
    same top ``b`` moves by ``η / (2b σ_R') Σ (R+ - R-) z``; the two agree for
    ``η = (2α / ν) sqrt((2b - 1) / (2b))``. ARS's ``alive_bonus_offset`` (added to the reward of every step
    of a candidate's episode) becomes the same offset on the training env's rewards, after its ``Monitor``,
    so episode statistics and evaluations stay in the env's own rewards. Observation normalisation, the
    policy and the env count are the weight-perturbation entry's own; ARS's ``normalize`` is not read.

    :param ars_hyperparams: an rl_zoo3 ARS entry (``learning_rate``, ``delta_std``, ``n_delta``, ``n_top``,
        ``alive_bonus_offset``, ``zero_policy``; sb3-contrib's defaults where absent; constants only, no schedules)
    :return: ``learning_rate``, ``noise``, ``noise_kwargs``, ``n_perturbations``, ``antithetic``, ``n_top``,
        ``fitness_shaping`` and ``baseline`` for :class:`~sb3_wp.WeightPerturbation`, and where the offset is not
        zero an ``env_wrapper`` and ``vec_env: dummy``
    :raises ConfigError: on a schedule, a missing key, or ``zero_policy: false`` (weight perturbation's
        policies start from their ``initial_weight``)
    """
    values = ars_values(ars_hyperparams)
    n_delta, n_top = values["n_delta"], values["n_top"]
    pairs = 2 * n_top
    hyperparams = {
        "learning_rate": 2 * values["learning_rate"] / values["delta_std"] * float(np.sqrt((pairs - 1) / pairs)),
        "noise": "gaussian",
        "noise_kwargs": {"sigma": float(values["delta_std"])},
        "n_perturbations": n_delta,
        "antithetic": True,
        "n_top": n_top if n_top < n_delta else None,
        "fitness_shaping": "std",
        "baseline": "none",
    }
    return {**hyperparams, **reward_offset_hyperparams(values["alive_bonus_offset"])}


def ars_values(ars_hyperparams: dict[str, Any]) -> dict[str, Any]:
    """
    The knobs of an rl_zoo3 ARS entry that :func:`wp_hyperparams_from_ars` maps, checked.

    :param ars_hyperparams: an rl_zoo3 ARS entry (sb3-contrib's defaults where a key is absent)
    :return: ``learning_rate``, ``delta_std``, ``n_delta``, ``n_top`` (an integer, ``n_delta`` where the entry keeps
        every pair) and ``alive_bonus_offset``
    :raises ConfigError: as :func:`wp_hyperparams_from_ars`
    """
    # A key the entry leaves out takes sb3-contrib's default, as it does when rl_zoo3 builds ARS.
    defaults = {
        name: parameter.default
        for name, parameter in inspect.signature(ARS.__init__).parameters.items()
        if parameter.default is not inspect.Parameter.empty
    }
    ars_hyperparams = {**defaults, **ars_hyperparams}
    values = {}
    for key in ("learning_rate", "delta_std"):
        value = ars_hyperparams[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
            raise ConfigError(f"ARS entry: {key} must be a positive number, got {value!r}")
        values[key] = value
    n_delta = ars_hyperparams["n_delta"]
    if isinstance(n_delta, bool) or not isinstance(n_delta, int) or n_delta < 1:
        raise ConfigError(f"ARS entry: n_delta must be a positive integer, got {n_delta!r}")
    n_top = n_delta if ars_hyperparams["n_top"] is None else ars_hyperparams["n_top"]
    if isinstance(n_top, bool) or not isinstance(n_top, int) or not 1 <= n_top <= n_delta:
        raise ConfigError(f"ARS entry: n_top must be an integer in [1, n_delta={n_delta}], got {n_top!r}")
    if not ars_hyperparams["zero_policy"]:
        raise ConfigError("ARS entry: zero_policy=False has no counterpart in weight perturbation (only True maps)")
    offset = ars_hyperparams["alive_bonus_offset"]
    if isinstance(offset, bool) or not isinstance(offset, (int, float)):
        raise ConfigError(f"ARS entry: alive_bonus_offset must be a number, got {offset!r}")
    return {**values, "n_delta": n_delta, "n_top": n_top, "alive_bonus_offset": offset}


class RewardOffset(gym.RewardWrapper):
    """
    Adds a constant to every reward: ARS's ``alive_bonus_offset``, which takes the alive bonus off the training
    rewards of Hopper, Walker2d and Ant. A class with a plain argument, so that a YAML entry can name it
    (``env_wrapper: [{sb3_wp.zoo.RewardOffset: {offset: -1.0}}]``).

    :param env: the env
    :param offset: added to each reward
    """

    def __init__(self, env: gym.Env, offset: float) -> None:
        super().__init__(env)
        self.offset = float(offset)

    def reward(self, reward: SupportsFloat) -> float:
        return float(reward) + self.offset


def reward_offset_hyperparams(offset: float) -> dict[str, Any]:
    """
    ARS's ``alive_bonus_offset`` as weight perturbation's zoo hyperparameters.

    :param offset: added to the reward of every training step
    :return: no key for 0, otherwise an ``env_wrapper`` adding the offset outside each sub-env's ``Monitor`` (so
        episode statistics and evaluations stay in the env's own rewards) and ``vec_env: dummy``
    """
    if not offset:
        return {}
    return {
        # As rl_zoo3 reads env_wrapper (class path and arguments); SB3's make_vec_env puts it outside the Monitor.
        "env_wrapper": [{"sb3_wp.zoo.RewardOffset": {"offset": float(offset)}}],
        # A wrapper around each sub-env needs sub-envs of their own: DummyVecEnv (the batch env's trajectories are the
        # same, so the entry's vec_env: batch changes nothing but the speed).
        "vec_env": "dummy",
    }
