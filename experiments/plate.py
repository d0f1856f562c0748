"""WP with a spline policy on the flapping plate (paper Fig. 4): the configuration, training, the amplitude sweep."""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

from sb3_wp.algorithm import WeightPerturbation
from sb3_wp.envs.flapping_plate_v0 import FlappingPlateEnv
from sb3_wp.zoo import packaged_entry

ENV_ID = "sb3_wp/FlappingPlate-v0"

#: WP on ``sb3_wp/FlappingPlate-v0`` as in the paper's Fig. 4, the env's entry of the packaged ``wp.yml``: the
#: 5-parameter spline started from the smoothed square wave, the value baseline (one unperturbed trial per
#: update), evaluation noise on (the env's default). Zoo-style keys; ``n_timesteps`` is 20 updates of 5 episodes
#: of 600 steps. For ``noise="shell"`` the same ``noise_kwargs`` give the radius ``E|z|`` of this Gaussian.
PLATE_CONFIG: dict[str, Any] = packaged_entry("wp", ENV_ID)

_ENV_KEYS = ("n_envs", "n_timesteps")


def make_model(
    seed: int = 0,
    config: dict[str, Any] | None = None,
    env_kwargs: dict[str, Any] | None = None,
    **overrides: Any,
) -> WeightPerturbation:
    """
    WP on the flapping plate, ready to learn (the open-loop fast path is picked automatically).

    :param seed: seed of the perturbations and the environment
    :param config: hyperparameters in the format of :data:`PLATE_CONFIG` (default: that dict)
    :param env_kwargs: keyword arguments of :class:`~sb3_wp.envs.FlappingPlateEnv`
    :param overrides: hyperparameters replacing those of ``config`` (e.g. ``noise="shell"``)
    :return: the model
    """
    config = {**(PLATE_CONFIG if config is None else config), **overrides}
    env = make_vec_env(ENV_ID, n_envs=config["n_envs"], seed=seed, env_kwargs=env_kwargs)
    hyperparameters = {key: value for key, value in config.items() if key not in _ENV_KEYS}
    return WeightPerturbation(env=env, seed=seed, **hyperparameters)


class _ValueRecorder(BaseCallback):
    """Keeps the value baseline of every update: the return of the unperturbed weights before it."""

    def __init__(self) -> None:
        super().__init__()
        self.values: list[float] = []

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        self.values.append(float(self.locals["baseline"]))


def learning_curve(
    seed: int = 0,
    n_updates: int = 20,
    config: dict[str, Any] | None = None,
    env_kwargs: dict[str, Any] | None = None,
    **overrides: Any,
) -> np.ndarray:
    """
    Train for ``n_updates`` updates and measure the policy's return before each and after the last.

    :param seed: seed of the run
    :param n_updates: number of WP updates
    :param config: hyperparameters (default :data:`PLATE_CONFIG`; its baseline must be ``"value"``)
    :param env_kwargs: keyword arguments of the env
    :param overrides: hyperparameters replacing those of ``config``
    :return: ``R(w_0) .. R(w_n)``, shape ``(n_updates + 1,)``; each a single noisy trial, as on the rig
    """
    if isinstance(n_updates, bool) or not isinstance(n_updates, int) or n_updates < 1:
        raise ValueError(f"n_updates must be an integer >= 1, got {n_updates!r}")
    return learn_with_curve(make_model(seed, config, env_kwargs, **overrides), n_updates)


def learn_with_curve(model: WeightPerturbation, n_updates: int) -> np.ndarray:
    """
    :param model: WP on the plate with the value baseline, whose rollouts are the current weights' trials
    :param n_updates: number of WP updates to train for
    :return: ``R(w_0) .. R(w_n)`` of the training, shape ``(n_updates + 1,)``: the value rollout of every
        update and one trial of the final weights
    """
    if model.baseline != "value":
        raise ValueError(f"learn_with_curve reads the value baseline; baseline must be 'value', got {model.baseline!r}")
    episode_steps = model.env.get_attr("episode_steps", indices=0)[0]
    steps_per_update = (model.n_candidates + 1) * model.n_eval_episodes * episode_steps
    recorder = _ValueRecorder()
    model.learn(n_updates * steps_per_update, callback=recorder)
    final = model.evaluate_candidates(model.policy.flat_parameters().unsqueeze(0))
    return np.array([*recorder.values, float(final.returns[0])])


def amplitude_sweep(
    amplitudes: np.ndarray, noise_std: float = 0.0, seed: int = 0, **env_kwargs: Any
) -> dict[str, np.ndarray]:
    """
    Sinusoidal heave at each amplitude: efficiency (the reward), spin rate at the end, energy.

    :param amplitudes: heave amplitudes as fractions of the env's ``amplitude`` (actions in [0, 1])
    :param noise_std: the env's evaluation noise (0: deterministic)
    :param seed: seed of the initial spins (and noise)
    :param env_kwargs: further keyword arguments of the env
    :return: arrays ``amplitude``, ``efficiency``, ``spin_rate``, ``energy``, ``displacement``, one entry per amplitude
    """
    amplitudes = np.asarray(amplitudes, dtype=np.float64).reshape(-1)
    if len(amplitudes) == 0 or not np.all((amplitudes >= 0) & (amplitudes <= 1)):
        raise ValueError(f"amplitudes must be a non-empty array of fractions in [0, 1], got {amplitudes!r}")
    env = FlappingPlateEnv(noise_std=noise_std, **env_kwargs)
    try:
        sin = env.clock_observations()[:, 0]
        actions = amplitudes[:, None, None] * sin[None, :, None]
        returns, _, infos = env.simulate_actions(actions, seed=seed)
    finally:
        env.close()
    return {
        "amplitude": amplitudes,
        "efficiency": returns,
        "spin_rate": np.array([info["spin_rate"] for info in infos]),
        "energy": np.array([info["energy"] for info in infos]),
        "displacement": np.array([info["displacement"] for info in infos]),
    }


def learning_curves(
    noises: tuple[str, ...], seeds: range | list[int], n_updates: int = 20, **overrides: Any
) -> dict[str, np.ndarray]:
    """
    :param noises: distributions to compare, e.g. ``("gaussian", "shell")`` (same ``noise_kwargs``)
    :param seeds: seeds, one run each
    :param n_updates: updates per run
    :param overrides: hyperparameters replacing those of :data:`PLATE_CONFIG`
    :return: noise name -> returns, shape ``(len(seeds), n_updates + 1)``
    """
    return {
        noise: np.stack([learning_curve(seed, n_updates, noise=noise, **overrides) for seed in seeds])
        for noise in noises
    }


def curves_table(curves: dict[str, np.ndarray]) -> str:
    """
    :param curves: the output of :func:`learning_curves`
    :return: a Markdown table of mean ± std over seeds of the return before each update
    """
    names = list(curves)
    lines = [
        "| update | " + " | ".join(f"{name} (n = {len(curves[name])})" for name in names) + " |",
        "|---:|" + "---:|" * len(names),
    ]
    for update in range(next(iter(curves.values())).shape[1]):
        cells = [f"{curves[name][:, update].mean():.2f} ± {curves[name][:, update].std():.2f}" for name in names]
        lines.append(f"| {update} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
