"""Weight perturbation with a barycentric policy on the cart-pole swing-up: the configuration, and training it."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.type_aliases import MaybeCallback
from stable_baselines3.common.vec_env import VecEnv

from experiments.stats import mean_std
from sb3_wp.algorithm import WeightPerturbation
from sb3_wp.demo import ENV_KEYS, LearningCurveCallback, SwingUpResult, evaluate_swingup
from sb3_wp.envs import make_batch_vec_env
from sb3_wp.envs.wrappers import angle_as_cos_sin
from sb3_wp.zoo import packaged_entry

ENV_ID = "sb3_wp/CartPoleSwingUp-v0"

#: The best WP configuration found for ``sb3_wp/CartPoleSwingUp-v0`` (docs/RESULTS.md, "Cart-pole
#: swing-up"): the env's entry of the packaged ``wp.yml``, zoo-style keys, the environment's (``n_envs``,
#: ``n_timesteps``, ``vec_env``, ``n_threads``) next to the algorithm's. The update has no 1/σ² factor: the rate
#: is η / σ² with η = 0.05 (the expected step is η ∇R). 17 sub-envs run the 16 candidates and the unperturbed
#: weights of an update side by side, stepped as one batch by :class:`~sb3_wp.envs.RolloutVecEnv`
#: (``"vec_env": "batch"``, on ``n_threads`` C threads, None: the calling thread, the fastest for this small
#: batch; ``"dummy"`` gives SB3's DummyVecEnv, with the same weights bit for bit). The grid has two vertices on
#: x and on ẋ, so the policy is linear in them and its 288 parameters resolve the angle and the angular
#: velocity: fewer parameters, a higher SNR (:func:`~sb3_wp.snr.gaussian_snr`, ``(n + 2)/(N − 1)``).
SWINGUP_CONFIG: dict[str, Any] = packaged_entry("wp", ENV_ID)

#: The first configuration studied, on a fine 5 × 8 × 5 × 9 grid (1 800 parameters), σ = 0.5,
#: η = 0.15: it swings up but does not hold the pole within 1 M steps. Fig. 2 and the first learning
#: study in docs/RESULTS.md use it.
FINE_GRID_CONFIG: dict[str, Any] = {
    **SWINGUP_CONFIG,
    "learning_rate": 0.15 / 0.5**2,
    "noise_kwargs": {"sigma": 0.5},
    "policy_kwargs": {**SWINGUP_CONFIG["policy_kwargs"], "n_points": [5, 8, 5, 9]},
}

#: SB3 PPO beside it, the env's entry of the packaged ``ppo.yml``: rl_zoo3's hyperparameters and budget for
#: Pendulum-v1 (the zoo's closest swing-up task, also 200-step episodes), with γ raised from 0.9 to 0.98 so that
#: the discount horizon stays near 1 s at this env's 50 Hz (Pendulum runs at 20 Hz). PPO sees the angle as
#: (cos θ, sin θ): the entry's ``env_wrapper``, :func:`~sb3_wp.envs.wrappers.angle_as_cos_sin`, which
#: :func:`train_ppo_swingup` applies itself.
PPO_SWINGUP_CONFIG: dict[str, Any] = {
    key: value for key, value in packaged_entry("ppo", ENV_ID).items() if key != "env_wrapper"
}

#: The values of a config's ``vec_env`` key.
VEC_ENVS = ("batch", "dummy")


def make_model(
    seed: int = 0,
    config: dict[str, Any] | None = None,
    tensorboard_log: str | None = None,
    verbose: int = 0,
    env_id: str = ENV_ID,
) -> WeightPerturbation:
    """
    WP on the swing-up, ready to learn.

    :param seed: seed of the perturbations and the environments
    :param config: hyperparameters in the format of :data:`SWINGUP_CONFIG` (default: that dict)
    :param tensorboard_log: TensorBoard folder, or None
    :param verbose: verbosity of the model
    :param env_id: the swing-up's version
    :return: the model, on ``config["n_envs"]`` sub-envs (one candidate per sub-env and vector step)
    """
    config = dict(SWINGUP_CONFIG if config is None else config)
    env = make_swingup_vec_env(
        config["n_envs"], seed, config.get("vec_env", "batch"), config.get("n_threads"), env_id=env_id
    )
    hyperparameters = {key: value for key, value in config.items() if key not in ENV_KEYS}
    return WeightPerturbation(env=env, seed=seed, tensorboard_log=tensorboard_log, verbose=verbose, **hyperparameters)


def make_swingup_vec_env(
    n_envs: int, seed: int | None, vec_env: str = "batch", n_threads: int | None = None, env_id: str = ENV_ID
) -> VecEnv:
    """
    The swing-up's training env, with episode statistics.

    :param n_envs: number of sub-envs
    :param seed: seed of the first reset (sub-env ``i`` gets ``seed + i``), or None
    :param vec_env: ``"batch"`` (:func:`~sb3_wp.envs.make_batch_vec_env`: one ``mujoco.batch.Batch``
        call per step) or ``"dummy"`` (SB3's ``make_vec_env``); both give the same trajectories bit for bit
    :param n_threads: threads of the batch (None: the batch env's default, the calling thread for the
        cart-pole); ignored by ``"dummy"``
    :param env_id: the swing-up's version
    :return: the vector env
    """
    if vec_env not in VEC_ENVS:
        raise ValueError(f"vec_env must be one of {VEC_ENVS}, got {vec_env!r}")
    if vec_env == "batch":
        return make_batch_vec_env(env_id, n_envs, seed=seed, n_threads=n_threads)
    return make_vec_env(env_id, n_envs=n_envs, seed=seed)


def train_swingup(
    seed: int = 0,
    timesteps: int | None = None,
    config: dict[str, Any] | None = None,
    callback: MaybeCallback | BaseCallback = None,
    tensorboard_log: str | None = None,
    progress_bar: bool = False,
    verbose: int = 0,
    env_id: str = ENV_ID,
) -> SwingUpResult:
    """
    Train WP on the swing-up from the zero policy and evaluate the result.

    :param seed: seed of the perturbations and the environments
    :param timesteps: training budget in env steps (default: ``config["n_timesteps"]``)
    :param config: hyperparameters in the format of :data:`SWINGUP_CONFIG` (default: that dict)
    :param callback: SB3 callback(s) for ``learn``
    :param tensorboard_log: TensorBoard folder, or None
    :param progress_bar: show SB3's progress bar
    :param verbose: verbosity of the model
    :param env_id: the swing-up's version
    :return: the trained model with its final return, success rate and end-stop contact
    """
    config = dict(SWINGUP_CONFIG if config is None else config)
    budget = config["n_timesteps"] if timesteps is None else timesteps
    model = make_model(seed, config, tensorboard_log=tensorboard_log, verbose=verbose, env_id=env_id)
    model.learn(budget, callback=callback, progress_bar=progress_bar)
    return SwingUpResult(model, *evaluate_swingup(model, env_id=env_id), model.num_timesteps)


def train_ppo_swingup(
    seed: int = 0,
    timesteps: int | None = None,
    config: dict[str, Any] | None = None,
    callback: MaybeCallback = None,
    tensorboard_log: str | None = None,
) -> tuple[PPO, float, float]:
    """
    Train SB3 PPO on the swing-up (angle as cosine and sine) and evaluate its deterministic policy.

    :param seed: seed of PPO and the environments
    :param timesteps: training budget in env steps (default: ``config["n_timesteps"]``)
    :param config: hyperparameters in the format of :data:`PPO_SWINGUP_CONFIG` (default: that dict)
    :param callback: SB3 callback(s) for ``learn``
    :param tensorboard_log: TensorBoard folder, or None
    :return: the trained model, its mean return and its success rate
    """
    config = dict(PPO_SWINGUP_CONFIG if config is None else config)
    budget = config["n_timesteps"] if timesteps is None else timesteps
    env = make_vec_env(ENV_ID, n_envs=config["n_envs"], seed=seed, wrapper_class=angle_as_cos_sin)
    hyperparameters = {key: value for key, value in config.items() if key not in ENV_KEYS}
    model = PPO(env=env, seed=seed, tensorboard_log=tensorboard_log, **hyperparameters)
    model.learn(budget, callback=callback)
    mean_return, success_rate, _ = evaluate_swingup(
        model, env=make_vec_env(ENV_ID, n_envs=1, wrapper_class=angle_as_cos_sin)
    )
    return model, mean_return, success_rate


def learning_curves(
    seeds: list[int],
    timesteps: int,
    eval_freq: int = 50_000,
    algorithm: str = "wp",
    config: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """
    Return and success of the current policy vs env steps, one training run per seed.

    :param seeds: seeds, one run each
    :param timesteps: training budget per run, in env steps
    :param eval_freq: env steps between evaluations
    :param algorithm: ``"wp"`` (:data:`SWINGUP_CONFIG`) or ``"ppo"`` (:data:`PPO_SWINGUP_CONFIG`)
    :param config: for ``"wp"``, another configuration in the format of :data:`SWINGUP_CONFIG`
    :return: per seed, the curve (``timesteps``, ``returns``, ``success_rates``), the final evaluation and
        the training wall time in seconds
    """
    if algorithm not in ("wp", "ppo"):
        raise ValueError(f"algorithm must be 'wp' or 'ppo', got {algorithm!r}")
    runs = []
    for seed in seeds:
        curve = LearningCurveCallback(eval_freq, wrapper_class=angle_as_cos_sin if algorithm == "ppo" else None)
        start = time.perf_counter()
        if algorithm == "wp":
            result = train_swingup(seed, timesteps, config=config, callback=curve)
            final = (result.mean_return, result.success_rate)
        else:
            _, *final = train_ppo_swingup(seed, timesteps, callback=curve)
        runs.append(
            {
                "seed": seed,
                "wall_time_s": time.perf_counter() - start,
                "timesteps": curve.timesteps,
                "returns": curve.returns,
                "success_rates": curve.success_rates,
                "final_return": final[0],
                "final_success": final[1],
            }
        )
    return {"algorithm": algorithm, "budget": timesteps, "runs": runs}


def mean_curve(study: dict[str, Any], key: str = "returns") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Mean and standard deviation over seeds of one curve of :func:`learning_curves`.

    :param study: the output of :func:`learning_curves` (its runs evaluate at the same env steps)
    :param key: ``"returns"`` or ``"success_rates"``
    :return: env steps, mean, standard deviation (``ddof=1``, as every band in the figures)
    """
    runs = study["runs"]
    length = min(len(run[key]) for run in runs)
    mean, std = mean_std(np.array([run[key][:length] for run in runs]))
    return np.array(runs[0]["timesteps"][:length]), mean, std


def plot_studies(studies: dict[str, dict[str, Any]], path: str | Path) -> Path:
    """
    Mean return over seeds vs env steps, one curve per study, into a PNG.

    :param studies: label -> output of :func:`learning_curves`
    :param path: output file
    :return: the path written
    """
    from sb3_wp.plotting import plot_scalars

    curves = {}
    for label, study in studies.items():
        steps, mean, _ = mean_curve(study)
        curves[f"{label} ({len(study['runs'])} seeds)"] = (steps, mean)
    return plot_scalars(
        curves, path, xlabel="env steps", ylabel="mean return of the current policy", title="Cart-pole swing-up"
    )
