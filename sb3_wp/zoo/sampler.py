"""Optuna tuning of weight perturbation: rl_zoo3's sampler and converter for ``wp``."""

from __future__ import annotations

from typing import Any

import optuna

from sb3_wp.distributions import NOISE_REGISTRY
from sb3_wp.shaping import BASELINES, FITNESS_SHAPINGS


def convert_wp_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """
    Turn Optuna's sampled values into ``WeightPerturbation`` keyword arguments.

    :param sampled_params: ``learning_rate``, ``noise``, ``sigma`` and ``n_perturbations_pow``, and
        optionally ``fitness_shaping``, ``antithetic``, ``top_fraction`` (the share of antithetic pairs
        kept, 1 = all) and ``baseline`` (``"none"`` when not sampled)
    :return: constructor keyword arguments
    """
    hyperparams = dict(sampled_params)
    hyperparams["n_perturbations"] = 2 ** hyperparams.pop("n_perturbations_pow")
    # The shell reads ``sigma`` as the matched Gaussian's, radius = E|z| (paper Fig. 3), so one scale
    # compares all distributions at the same sampling size.
    hyperparams["noise_kwargs"] = {"sigma": hyperparams.pop("sigma")}
    top_fraction = hyperparams.pop("top_fraction", 1.0)
    if hyperparams.get("antithetic", False):
        kept = max(1, round(top_fraction * hyperparams["n_perturbations"]))
        # The entry may set n_top; a trial that keeps every pair must say so.
        hyperparams["n_top"] = kept if kept < hyperparams["n_perturbations"] else None
    elif "antithetic" in hyperparams:
        hyperparams["n_top"] = None
    if "baseline" not in hyperparams:
        # Not sampled because it cannot change the update (see sample_wp_params)
        hyperparams["baseline"] = "none"
    return hyperparams


def sample_wp_params(
    trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict[str, Any]
) -> dict[str, Any]:
    """
    Optuna sampler for weight perturbation, in rl_zoo3's sampler signature.

    The update's knobs are sampled; what belongs to the task (policy, ``normalize_observations``,
    ``n_envs``) stays the config's. The baseline is sampled only where it changes the update: antithetic
    pairs cancel it, and centred ranks ignore it, so those trials use ``baseline="none"`` and save the
    evaluation of the unperturbed weights.

    :param trial: the Optuna trial
    :param n_actions: size of the action space (unused: WP perturbs parameters, not actions)
    :param n_envs: number of envs (unused)
    :param additional_args: rl_zoo3's extra arguments (unused)
    :return: constructor keyword arguments
    """
    params = {
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 10.0, log=True),
        "noise": trial.suggest_categorical("noise", sorted(NOISE_REGISTRY)),
        "sigma": trial.suggest_float("sigma", 1e-3, 1.0, log=True),
        "n_perturbations_pow": trial.suggest_int("n_perturbations_pow", 0, 5),
        "fitness_shaping": trial.suggest_categorical("fitness_shaping", list(FITNESS_SHAPINGS)),
        "antithetic": trial.suggest_categorical("antithetic", [False, True]),
    }
    if params["antithetic"]:
        params["top_fraction"] = trial.suggest_categorical("top_fraction", [0.25, 0.5, 1.0])
    if not params["antithetic"] and params["fitness_shaping"] != "centered_ranks":
        params["baseline"] = trial.suggest_categorical("baseline", list(BASELINES))
    return convert_wp_params(params)
