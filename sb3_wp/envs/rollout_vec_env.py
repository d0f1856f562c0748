"""All sub-envs of a MuJoCo env advanced by one persistent ``mujoco.batch.Batch``, as an SB3 ``VecEnv``.

:class:`RolloutVecEnv` is the SB3 ``VecEnv`` (what SB3, rl_zoo3 and weight perturbation train on);
:class:`RolloutVectorEnv` presents the same batch through gymnasium's ``VectorEnv`` API and is what
``gym.make_vec(env_id, num_envs, vectorization_mode="vector_entry_point")`` returns;
:func:`~sb3_wp.envs.make_batch_vec_env` (``make_rollout_vec_env``, its older name) is the counterpart of SB3's
``make_vec_env`` (episode statistics included).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Sequence
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import mujoco.batch
import numba
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from stable_baselines3.common.env_util import is_wrapped
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn

from sb3_wp.envs.mujoco_batch import (
    INSTABILITY_WARNINGS,
    RNE_POST_CONSTRAINT_FIELDS,
    STATE_SPEC,
    BatchTask,
    PhysicsStep,
    batch_task,
    instability_count,
)

#: Physics work of one batch step, in degree-of-freedom force evaluations (see :func:`physics_work`), from which
#: a thread pool pays off: above 17 cart-poles' (272), at most 16 HalfCheetahs' (720).
POOL_WORK = 512


def physics_work(model: mujoco.MjModel, num_envs: int, frame_skip: int) -> int:
    """
    The physics of one control step of a batch, counted from the model alone: simulations × physics steps ×
    force evaluations per physics step (4 for RK4, 1 for the Euler and implicit integrators) × degrees of freedom.

    :param model: the model
    :param num_envs: simulations in the batch
    :param frame_skip: physics steps per control step
    :return: the work, in degree-of-freedom force evaluations
    """
    evaluations = 4 if model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4 else 1
    return num_envs * frame_skip * evaluations * model.nv


def default_threads(model: mujoco.MjModel, num_envs: int, frame_skip: int) -> int:
    """
    The threads :class:`RolloutVecEnv` steps on when not told: the calling thread alone where a batch step is
    cheap, every core where it is costly (:data:`POOL_WORK`). Handing a call out to a pool and waking its threads
    costs some microseconds per call, which only a batch step with enough physics in it repays: a 2-thread pool
    stepped 17 cart-poles (work 272) 0.74x as fast as the calling thread on a 2-core machine
    (``python -m benchmarks.envs``, docs/BENCHMARKS.md), while a HalfCheetah-v5 control step (5 Euler steps
    with contacts) costs several times a cart-pole's. A rule of the model's size and the batch rather than a
    timing, so that nothing depends on the machine's load (the trajectories are bitwise the same at any thread
    count; only the speed depends on it).

    :param model: the model
    :param num_envs: simulations in the batch
    :param frame_skip: physics steps per control step
    :return: 1 (the calling thread) or the number of cores
    """
    if physics_work(model, num_envs, frame_skip) >= POOL_WORK:
        return os.cpu_count() or 1
    return 1


class RolloutVecEnv(VecEnv):
    """
    ``num_envs`` copies of a registered MuJoCo env, their physics advanced together by one persistent
    ``mujoco.batch.Batch`` (each sub-env a row of ``mjSTATE_INTEGRATION`` state, the solver's warm start included,
    stepped on ``n_threads`` C threads), their task (observation, reward, cost terms, ``is_success``, episode end)
    computed in numpy by the task's array code (:class:`~sb3_wp.envs.mujoco_batch.BatchTask`).

    It behaves as SB3's ``DummyVecEnv`` over ``gym.make(env_id)`` does, bit for bit and for any model (contacts,
    friction loss, equality constraints included): each sub-env's observations, rewards, infos and episode ends
    equal those of the single env for the same seed and actions, with auto-reset (``terminal_observation`` and
    ``TimeLimit.truncated`` in ``infos``) and the seeds of :meth:`seed` used at the next :meth:`reset`. A reset
    runs the sub-env's own ``reset`` (its own random draws), then copies its state and MuJoCo's warning counters
    into the sub-env's row. A control step is one ``Batch.step(nstep=frame_skip)`` call, or one
    ``Batch.rollout`` where the task reads every physics step; a simulation that MuJoCo warned about during a
    rollout (which stops it there) is stepped again from the start of the control step one physics step at a time.

    Episode statistics (``info["episode"]``) come from SB3's ``VecMonitor`` on top (see
    :func:`~sb3_wp.envs.make_batch_vec_env`); ``VecNormalize`` goes on top of that, as usual. ``get_attr``,
    ``set_attr`` and ``env_method`` reach the sub-env objects, as with ``DummyVecEnv``, but their ``MjData``
    holds the batch state only right after a reset or a render. The task code of sub-env 0 serves all sub-envs,
    so a task parameter changed with ``set_attr`` must be changed on all; the batch simulates sub-env 0's model
    as it was at construction.

    :param env_id: a registered MuJoCo env that is its own ``BatchTask`` or has one registered with
        :func:`~sb3_wp.envs.mujoco_batch.register_batch_task`
    :param num_envs: number of sub-envs
    :param n_threads: threads of the batch, the calling thread included; 0 or 1: the calling thread alone; None
        (the default): :func:`default_threads`, the calling thread where a batch step is cheap (17 cart-poles) and
        every core where it is costly (16 HalfCheetahs)
    :param max_episode_steps: time limit (default: the registered one; None there means no limit)
    :param env_kwargs: keyword arguments of ``gym.make`` for every sub-env
    """

    def __init__(
        self,
        env_id: str,
        num_envs: int,
        n_threads: int | None = None,
        max_episode_steps: int | None = None,
        env_kwargs: dict[str, Any] | None = None,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if n_threads is not None and (
            isinstance(n_threads, bool) or not isinstance(n_threads, (int, np.integer)) or n_threads < 0
        ):
            raise ValueError(f"n_threads must be None or an integer >= 0, got {n_threads!r}")
        if max_episode_steps is not None and (
            isinstance(max_episode_steps, bool)
            or not isinstance(max_episode_steps, (int, np.integer))
            or max_episode_steps < 1
        ):
            raise ValueError(f"max_episode_steps must be None or an integer >= 1, got {max_episode_steps!r}")
        self.env_id = env_id
        self.env_kwargs = dict(env_kwargs or {})
        self.envs = [gym.make(env_id, **self.env_kwargs) for _ in range(num_envs)]
        self.task: BatchTask = batch_task(env_id, self.envs[0], self.env_kwargs)
        unwrapped = self.envs[0].unwrapped
        super().__init__(num_envs, unwrapped.observation_space, unwrapped.action_space)
        self.render_mode = unwrapped.render_mode
        spec_limit = self.envs[0].spec.max_episode_steps if self.envs[0].spec is not None else None
        self.max_episode_steps = spec_limit if max_episode_steps is None else int(max_episode_steps)
        self.model: mujoco.MjModel = unwrapped.model
        self.frame_skip = int(self.task.frame_skip)
        self.n_threads = default_threads(self.model, num_envs, self.frame_skip) if n_threads is None else int(n_threads)
        self._step_fields = tuple(self.task.step_fields)
        self._substep_fields = tuple(self.task.substep_fields)
        # Fields mj_step leaves stale: each simulation's MjData is kept (a persistent batch) to complete them.
        self._post_constraint_fields = tuple(name for name in self._step_fields if name in RNE_POST_CONSTRAINT_FIELDS)
        #: The task's step fields at each sub-env's current state, ``(num_envs, *field_shape)`` each.
        self.physics = {name: _rows(unwrapped.data, name, (num_envs,)) for name in self._step_fields}
        self._task_states = np.stack([self.task.initial_task_state() for _ in range(num_envs)])
        self._elapsed_steps = np.zeros(num_envs, dtype=np.int64)
        self._actions = np.zeros((num_envs, *self.action_space.shape), dtype=self.action_space.dtype)
        self._generators = _SubEnvGenerators(self.envs)
        self._infos_at_ends_only = False
        self._build_batch()

    # Physics.

    def _build_batch(self) -> None:
        self.batch = mujoco.batch.Batch(
            self.model, self.num_envs, nthread=max(1, self.n_threads), persistent=bool(self._post_constraint_fields)
        )
        self._controls = self.batch.bind("ctrl")
        self._bound = {
            name: self.batch.bind(name) for name in self._step_fields if name not in RNE_POST_CONSTRAINT_FIELDS
        }
        data = self.envs[0].unwrapped.data
        self._substep_records = {
            name: _rows(data, name, (self.num_envs, self.frame_skip)) for name in self._substep_fields
        }
        self._scratch = mujoco.MjData(self.model) if self._post_constraint_fields else None
        # Kept between steps: a step's count after is the next one's before.
        self._instability_counts = self._instabilities()

    def _instabilities(self) -> np.ndarray:
        """:return: per sub-env, how often MuJoCo found a bad position, velocity or acceleration (as one env counts)"""
        return _instability_counts(self.batch.warning, INSTABILITY_WARNINGS)

    def _advance(self, controls: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """
        Advance every sub-env by one control step.

        :return: where MuJoCo reported an instability, shape ``(num_envs,)``, and the task's substep fields after
            each physics step, ``(num_envs, frame_skip, *field_shape)`` each
        """
        batch = self.batch
        self._controls[:] = controls
        instabilities = self._instability_counts
        if not self._substep_fields:
            batch.step(nstep=self.frame_skip)
        else:
            start, warnings = batch.state.copy(), batch.warning.copy()
            batch.rollout(self.frame_skip, record=self._substep_fields, out=self._substep_records)
            # A rollout stops a simulation at a warning; the single env carries on after it.
            warned = _changed_rows(warnings, batch.warning)
            if len(warned):
                batch.state[warned], batch.warning[warned] = start[warned], warnings[warned]
                for frame in range(self.frame_skip):
                    batch.step(warned)
                    for name, records in self._substep_records.items():
                        records[warned, frame] = batch.bind(name)[warned]
        self._instability_counts = self._instabilities()
        return self._instability_counts > instabilities, self._substep_records

    def _read_physics(self) -> dict[str, np.ndarray]:
        """:return: a copy of the task's step fields after a step, as each sub-env's single ``MjData`` holds them"""
        physics = {name: bound.copy() for name, bound in self._bound.items()}
        if self._post_constraint_fields:
            completed = {name: np.empty_like(self.physics[name]) for name in self._post_constraint_fields}
            for index in range(self.num_envs):
                # As gymnasium's MujocoEnv after mj_step.
                self.batch.get_data(index, self._scratch)
                mujoco.mj_rnePostConstraint(self.model, self._scratch)
                for name, values in completed.items():
                    values[index] = getattr(self._scratch, name)
            physics.update(completed)
        return physics

    def _reset_sub_env(
        self, index: int, seed: int | None = None, options: dict | None = None
    ) -> tuple[np.ndarray, dict]:
        obs, info = self.envs[index].reset(seed=seed, options=options)
        data = self.envs[index].unwrapped.data
        mujoco.mj_getState(self.model, data, self.batch.state[index], STATE_SPEC)
        self.batch.warning[index, :, 0] = data.warning.lastinfo
        self.batch.warning[index, :, 1] = data.warning.number
        self._instability_counts[index] = instability_count(data)
        # New arrays: the last step's infos and observations may be views of the old ones.
        self.physics = {name: values.copy() for name, values in self.physics.items()}
        for name, values in self.physics.items():
            values[index] = getattr(data, name)
        self._task_states[index] = self.task.initial_task_state()
        self._elapsed_steps[index] = 0
        return obs, info

    # SB3 VecEnv API.

    def reset(self) -> VecEnvObs:
        observations = np.empty((self.num_envs, *self.observation_space.shape), dtype=self.observation_space.dtype)
        for index in range(self.num_envs):
            options = self._options[index] or None
            observations[index], self.reset_infos[index] = self._reset_sub_env(index, self._seeds[index], options)
        self._reset_seeds()
        self._reset_options()
        return observations

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        return self.step_resetting(self._actions, all_infos=not self._infos_at_ends_only)

    def step_resetting(self, actions: np.ndarray, all_infos: bool = False) -> VecEnvStepReturn:
        """
        One control step of every sub-env with auto-reset: what :meth:`step` returns, without the ``VecEnv`` calls
        around it. The sub-envs whose episode ended are reset, their ``info`` holding ``terminal_observation``.

        :param actions: shape ``(num_envs, *action_shape)``
        :param all_infos: whether to build every sub-env's ``info``, or only those of the sub-envs whose episode
            ended (the others empty), as within :meth:`infos_at_episode_ends`
        :return: observations (the reset's where an episode ended), rewards as float32, dones and infos
        """
        observations, rewards, terminated, truncated, columns, masks = self.step_arrays(actions)
        dones = terminated | truncated
        ended = dones.nonzero()[0]
        if not all_infos:
            infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
            if len(ended):
                columns["TimeLimit.truncated"] = truncated & ~terminated
                for index, info in zip(ended.tolist(), _step_infos(columns, masks, ended), strict=True):
                    infos[index] = info
        else:
            # As DummyVecEnv over gymnasium's TimeLimit reports it, in every info.
            columns["TimeLimit.truncated"] = truncated & ~terminated
            infos = _step_infos(columns, masks, slice(None))
        for index in ended:
            infos[index]["terminal_observation"] = observations[index].copy()
            observations[index], self.reset_infos[index] = self._reset_sub_env(index)
        # DummyVecEnv stores rewards as float32.
        return observations, rewards.astype(np.float32), dones, infos

    @contextlib.contextmanager
    def infos_at_episode_ends(self) -> Iterator[None]:
        """
        Within this context, :meth:`step` builds the ``info`` dicts of the sub-envs whose episode ended at the step
        only (``terminal_observation`` and the task's entries, as always); those of the others are empty. For a loop
        that reads ``infos`` only where ``dones`` is True, as SB3's ``VecMonitor`` and ``VecNormalize`` and
        weight perturbation's candidate evaluation do: it spares building a dict per sub-env at every step.
        """
        previous, self._infos_at_ends_only = self._infos_at_ends_only, True
        try:
            yield
        finally:
            self._infos_at_ends_only = previous

    def step_arrays(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray], dict[str, np.ndarray]]:
        """
        One control step of every sub-env, without auto-reset.

        :param actions: shape ``(num_envs, *action_shape)``
        :return: observations, rewards, terminated, truncated (time limit included), the task's ``info`` entries,
            one array of shape ``(num_envs,)`` each, and where the entries that not every step reports are present
            (:attr:`~sb3_wp.envs.mujoco_batch.TaskStep.info_masks`)
        """
        actions = np.asarray(actions).reshape(self.num_envs, *self.action_space.shape)
        controls = self.task.batch_controls(actions)
        before = self.physics
        unstable, substeps = self._advance(controls)
        self.physics = self._read_physics()
        step = PhysicsStep(actions, controls, before, self.physics, substeps, unstable, self._generators)
        result = self.task.batch_task_step(step, self._task_states)
        self._task_states = result.task_state
        self._elapsed_steps += 1
        truncated = result.truncated.copy()
        if self.max_episode_steps is not None:
            np.logical_or(truncated, self._elapsed_steps >= self.max_episode_steps, out=truncated)
        observations = self.task.batch_observations(self.physics, self._task_states)
        return observations, result.rewards, result.terminated, truncated, dict(result.infos), dict(result.info_masks)

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        if self.render_mode != "rgb_array":
            return [None for _ in self.envs]
        return [self._synced(index).render() for index in range(self.num_envs)]

    def render(self, mode: str | None = None) -> np.ndarray | None:
        if self.render_mode == "human":
            for index in range(self.num_envs):
                self._synced(index).render()
            return None
        return super().render(mode)

    def _synced(self, index: int) -> gym.Env:
        """:return: sub-env ``index`` with its ``MjData`` showing the batch state (for rendering)"""
        env = self.envs[index]
        mujoco.mj_setState(self.model, env.unwrapped.data, self.batch.state[index], STATE_SPEC)
        mujoco.mj_forward(self.model, env.unwrapped.data)
        return env

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [self.envs[index].get_wrapper_attr(attr_name) for index in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        for index in self._get_indices(indices):
            setattr(self.envs[index].unwrapped, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        if method_name == "reset":
            # The batch holds each sub-env's state: a reset (e.g. a seeded one per job) must go through it.
            return [self._reset_sub_env(index, *method_args, **method_kwargs) for index in self._get_indices(indices)]
        return [
            self.envs[index].get_wrapper_attr(method_name)(*method_args, **method_kwargs)
            for index in self._get_indices(indices)
        ]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [is_wrapped(self.envs[index], wrapper_class) for index in self._get_indices(indices)]

    def __getstate__(self) -> dict[str, Any]:
        # The batch (C memory, threads) is rebuilt on unpickling, from its states and warning counters.
        state = self.__dict__.copy()
        for name in ("batch", "_controls", "_bound", "_substep_records", "_scratch", "_instability_counts"):
            del state[name]
        state.update(_batch_state=self.batch.state.copy(), _batch_warning=self.batch.warning.copy())
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        batch_state, batch_warning = state.pop("_batch_state"), state.pop("_batch_warning")
        self.__dict__.update(state)
        self._build_batch()
        self.batch.state[:], self.batch.warning[:] = batch_state, batch_warning
        self._instability_counts = self._instabilities()


@numba.njit(cache=True)
def _instability_counts(warning: np.ndarray, instability_warnings: np.ndarray) -> np.ndarray:
    """
    :param warning: MuJoCo's warning records of each simulation, ``(n, mjNWARNING, 2)`` (last info, count)
    :param instability_warnings: the warnings that flag an instability
    :return: per simulation, the sum of their counts, ``(n,)``
    """
    counts = np.zeros(len(warning), dtype=np.int64)
    for simulation in range(len(warning)):
        for kind in instability_warnings:
            counts[simulation] += warning[simulation, kind, 1]
    return counts


@numba.njit(cache=True)
def _changed_rows(before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """:return: the indices of the simulations whose warning records differ between ``before`` and ``after``"""
    changed = np.zeros(len(before), dtype=np.bool_)
    for simulation in range(len(before)):
        for kind in range(before.shape[1]):
            for entry in range(before.shape[2]):
                if before[simulation, kind, entry] != after[simulation, kind, entry]:
                    changed[simulation] = True
    return np.flatnonzero(changed)


def _rows(data: mujoco.MjData, name: str, leading: tuple[int, ...]) -> np.ndarray:
    """:return: zeros for the values of ``MjData`` field ``name`` at each index of ``leading``, in its dtype"""
    field = np.asarray(getattr(data, name))
    return np.zeros((*leading, *field.shape), dtype=field.dtype)


def _step_infos(
    columns: dict[str, np.ndarray], masks: dict[str, np.ndarray], indices: slice | np.ndarray
) -> list[dict[str, Any]]:
    """:return: the ``info`` dicts of the sub-envs at ``indices`` from the task's columns, absent entries left out"""
    keys = list(columns)
    infos = [dict(zip(keys, values)) for values in zip(*[column[indices].tolist() for column in columns.values()])]
    for key, present in masks.items():
        for position in np.flatnonzero(~present[indices]):
            del infos[position][key]
    return infos


class _SubEnvGenerators(Sequence):
    """Each sub-env's ``np_random``, looked up when a task asks for it: a reset with a seed replaces it."""

    def __init__(self, envs: Sequence[gym.Env]) -> None:
        self._envs = envs

    def __len__(self) -> int:
        return len(self._envs)

    def __getitem__(self, index: int) -> np.random.Generator:
        return self._envs[index].unwrapped.np_random


class RolloutVectorEnv(VectorEnv):
    """
    :class:`RolloutVecEnv` through gymnasium's ``VectorEnv`` API: what ``gym.make_vec(env_id, num_envs,
    vectorization_mode="vector_entry_point")`` returns for the project's MuJoCo envs.

    Sub-envs reset in the step that ends their episode (``AutoresetMode.SAME_STEP``): the returned
    observation starts the next episode, and ``infos["final_obs"]`` / ``infos["final_info"]`` hold the
    last ones where ``infos["_final_obs"]`` is True. The task's ``info`` entries are arrays over sub-envs.

    :param env_id: a registered MuJoCo env with a ``BatchTask`` (see :class:`RolloutVecEnv`)
    :param num_envs: number of sub-envs
    :param n_threads: threads of the batch (default: :func:`default_threads`; see :class:`RolloutVecEnv`)
    :param max_episode_steps: time limit (default: the registered one)
    :param env_kwargs: keyword arguments of ``gym.make`` for every sub-env
    """

    metadata: ClassVar[dict[str, Any]] = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self,
        env_id: str,
        num_envs: int,
        n_threads: int | None = None,
        max_episode_steps: int | None = None,
        **env_kwargs: Any,
    ) -> None:
        self.vec_env = RolloutVecEnv(env_id, num_envs, n_threads, max_episode_steps, env_kwargs)
        self.num_envs = num_envs
        self.single_observation_space = self.vec_env.observation_space
        self.single_action_space = self.vec_env.action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.render_mode = self.vec_env.render_mode
        self.metadata = {**type(self).metadata, **self.vec_env.envs[0].metadata}

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if isinstance(seed, list):
            if len(seed) != self.num_envs:
                raise ValueError(f"seed must be None, an int or a list of {self.num_envs} seeds, got {len(seed)} seeds")
            seeds = seed
        else:
            seeds = [None if seed is None else seed + index for index in range(self.num_envs)]
        if isinstance(seed, int):
            self.single_action_space.seed(seed)
            self.action_space.seed(seed)
        observations = np.empty((self.num_envs, *self.single_observation_space.shape))
        infos: dict[str, Any] = {}
        for index in range(self.num_envs):
            observations[index], info = self.vec_env._reset_sub_env(index, seeds[index], options)
            infos = self._add_info(infos, info, index)
        return observations, infos

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        observations, rewards, terminated, truncated, columns, masks = self.vec_env.step_arrays(actions)
        done = terminated | truncated
        present = {key: masks.get(key, np.ones(self.num_envs, dtype=bool)) for key in columns}
        # As gymnasium's SAME_STEP vector envs: a finished sub-env's step info moves to final_info, and its
        # top-level info is that of the reset.
        infos = _masked(columns, {key: mask & ~done for key, mask in present.items()})
        if done.any():
            final_info = _masked(columns, {key: mask & done for key, mask in present.items()})
            final_obs = np.full(self.num_envs, None, dtype=object)
            for index in np.flatnonzero(done):
                final_obs[index] = observations[index].copy()
                observations[index], reset_info = self.vec_env._reset_sub_env(index)
                infos = self._add_info(infos, reset_info, index)
            infos.update(final_obs=final_obs, _final_obs=done, final_info=final_info, _final_info=done)
        return observations, rewards, terminated, truncated, infos

    def render(self) -> tuple[Any, ...] | None:
        return tuple(self.vec_env.get_images())

    def close_extras(self, **kwargs: Any) -> None:
        self.vec_env.close()


def _masked(columns: dict[str, np.ndarray], present: dict[str, np.ndarray]) -> dict[str, Any]:
    """
    Per-key arrays over sub-envs as gymnasium's vector ``infos`` hold them: zero where absent, with a ``_key`` mask,
    and only the keys some sub-env reports.
    """
    infos: dict[str, Any] = {}
    for key, column in columns.items():
        mask = present[key]
        if mask.any():
            infos[key], infos[f"_{key}"] = np.where(mask, column, np.zeros((), column.dtype)), mask
    return infos
