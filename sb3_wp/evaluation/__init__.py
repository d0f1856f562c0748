"""Candidate evaluation: parameter vectors in, episodic returns and env-step counts out.

- :mod:`sb3_wp.evaluation.base`: the :class:`CandidateEvaluator` interface and :class:`Evaluation`;
- :mod:`sb3_wp.evaluation.vec_env`: :class:`VecEnvEvaluator`, the step API of any SB3 ``VecEnv``;
- :mod:`sb3_wp.evaluation.open_loop`: :class:`OpenLoopEvaluator`, whole open-loop episodes in C threads;
- :mod:`sb3_wp.evaluation.ray_workers`: :class:`~sb3_wp.evaluation.ray_workers.RayEvaluator`, Ray actors
  on every core of a machine or a cluster (optional extra: ``pip install "sb3_wp[ray]"``).
"""

from __future__ import annotations

import importlib
import inspect
from typing import Any

from stable_baselines3.common.vec_env import VecEnv

from sb3_wp.evaluation.base import CandidateEvaluator, Evaluation, StepHook
from sb3_wp.evaluation.open_loop import OpenLoopEvaluator, supports_open_loop
from sb3_wp.evaluation.vec_env import VecEnvEvaluator
from sb3_wp.policies.base import PerturbablePolicy

__all__ = [
    "EVALUATORS",
    "CandidateEvaluator",
    "Evaluation",
    "OpenLoopEvaluator",
    "StepHook",
    "VecEnvEvaluator",
    "check_evaluator_kwargs",
    "make_evaluator",
    "resolve_evaluator",
    "supports_open_loop",
]

#: Evaluator names accepted by ``WeightPerturbation(evaluator=...)`` -> ``module:class`` (imported on
#: demand, so that the optional Ray back-end needs Ray only when asked for).
EVALUATORS: dict[str, str] = {
    "vec_env": "sb3_wp.evaluation.vec_env:VecEnvEvaluator",
    "open_loop": "sb3_wp.evaluation.open_loop:OpenLoopEvaluator",
    "ray": "sb3_wp.evaluation.ray_workers:RayEvaluator",
}


def resolve_evaluator(evaluator: str | type[CandidateEvaluator]) -> type[CandidateEvaluator]:
    """
    :param evaluator: a name of :data:`EVALUATORS` or a :class:`CandidateEvaluator` subclass
    :return: the class
    """
    if isinstance(evaluator, type) and issubclass(evaluator, CandidateEvaluator):
        return evaluator
    if not isinstance(evaluator, str) or evaluator not in EVALUATORS:
        raise ValueError(
            f"evaluator must be one of {sorted(EVALUATORS)}, a CandidateEvaluator subclass or None, got {evaluator!r}"
        )
    module_name, class_name = EVALUATORS[evaluator].split(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as error:
        # Only Ray is optional: any other import error is a real one.
        if evaluator != "ray" or (error.name or "").split(".")[0] != "ray":
            raise
        raise ImportError('evaluator="ray" needs Ray, which is not installed: pip install "sb3_wp[ray]"') from None
    return getattr(module, class_name)


def check_evaluator_kwargs(cls: type[CandidateEvaluator], evaluator_kwargs: dict[str, Any]) -> None:
    """
    :param cls: an evaluator class
    :param evaluator_kwargs: keyword arguments for it besides the env and the policy
    :raises ValueError: naming the keys the class does not take, and those it does, or a value it refuses
        (:meth:`CandidateEvaluator.check_arguments`)
    """
    accepted = set(inspect.signature(cls.__init__).parameters) - {"self", "env", "policy"}
    unknown = sorted(set(evaluator_kwargs) - accepted)
    if unknown:
        raise ValueError(
            f"evaluator_kwargs {unknown} not accepted by {cls.__name__}; accepted: {sorted(accepted) or 'none'}"
        )
    cls.check_arguments(**evaluator_kwargs)


def make_evaluator(
    env: VecEnv,
    policy: PerturbablePolicy,
    evaluator: str | type[CandidateEvaluator] | None = None,
    evaluator_kwargs: dict[str, Any] | None = None,
) -> CandidateEvaluator:
    """
    The evaluator asked for, or by default the best one for this env and policy:
    :class:`~sb3_wp.evaluation.OpenLoopEvaluator` when the policy is open-loop and the env can simulate
    action sequences, otherwise the step API through :class:`VecEnvEvaluator`.

    :param env: the training environment
    :param policy: the policy
    :param evaluator: a name of :data:`EVALUATORS`, a :class:`CandidateEvaluator` subclass, or None (the default choice)
    :param evaluator_kwargs: keyword arguments of the evaluator besides the env and the policy
    :return: an evaluator
    """
    if evaluator is not None:
        return resolve_evaluator(evaluator)(env, policy, **(evaluator_kwargs or {}))
    if supports_open_loop(env, policy):
        return OpenLoopEvaluator(env, policy)
    return VecEnvEvaluator(env, policy)
