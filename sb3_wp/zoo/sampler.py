"""Optuna tuning of weight perturbation: rl_zoo3's sampler and converter for ``wp``."""

from __future__ import annotations

from typing import Any

import optuna

from sb3_wp.distributions import NOISE_REGISTRY
from sb3_wp.shaping import BASELINES, FITNESS_SHAPINGS
from sb3_wp.zoo.ars import ars_values, reward_offset_hyperparams, wp_hyperparams_from_ars
from sb3_wp.zoo.errors import ConfigError

#: The most perturbations a trial draws: ARS's Ant-v5 entry draws 60.
MAX_PERTURBATIONS = 64

#: Shares of the antithetic pairs a trial keeps: halvings down to 1/16, and the shares of the ARS entries of the
#: locomotion suite (Hopper-v5 1/2, HalfCheetah-v5 1/8, Ant-v5 1/3, Walker2d-v5 3/4, Swimmer-v5 1), so that the
#: space holds their points.
TOP_FRACTIONS = (1 / 16, 1 / 8, 1 / 4, 1 / 3, 1 / 2, 3 / 4, 1.0)

#: ARS's ``alive_bonus_offset`` values on the locomotion suite: -1 on Hopper, Walker2d and Ant, 0 elsewhere.
ALIVE_BONUS_OFFSETS = (-1, 0)


def convert_wp_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """
    Turn Optuna's sampled values into ``WeightPerturbation`` keyword arguments.

    :param sampled_params: ``learning_rate``, ``noise``, ``sigma`` and ``n_perturbations``, and
        optionally ``fitness_shaping``, ``antithetic``, ``top_fraction`` (the share of antithetic pairs
        kept, 1 = all), ``baseline`` (``"none"`` when not sampled) and ``alive_bonus_offset`` (ARS's, see
        :func:`~sb3_wp.zoo.ars.reward_offset_hyperparams`)
    :return: constructor keyword arguments, and for a non-zero ``alive_bonus_offset`` the zoo's ``env_wrapper`` and
        ``vec_env`` keys
    """
    hyperparams = dict(sampled_params)
    offset = hyperparams.pop("alive_bonus_offset", 0)
    # The shell reads ``sigma`` as the matched Gaussian's, radius = E|z| (paper Fig. 3), so one scale
    # compares all distributions at the same sampling size.
    hyperparams["noise_kwargs"] = {"sigma": hyperparams.pop("sigma")}
    top_fraction = hyperparams.pop("top_fraction", 1.0)
    if hyperparams.get("antithetic", False):
        kept = _kept_pairs(top_fraction, hyperparams["n_perturbations"])
        # The entry may set n_top; a trial that keeps every pair must say so.
        hyperparams["n_top"] = kept if kept < hyperparams["n_perturbations"] else None
    elif "antithetic" in hyperparams:
        hyperparams["n_top"] = None
    if "baseline" not in hyperparams:
        # Not sampled because it cannot change the update (see sample_wp_params)
        hyperparams["baseline"] = "none"
    return {**hyperparams, **reward_offset_hyperparams(offset)}


def _kept_pairs(top_fraction: float, n_perturbations: int) -> int:
    return max(1, round(top_fraction * n_perturbations))


def sample_wp_params(
    trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict[str, Any]
) -> dict[str, Any]:
    """
    Optuna sampler for weight perturbation, in rl_zoo3's sampler signature.

    The update's knobs are sampled; what belongs to the task (policy, ``normalize_observations``,
    ``n_envs``) stays the config's. The space holds the point of every ARS entry of the locomotion suite
    (:func:`ars_trial_params`): up to :data:`MAX_PERTURBATIONS` perturbations, the shares :data:`TOP_FRACTIONS` of
    pairs kept, and ARS's reward offsets :data:`ALIVE_BONUS_OFFSETS`. The baseline is sampled only where it
    changes the update: antithetic pairs cancel it, and centred ranks ignore it, so those trials use
    ``baseline="none"`` and save the evaluation of the unperturbed weights.

    :param trial: the Optuna trial
    :param n_actions: size of the action space (unused: WP perturbs parameters, not actions)
    :param n_envs: number of envs (unused)
    :param additional_args: rl_zoo3's extra arguments (unused)
    :return: :func:`convert_wp_params`'s hyperparameters
    """
    params = {
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 10.0, log=True),
        "noise": trial.suggest_categorical("noise", sorted(NOISE_REGISTRY)),
        "sigma": trial.suggest_float("sigma", 1e-3, 1.0, log=True),
        "n_perturbations": trial.suggest_int("n_perturbations", 1, MAX_PERTURBATIONS, log=True),
        "fitness_shaping": trial.suggest_categorical("fitness_shaping", list(FITNESS_SHAPINGS)),
        "antithetic": trial.suggest_categorical("antithetic", [False, True]),
        "alive_bonus_offset": trial.suggest_categorical("alive_bonus_offset", list(ALIVE_BONUS_OFFSETS)),
    }
    if params["antithetic"]:
        params["top_fraction"] = trial.suggest_categorical("top_fraction", list(TOP_FRACTIONS))
    if not params["antithetic"] and params["fitness_shaping"] != "centered_ranks":
        params["baseline"] = trial.suggest_categorical("baseline", list(BASELINES))
    return convert_wp_params(params)


def ars_trial_params(ars_hyperparams: dict[str, Any]) -> dict[str, Any]:
    """
    The point of :func:`sample_wp_params`'s space whose hyperparameters are
    :func:`~sb3_wp.zoo.ars.wp_hyperparams_from_ars`'s for an ARS entry, to enqueue as a study's first trial.

    :param ars_hyperparams: an rl_zoo3 ARS entry
    :return: Optuna parameters, name -> value
    :raises ConfigError: where the entry does not map (see :func:`~sb3_wp.zoo.ars.wp_hyperparams_from_ars`) or its
        point lies outside the space (more than :data:`MAX_PERTURBATIONS` directions, a kept share or an offset the
        space does not hold)
    """
    hyperparams, values = wp_hyperparams_from_ars(ars_hyperparams), ars_values(ars_hyperparams)
    n_perturbations, n_top = values["n_delta"], values["n_top"]
    if n_perturbations > MAX_PERTURBATIONS:
        raise ConfigError(
            f"ARS entry: n_delta={n_perturbations} is outside the search space (at most {MAX_PERTURBATIONS})"
        )
    shares = [share for share in TOP_FRACTIONS if _kept_pairs(share, n_perturbations) == n_top]
    if not shares:
        raise ConfigError(
            f"ARS entry: keeping n_top={n_top} of n_delta={n_perturbations} is no share of {TOP_FRACTIONS}"
        )
    if values["alive_bonus_offset"] not in ALIVE_BONUS_OFFSETS:
        raise ConfigError(
            f"ARS entry: alive_bonus_offset={values['alive_bonus_offset']} is none of {ALIVE_BONUS_OFFSETS}"
        )
    return {
        "learning_rate": hyperparams["learning_rate"],
        "noise": hyperparams["noise"],
        "sigma": hyperparams["noise_kwargs"]["sigma"],
        "n_perturbations": n_perturbations,
        "fitness_shaping": hyperparams["fitness_shaping"],
        "antithetic": hyperparams["antithetic"],
        "alive_bonus_offset": values["alive_bonus_offset"],
        # The share nearest the entry's own, where several keep the same number of pairs.
        "top_fraction": min(shares, key=lambda share: abs(share - n_top / n_perturbations)),
    }
