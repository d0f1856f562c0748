"""Weight perturbation with a barycentric policy on the cart-pole swing-up: the configuration, and training it."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.type_aliases import MaybeCallback
from stable_baselines3.common.vec_env import VecEnv

from sb3_wp.algorithm import WeightPerturbation
from sb3_wp.envs import make_rollout_vec_env
from sb3_wp.experiments.stats import mean_std
from sb3_wp.zoo import packaged_entry

ENV_ID = "sb3_wp/CartPoleSwingUp-v0"

#: The best WP configuration found for ``sb3_wp/CartPoleSwingUp-v0`` (docs/RESULTS.md, "Cart-pole
#: swing-up"): the env's entry of the packaged ``wp.yml``, zoo-style keys, the environment's (``n_envs``,
#: ``n_timesteps``, ``vec_env``, ``n_threads``) next to the algorithm's. The update has no 1/σ² factor: the rate
#: is η / σ² with η = 0.05 (the expected step is η ∇R). 17 sub-envs run the 16 candidates and the unperturbed
#: weights of an update side by side, stepped as one batch by :class:`~sb3_wp.envs.RolloutVecEnv`
#: (``"vec_env": "rollout"``, on ``n_threads`` C threads, None: the calling thread, the fastest for this small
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
#: (cos θ, sin θ): the entry's ``env_wrapper``, :func:`angle_as_cos_sin`, which :func:`train_ppo_swingup`
#: applies itself.
PPO_SWINGUP_CONFIG: dict[str, Any] = {
    key: value for key, value in packaged_entry("ppo", ENV_ID).items() if key != "env_wrapper"
}

#: The keys of a config that make its env, not its model.
ENV_KEYS = ("n_envs", "n_timesteps", "vec_env", "n_threads")

#: The values of a config's ``vec_env`` key.
VEC_ENVS = ("rollout", "dummy")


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


@dataclass(frozen=True)
class SwingUpResult:
    """
    Outcome of one training run.

    :param model: the trained model
    :param mean_return: mean return of the final policy over the evaluation episodes
    :param success_rate: fraction of evaluation episodes that ended with the pole balanced upright
    :param stop_rate: fraction of evaluation episodes in which the cart touched an end stop
    :param timesteps: env steps used for training
    """

    model: WeightPerturbation
    mean_return: float
    success_rate: float
    stop_rate: float
    timesteps: int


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
        config["n_envs"], seed, config.get("vec_env", "rollout"), config.get("n_threads"), env_id=env_id
    )
    hyperparameters = {key: value for key, value in config.items() if key not in ENV_KEYS}
    return WeightPerturbation(env=env, seed=seed, tensorboard_log=tensorboard_log, verbose=verbose, **hyperparameters)


def make_swingup_vec_env(
    n_envs: int, seed: int | None, vec_env: str = "rollout", n_threads: int | None = None, env_id: str = ENV_ID
) -> VecEnv:
    """
    The swing-up's training env, with episode statistics.

    :param n_envs: number of sub-envs
    :param seed: seed of the first reset (sub-env ``i`` gets ``seed + i``), or None
    :param vec_env: ``"rollout"`` (:func:`~sb3_wp.envs.make_rollout_vec_env`: one ``mujoco.batch.Batch``
        call per step) or ``"dummy"`` (SB3's ``make_vec_env``); both give the same trajectories bit for bit
    :param n_threads: threads of the batch (None: the batch env's default, the calling thread for the
        cart-pole); ignored by ``"dummy"``
    :param env_id: the swing-up's version
    :return: the vector env
    """
    if vec_env not in VEC_ENVS:
        raise ValueError(f"vec_env must be one of {VEC_ENVS}, got {vec_env!r}")
    if vec_env == "rollout":
        return make_rollout_vec_env(env_id, n_envs, seed=seed, n_threads=n_threads)
    return make_vec_env(env_id, n_envs=n_envs, seed=seed)


def evaluate_swingup(
    model: BaseAlgorithm, n_episodes: int = 1, env: VecEnv | None = None, env_id: str = ENV_ID
) -> tuple[float, float, float]:
    """
    Mean return, success rate and end-stop contact of the model's current weights on a fresh swing-up env.

    The env starts hanging at rest without noise, so one episode of a deterministic policy is the exact return.

    :param model: a model trained on the swing-up (WP, or PPO on the same observations)
    :param n_episodes: evaluation episodes
    :param env: the evaluation env (default: a fresh one of ``env_id``; PPO needs the :func:`angle_as_cos_sin`
        wrapper), with one sub-env
    :param env_id: the swing-up's version, for the default env
    :return: mean return, fraction of episodes ending with ``info["is_success"]``, and fraction of episodes
        with ``info["touching_stop"]`` at some step
    """
    successes: list[bool] = []
    touched_stop: list[bool] = []
    touching = False

    def record(step_locals: dict[str, Any], _globals: dict[str, Any]) -> None:
        nonlocal touching
        touching = touching or bool(step_locals["info"]["touching_stop"])
        if step_locals["done"]:
            successes.append(bool(step_locals["info"].get("is_success", False)))
            touched_stop.append(touching)
            touching = False

    env = make_vec_env(env_id, n_envs=1) if env is None else env
    returns, _ = evaluate_policy(model, env, n_eval_episodes=n_episodes, return_episode_rewards=True, callback=record)
    return float(np.mean(returns)), float(np.mean(successes)), float(np.mean(touched_stop))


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


class LearningCurveCallback(BaseCallback):
    """
    Records the return and success of the current policy every ``eval_freq`` env steps, on its own env.

    The evaluation episodes are not training steps: they do not count in ``num_timesteps``.

    :param eval_freq: env steps between evaluations (checked at the end of each rollout / update)
    :param n_episodes: evaluation episodes each time
    :param wrapper_class: wrapper of the evaluation env, as the training env has it (e.g. :func:`angle_as_cos_sin`)
    :param env_id: the swing-up's version
    """

    def __init__(
        self,
        eval_freq: int,
        n_episodes: int = 1,
        wrapper_class: Callable[[gym.Env], gym.Env] | None = None,
        env_id: str = ENV_ID,
    ) -> None:
        super().__init__()
        self.eval_freq = eval_freq
        self.n_episodes = n_episodes
        self.wrapper_class = wrapper_class
        self.env_id = env_id
        self.timesteps: list[int] = []
        self.returns: list[float] = []
        self.success_rates: list[float] = []
        self.stop_rates: list[float] = []
        self._eval_env: VecEnv | None = None
        self._next_eval = 0

    def _on_training_start(self) -> None:
        self._eval_env = make_vec_env(self.env_id, n_envs=1, wrapper_class=self.wrapper_class)
        self._evaluate()

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        if self.num_timesteps >= self._next_eval:
            self._evaluate()

    def _on_training_end(self) -> None:
        if not self.timesteps or self.timesteps[-1] != self.num_timesteps:
            self._evaluate()

    def _evaluate(self) -> None:
        mean_return, success_rate, stop_rate = evaluate_swingup(self.model, self.n_episodes, self._eval_env)
        self.timesteps.append(self.num_timesteps)
        self.returns.append(mean_return)
        self.success_rates.append(success_rate)
        self.stop_rates.append(stop_rate)
        self.logger.record("eval/mean_reward", mean_return)
        self.logger.record("eval/success_rate", success_rate)
        self.logger.record("eval/touched_stop_rate", stop_rate)
        self._next_eval = self.num_timesteps + self.eval_freq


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


def record_gif(
    model: BaseAlgorithm,
    path: str | Path,
    width: int = 320,
    height: int = 240,
    frame_every: int = 2,
    env_id: str = ENV_ID,
) -> Path:
    """
    Render one episode of the model's deterministic policy into an animated GIF.

    Off-screen rendering needs an OpenGL backend: with no display, MuJoCo uses the one named by
    ``MUJOCO_GL`` (``egl`` on a GPU or Mesa-EGL machine, ``osmesa`` in software); unset, ``egl`` is tried.

    :param model: a WP model on the swing-up (its policy reads the raw observation)
    :param path: output ``.gif`` file
    :param width: frame width in pixels
    :param height: frame height in pixels
    :param frame_every: keep every this many control steps (2: 25 frames per second of simulated time)
    :param env_id: the swing-up's version
    :return: the path written
    :raises RuntimeError: if no OpenGL backend can render here
    """
    from PIL import Image

    if "MUJOCO_GL" not in os.environ and "DISPLAY" not in os.environ:
        # gymnasium would try GLFW first, which cannot work without a display.
        os.environ["MUJOCO_GL"] = "egl"
    env = gym.make(env_id, render_mode="rgb_array", width=width, height=height)
    try:
        obs, _ = env.reset(seed=0)
        frames = [env.render()]
        for step in range(1, env.spec.max_episode_steps + 1):
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, _ = env.step(action)
            if step % frame_every == 0:
                frames.append(env.render())
            if terminated or truncated:
                break
    except Exception as error:
        raise RuntimeError(
            f"rendering failed ({type(error).__name__}: {error}); set MUJOCO_GL=egl or MUJOCO_GL=osmesa "
            f"(MUJOCO_GL is {os.environ.get('MUJOCO_GL')!r} now)"
        ) from error
    finally:
        env.close()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(frame) for frame in frames]
    duration_ms = round(1000 * frame_every * env.unwrapped.dt)
    images[0].save(path, save_all=True, append_images=images[1:], duration=duration_ms, loop=0)
    return path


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
