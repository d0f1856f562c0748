"""Candidate evaluation: parameter vectors in, episodic returns and env-step counts out.

The weight-perturbation update only needs the returns of a batch of candidate parameter vectors.
:class:`CandidateEvaluator` is that one small interface; :class:`VecEnvEvaluator` implements it on
any SB3 ``VecEnv`` (Dummy, Subproc, VecNormalize, ...), running one candidate per sub-env and one
batched policy forward per vector step. Other back-ends (open-loop rollouts in C threads, a cluster)
implement the same interface and leave the update untouched.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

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


class VecEnvEvaluator(CandidateEvaluator):
    """
    Runs candidates on the sub-envs of a VecEnv, each sub-env under its own parameter vector.

    The episodes to run (K candidates × ``n_episodes``) form a queue. Every sub-env starts one; a
    sub-env whose episode ends takes the next pending one (the VecEnv has already reset it). Once the
    queue is empty, sub-envs that finish idle on, stepping under their last parameters; their steps
    are real and counted, their rewards discarded. Rewards are those the VecEnv returns (normalised,
    if it is a ``VecNormalize`` with ``norm_reward=True``).
    """

    def evaluate(
        self, candidates: th.Tensor, n_episodes: int, on_step: StepHook, seed: int | None = None
    ) -> Evaluation | None:
        n_candidates, n_envs = len(candidates), self.env.num_envs
        n_jobs = n_candidates * n_episodes
        episode_returns = np.zeros((n_candidates, n_episodes))
        episode_lengths = np.zeros((n_candidates, n_episodes), dtype=np.int64)
        # Job j is episode j // K of candidate j % K: the first sub-envs start distinct candidates.
        job_of_env = np.arange(n_envs)
        job_of_env[job_of_env >= n_jobs] = -1
        next_job = min(n_envs, n_jobs)
        params = candidates[np.maximum(job_of_env, 0) % n_candidates].clone()
        running_return = np.zeros(n_envs)
        running_length = np.zeros(n_envs, dtype=np.int64)
        n_steps, n_done = 0, 0

        if seed is not None:
            self.env.seed(seed)
        obs = self.env.reset()
        while n_done < n_jobs:
            actions = self.policy.batched_actions(obs, params)
            obs, rewards, dones, infos = self.env.step(actions)
            n_steps += n_envs
            running_return += rewards
            running_length += 1
            if not on_step(n_envs, {"dones": dones, "infos": infos, "rewards": rewards, "new_obs": obs}):
                return None
            for env_index in np.flatnonzero(dones):
                job = job_of_env[env_index]
                if job >= 0:
                    episode_returns[job % n_candidates, job // n_candidates] = running_return[env_index]
                    episode_lengths[job % n_candidates, job // n_candidates] = running_length[env_index]
                    n_done += 1
                running_return[env_index], running_length[env_index] = 0.0, 0
                if next_job < n_jobs:
                    job_of_env[env_index] = next_job
                    params[env_index] = candidates[next_job % n_candidates]
                    next_job += 1
                else:
                    job_of_env[env_index] = -1
        return Evaluation(episode_returns, episode_lengths, n_steps)


def make_evaluator(env: VecEnv, policy: PerturbablePolicy) -> CandidateEvaluator:
    """
    The best evaluator for this env and policy: :class:`~sb3_wp.open_loop.OpenLoopEvaluator` when the
    policy is open-loop and the env can simulate action sequences, otherwise the step API through
    :class:`VecEnvEvaluator`.

    :param env: the training environment
    :param policy: the policy
    :return: an evaluator
    """
    # Imported here: the open-loop module builds on this one.
    from sb3_wp.open_loop import OpenLoopEvaluator, supports_open_loop

    if supports_open_loop(env, policy):
        return OpenLoopEvaluator(env, policy)
    return VecEnvEvaluator(env, policy)
