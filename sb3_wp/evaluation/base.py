"""The candidate-evaluation interface: parameter vectors in, episodic returns and env-step counts out.

The weight-perturbation update only needs the returns of a batch of candidate parameter vectors.
:class:`CandidateEvaluator` is that one small interface; the back-ends implementing it (the VecEnv
loop, open-loop rollouts in C threads, Ray workers) live beside this module and leave the update
untouched.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecEnv

from sb3_wp.policies.base import PerturbablePolicy

#: Called after every vector step with the number of env steps it took and the step's
#: ``dones``, ``infos``, ``rewards``, ``new_obs`` and ``jobs`` (the job each sub-env ran during the step,
#: -1 for an idle one); returning False stops the evaluation.
StepHook = Callable[[int, dict[str, Any]], bool]


@dataclass(frozen=True)
class Evaluation:
    """
    Outcome of evaluating K candidates for ``n_episodes`` episodes each.

    :param episode_returns: undiscounted return of every episode, shape ``(K, n_episodes)``
    :param episode_lengths: length of every episode, shape ``(K, n_episodes)``
    :param n_steps: env steps taken, including those of sub-envs left idle at the end
    """

    episode_returns: np.ndarray
    episode_lengths: np.ndarray
    n_steps: int

    @property
    def returns(self) -> np.ndarray:
        """Mean return per candidate, shape ``(K,)``."""
        return self.episode_returns.mean(axis=1)


class CandidateEvaluator(ABC):
    """
    Evaluates candidate parameter vectors of a policy in an environment.

    :param env: the environment
    :param policy: the policy whose parameter vectors the candidates are
    """

    #: Whether ``on_step`` sees every vector step (its ``new_obs`` the observations the policies act on),
    #: rather than one call per finished episode.
    reports_every_step: ClassVar[bool] = True

    def __init__(self, env: VecEnv, policy: PerturbablePolicy) -> None:
        self.env = env
        self.policy = policy

    @abstractmethod
    def evaluate(
        self, candidates: th.Tensor, n_episodes: int, on_step: StepHook, seed: int | None = None
    ) -> Evaluation | None:
        """
        :param candidates: parameter vectors, shape ``(K, n_params)``
        :param n_episodes: episodes per candidate
        :param on_step: hook called after every environment step batch (see :data:`StepHook`)
        :param seed: if given, the environment is seeded with it before the evaluation starts, which
            makes the evaluation a function of ``(candidates, seed)``
        :return: the evaluation, or None if ``on_step`` stopped it
        """


def replay_episodes(
    on_step: StepHook,
    episode_returns: np.ndarray,
    episode_lengths: np.ndarray,
    infos: list[dict[str, Any]],
    final_observations: np.ndarray,
    extra_steps: int = 0,
) -> bool:
    """
    Report episodes simulated as a batch to ``on_step``, once per episode in job order, as the step API
    would report each at its last step: ``n_env_steps`` the episode's length, ``dones = [True]``,
    ``rewards = [return]``, ``infos = [info]`` and ``new_obs`` the episode's final observation.

    :param on_step: the hook
    :param episode_returns: return of every job, shape ``(J,)``
    :param episode_lengths: length of every job, shape ``(J,)``
    :param infos: final ``info`` of every job (with a Monitor-style ``"episode"`` entry)
    :param final_observations: final observation of every job, shape ``(J, *obs_shape)``
    :param extra_steps: env steps outside the jobs (idle sub-envs), counted with the last episode
    :return: False if ``on_step`` stopped at some episode, True otherwise
    """
    last = len(infos) - 1
    for job, info in enumerate(infos):
        step_locals = {
            "dones": np.array([True]),
            "infos": [info],
            "rewards": np.array([episode_returns[job]]),
            "new_obs": final_observations[job : job + 1],
            "jobs": np.array([job]),
        }
        if not on_step(int(episode_lengths[job]) + (extra_steps if job == last else 0), step_locals):
            return False
    return True
