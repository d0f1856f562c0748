"""What a MuJoCo env's task provides so that its sub-envs can be stepped as one batch, and how a task is found.

A task (observation, reward, cost terms, success, episode end) written once for arrays of ``B`` sub-envs
implements :class:`BatchTask`. The env's own ``step`` may call that code with ``B = 1``, as the cart-poles and
the plate do; :class:`sb3_wp.envs.RolloutVecEnv` calls it with ``B = num_envs`` after advancing the physics of
all sub-envs in one call of a persistent ``mujoco.batch.Batch``. The physics stays in MuJoCo, the task in
array code: there is no second copy of the task.

The task reads the physics as ``MjData`` fields by name (:class:`PhysicsStep`): those of
:attr:`BatchTask.step_fields` at the start and at the end of a control step, those of
:attr:`BatchTask.substep_fields` after each of its physics steps, each an array over sub-envs along the first
axis, with the values a single env's ``MjData`` holds at that point (derived fields such as ``xpos`` describe
the state before the last physics step, as ``mj_step`` leaves them; ``cacc``, ``cfrc_int`` and ``cfrc_ext``
are those of ``mj_rnePostConstraint`` after the step, as gymnasium's ``MujocoEnv`` leaves them).

An env whose unwrapped env implements :class:`BatchTask` is its own task. Any other MujocoEnv (gymnasium's, for
one) gets its task from :func:`register_batch_task` (``env_id → factory(model, **env_kwargs)``).
Registering the env with ``vector_entry_point=functools.partial(RolloutVectorEnv, env_id)`` makes
``gym.make_vec(env_id, num_envs)`` return the batch (see :mod:`sb3_wp.envs`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from types import MappingProxyType
from typing import Any, NamedTuple, Protocol, runtime_checkable

import gymnasium as gym
import mujoco
import mujoco.batch
import numpy as np

#: Warnings MuJoCo raises when the state blows up; it then resets the data to the model's initial state.
INSTABILITY_WARNINGS = np.array(
    [mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQACC],
    dtype=np.int64,
)

#: The state of a simulation that its future depends on: a ``mujoco.batch.Batch`` row (the solver's warm start
#: and the controls included).
STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION

#: Fields that ``mj_step`` leaves stale and ``mj_rnePostConstraint`` computes.
RNE_POST_CONSTRAINT_FIELDS = frozenset({"cacc", "cfrc_int", "cfrc_ext"})


def instability_count(data: mujoco.MjData) -> int:
    """:return: how often MuJoCo found a bad position, velocity or acceleration since the data was last reset"""
    return int(data.warning.number[INSTABILITY_WARNINGS].sum())


def check_fields(task: Any) -> None:
    """Refuse a task whose :attr:`~BatchTask.step_fields` or :attr:`~BatchTask.substep_fields` a batch cannot give."""
    owner = type(task).__name__
    for attribute, accepted in (
        ("step_fields", mujoco.batch.DATA_FIELDS),
        # mj_rnePostConstraint runs once after a control step, as gymnasium's MujocoEnv runs it.
        ("substep_fields", mujoco.batch.DATA_FIELDS - RNE_POST_CONSTRAINT_FIELDS),
    ):
        unknown = [name for name in getattr(task, attribute) if name not in accepted]
        if unknown:
            but = "" if attribute == "step_fields" else " but cacc, cfrc_int and cfrc_ext"
            raise ValueError(
                f"{owner}.{attribute} names {', '.join(map(repr, unknown))}; accepted are the MjData fields of "
                f"fixed size (mujoco.batch.DATA_FIELDS){but}"
            )


def data_fields(data: mujoco.MjData, names: Sequence[str]) -> dict[str, np.ndarray]:
    """
    One ``MjData``'s fields as a batch of one, what a single env hands to its :class:`BatchTask`.

    :param data: the simulation data
    :param names: field names
    :return: a copy of each field, shape ``(1, *field_shape)``
    """
    return {name: np.array(getattr(data, name))[None] for name in names}


class PhysicsStep(NamedTuple):
    """
    One control step of ``B`` sub-envs, as their task reads it.

    :param actions: the actions, shape ``(B, *action_shape)``, in the dtype the caller stepped with
    :param controls: the controls the step applied (from :meth:`BatchTask.batch_controls`), shape ``(B, nu)``
    :param before: the task's :attr:`~BatchTask.step_fields` at the start of the step, each ``(B, *field_shape)``
    :param after: the same fields at the end of the step
    :param substeps: the task's :attr:`~BatchTask.substep_fields` after each of the step's ``frame_skip`` physics
        steps, each ``(B, frame_skip, *field_shape)`` (the last entry is the end of the step)
    :param unstable: whether MuJoCo reported an instability (and reset the simulation) during the step, ``(B,)``
    :param generators: each sub-env's random generator (its ``np_random``), for a task that draws at a step
    """

    actions: np.ndarray
    controls: np.ndarray
    before: Mapping[str, np.ndarray]
    after: Mapping[str, np.ndarray]
    substeps: Mapping[str, np.ndarray]
    unstable: np.ndarray
    generators: Sequence[np.random.Generator]


class TaskStep(NamedTuple):
    """
    The task's verdict on one control step of ``B`` sub-envs.

    :param rewards: shape ``(B,)``
    :param terminated: shape ``(B,)``, bool
    :param truncated: shape ``(B,)``, bool (the time limit excluded: the vector env or ``TimeLimit`` adds it)
    :param infos: per-step ``info`` entries, each an array of shape ``(B,)``
    :param task_state: the task's state after the step, shape ``(B, *initial_task_state().shape)``
    :param info_masks: for ``info`` entries that only some steps report (e.g. at the end of an episode), where
        each is present, shape ``(B,)``, bool; entries not named here are in every sub-env's ``info``
    """

    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    infos: dict[str, np.ndarray]
    task_state: np.ndarray
    info_masks: Mapping[str, np.ndarray] = MappingProxyType({})


@runtime_checkable
class BatchTask(Protocol):
    """
    The task side of a MuJoCo env, written for ``B`` sub-envs at once.

    A control step sets ``data.ctrl`` from :meth:`batch_controls` and runs ``frame_skip`` calls of
    ``mj_step(model, data)``; :meth:`batch_task_step` then judges it from a :class:`PhysicsStep`. An episode
    starts from the env's own ``reset`` with the task state :meth:`initial_task_state`. Nothing else may carry
    state between steps: the physics is the simulation's ``mjSTATE_INTEGRATION`` state, the rest is the task state.
    """

    #: Physics steps per control step.
    frame_skip: int
    #: ``MjData`` fields the task reads at the start and the end of a control step (e.g. ``("qpos", "qvel")``).
    step_fields: tuple[str, ...]
    #: ``MjData`` fields the task reads after each physics step of a control step (e.g. ``("qpos",)``), or none.
    substep_fields: tuple[str, ...]

    def initial_task_state(self) -> np.ndarray:
        """:return: the task's own state at the start of an episode (e.g. a step counter), one sub-env's"""

    def batch_controls(self, actions: np.ndarray) -> np.ndarray:
        """:return: the ``data.ctrl`` of each sub-env, shape ``(B, nu)``, for actions of shape ``(B, *action_shape)``"""

    def batch_observations(self, physics: Mapping[str, np.ndarray], task_state: np.ndarray) -> np.ndarray:
        """
        :param physics: the :attr:`step_fields` of the current state, each ``(B, *field_shape)``
        :param task_state: the task's state, ``(B, *initial_task_state().shape)``
        :return: the observations, shape ``(B, *observation_shape)``
        """

    def batch_task_step(self, step: PhysicsStep, task_state: np.ndarray) -> TaskStep:
        """
        :param step: what the control step did
        :param task_state: the task's state before the step
        :return: rewards, episode ends, infos and the new task state
        """


#: Task factories of MuJoCo envs that are not their own :class:`BatchTask`, by env id.
BATCH_TASKS: dict[str, Callable[..., BatchTask]] = {}


def register_batch_task(env_id: str, factory: Callable[..., BatchTask]) -> None:
    """
    Give a registered MuJoCo env a batch task.

    :param env_id: the env's id
    :param factory: ``factory(model, **env_kwargs)`` builds the task of ``gym.make(env_id, **env_kwargs)``, whose
        compiled model is ``model``
    """
    BATCH_TASKS[env_id] = factory


def batch_task(env_id: str, env: gym.Env, env_kwargs: Mapping[str, Any]) -> BatchTask:
    """
    :param env_id: the env's id
    :param env: ``gym.make(env_id, **env_kwargs)``
    :param env_kwargs: its keyword arguments
    :return: the env's batch task: the unwrapped env itself if it is one, else the registered factory's
    """
    unwrapped = env.unwrapped
    if not hasattr(unwrapped, "model") or not hasattr(unwrapped, "data"):
        raise ValueError(f"env_id must name a MuJoCo env, got {env_id!r} ({type(unwrapped).__name__})")
    if isinstance(unwrapped, BatchTask):
        task = unwrapped
    elif env_id in BATCH_TASKS:
        task = BATCH_TASKS[env_id](unwrapped.model, **env_kwargs)
    else:
        raise ValueError(
            f"env_id must name a MuJoCo env whose task implements sb3_wp.envs.mujoco_batch.BatchTask or is "
            f"registered with register_batch_task, got {env_id!r} ({type(unwrapped).__name__})"
        )
    check_fields(task)
    return task
