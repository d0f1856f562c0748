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
#: ``dones``, ``infos``, ``rewards``, ``new_obs``; returning False stops the evaluation.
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
