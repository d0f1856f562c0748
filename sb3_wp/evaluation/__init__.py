"""Candidate evaluation: parameter vectors in, episodic returns and env-step counts out.

- :mod:`sb3_wp.evaluation.base`: the :class:`CandidateEvaluator` interface and :class:`Evaluation`;
- :mod:`sb3_wp.evaluation.vec_env`: :class:`VecEnvEvaluator`, the step API of any SB3 ``VecEnv``;
- :mod:`sb3_wp.evaluation.open_loop`: :class:`OpenLoopEvaluator`, whole open-loop episodes in C threads.
"""

from __future__ import annotations

from stable_baselines3.common.vec_env import VecEnv

from sb3_wp.evaluation.base import CandidateEvaluator, Evaluation, StepHook
from sb3_wp.evaluation.open_loop import OpenLoopEvaluator, supports_open_loop
from sb3_wp.evaluation.vec_env import VecEnvEvaluator
from sb3_wp.policies.base import PerturbablePolicy

__all__ = [
    "CandidateEvaluator",
    "Evaluation",
    "OpenLoopEvaluator",
    "StepHook",
    "VecEnvEvaluator",
    "make_evaluator",
    "supports_open_loop",
]


def make_evaluator(env: VecEnv, policy: PerturbablePolicy) -> CandidateEvaluator:
    """
    The best evaluator for this env and policy: :class:`~sb3_wp.evaluation.OpenLoopEvaluator` when the
    policy is open-loop and the env can simulate action sequences, otherwise the step API through
    :class:`VecEnvEvaluator`.

    :param env: the training environment
    :param policy: the policy
    :return: an evaluator
    """
    if supports_open_loop(env, policy):
        return OpenLoopEvaluator(env, policy)
    return VecEnvEvaluator(env, policy)
