"""Weight perturbation with a barycentric policy on the cart-pole swing-up: the configuration, and training it."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.type_aliases import MaybeCallback
from stable_baselines3.common.vec_env import VecEnv

from sb3_wp.algorithm import WeightPerturbation

ENV_ID = "sb3_wp/CartPoleSwingUp-v0"

SIGMA = 0.3

#: The best WP configuration found for ``sb3_wp/CartPoleSwingUp-v0`` (docs/RESULTS.md, "Cart-pole
#: swing-up"): zoo-style keys, the environment's (``n_envs``, ``n_timesteps``) next to the algorithm's.
#: The update has no 1/σ² factor, so the rate is the calibrated η = 0.05 divided by σ².
SWINGUP_CONFIG: dict[str, Any] = {
    "n_envs": 17,
    "n_timesteps": 1_000_000,
    "policy": "BarycentricPolicy",
    "learning_rate": 0.05 / SIGMA**2,
    "noise": "gaussian",
    "noise_kwargs": {"sigma": SIGMA},
    "n_perturbations": 16,
    "baseline": "value",
    "policy_kwargs": {
        "low": [-2.0, 0.0, -4.0, -10.0],
        "high": [2.0, 2 * math.pi, 4.0, 10.0],
        "n_points": [5, 8, 5, 9],
        "periodic": [False, True, False, False],
    },
}

_ENV_KEYS = ("n_envs", "n_timesteps")


@dataclass(frozen=True)
class SwingUpResult:
    """
    Outcome of one training run.

    :param model: the trained model
    :param mean_return: mean return of the final policy over the evaluation episodes
    :param success_rate: fraction of evaluation episodes that ended with the pole balanced upright
    :param timesteps: env steps used for training
    """

    model: WeightPerturbation
    mean_return: float
    success_rate: float
    timesteps: int


def make_model(
    seed: int = 0, config: dict[str, Any] | None = None, tensorboard_log: str | None = None, verbose: int = 0
) -> WeightPerturbation:
    """
    WP on the swing-up, ready to learn.

    :param seed: seed of the perturbations and the environments
    :param config: hyperparameters in the format of :data:`SWINGUP_CONFIG` (default: that dict)
    :param tensorboard_log: TensorBoard folder, or None
    :param verbose: verbosity of the model
    :return: the model, on ``config["n_envs"]`` sub-envs (one candidate per sub-env and vector step)
    """
    config = dict(SWINGUP_CONFIG if config is None else config)
    env = make_vec_env(ENV_ID, n_envs=config["n_envs"], seed=seed)
    hyperparameters = {key: value for key, value in config.items() if key not in _ENV_KEYS}
    return WeightPerturbation(env=env, seed=seed, tensorboard_log=tensorboard_log, verbose=verbose, **hyperparameters)


def evaluate_swingup(model: BaseAlgorithm, n_episodes: int = 1, env: VecEnv | None = None) -> tuple[float, float]:
    """
    Mean return and success rate of the model's current weights on a fresh swing-up env.

    The env starts hanging at rest without noise, so one episode is the exact return.

    :param model: a model trained on the swing-up (WP, or PPO on the same observations)
    :param n_episodes: evaluation episodes
    :param env: the evaluation env (default: a fresh ``sb3_wp/CartPoleSwingUp-v0``)
    :return: mean return and fraction of episodes ending with ``info["is_success"]``
    """
    successes: list[bool] = []

    def record(step_locals: dict[str, Any], _globals: dict[str, Any]) -> None:
        if step_locals["done"]:
            successes.append(bool(step_locals["info"].get("is_success", False)))

    env = make_vec_env(ENV_ID, n_envs=1) if env is None else env
    returns, _ = evaluate_policy(model, env, n_eval_episodes=n_episodes, return_episode_rewards=True, callback=record)
    return float(np.mean(returns)), float(np.mean(successes))


def train_swingup(
    seed: int = 0,
    timesteps: int | None = None,
    config: dict[str, Any] | None = None,
    callback: MaybeCallback | BaseCallback = None,
    tensorboard_log: str | None = None,
    progress_bar: bool = False,
    verbose: int = 0,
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
    :return: the trained model with its final return and success rate
    """
    config = dict(SWINGUP_CONFIG if config is None else config)
    budget = config["n_timesteps"] if timesteps is None else timesteps
    model = make_model(seed, config, tensorboard_log=tensorboard_log, verbose=verbose)
    model.learn(budget, callback=callback, progress_bar=progress_bar)
    mean_return, success_rate = evaluate_swingup(model)
    return SwingUpResult(model, mean_return, success_rate, model.num_timesteps)


class LearningCurveCallback(BaseCallback):
    """
    Records the return and success of the current policy every ``eval_freq`` env steps, on its own env.

    The evaluation episodes are not training steps: they do not count in ``num_timesteps``.

    :param eval_freq: env steps between evaluations (checked at the end of each rollout / update)
    :param n_episodes: evaluation episodes each time
    """

    def __init__(self, eval_freq: int, n_episodes: int = 1) -> None:
        super().__init__()
        self.eval_freq = eval_freq
        self.n_episodes = n_episodes
        self.timesteps: list[int] = []
        self.returns: list[float] = []
        self.success_rates: list[float] = []
        self._eval_env: VecEnv | None = None
        self._next_eval = 0

    def _on_training_start(self) -> None:
        self._eval_env = make_vec_env(ENV_ID, n_envs=1)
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
        mean_return, success_rate = evaluate_swingup(self.model, self.n_episodes, self._eval_env)
        self.timesteps.append(self.num_timesteps)
        self.returns.append(mean_return)
        self.success_rates.append(success_rate)
        self.logger.record("eval/mean_reward", mean_return)
        self.logger.record("eval/success_rate", success_rate)
        self._next_eval = self.num_timesteps + self.eval_freq
