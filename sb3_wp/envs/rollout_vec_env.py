"""All sub-envs of a MuJoCo env advanced by one ``mujoco.rollout`` call per control step, as an SB3 ``VecEnv``.

:class:`RolloutVecEnv` is the SB3 ``VecEnv`` (what SB3, rl_zoo3 and weight perturbation train on);
:class:`RolloutVectorEnv` presents the same batch through gymnasium's ``VectorEnv`` API and is what
``gym.make_vec(env_id, num_envs, vectorization_mode="vector_entry_point")`` returns;
:func:`make_rollout_vec_env` is the counterpart of SB3's ``make_vec_env`` (episode statistics included).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import mujoco.rollout
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from stable_baselines3.common.env_util import is_wrapped
from stable_baselines3.common.vec_env import VecEnv, VecMonitor
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn

from sb3_wp.envs.mujoco_batch import ROLLOUT_STATE_SPEC as STATE_SPEC
from sb3_wp.envs.mujoco_batch import BatchTask, instability_count, positions, state_size, velocities

#: Slack, as a fraction of a joint's range, in deciding whether its limit may be active during a physics step.
_LIMIT_SLACK = 0.01


class RolloutVecEnv(VecEnv):
    """
    ``num_envs`` copies of a registered MuJoCo env, their physics advanced together by ``mujoco.rollout`` on a
    persistent pool of ``n_threads`` C threads, their task (observation, reward, cost terms, ``is_success``,
    truncation, instability flag) computed in numpy by the env's own array code
    (:class:`~sb3_wp.envs.mujoco_batch.BatchTask`).

    It behaves as SB3's ``DummyVecEnv`` over ``gym.make(env_id)`` does, bit for bit: each sub-env's
    observations, rewards, infos and episode ends equal those of the single env for the same seed and
    actions, with auto-reset (``terminal_observation`` and ``TimeLimit.truncated`` in ``infos``) and the
    seeds of :meth:`seed` used at the next :meth:`reset`. Resets run the sub-env's own ``reset``.

    Two cases need more than ``mujoco.rollout``, and are stepped exactly as the single env steps them,
    on the sub-env's own ``MjData``: a step that may touch a joint limit (the constraint solver starts
    from the previous step's accelerations, which ``mujoco.rollout`` neither returns nor keeps across
    calls), and a step during which MuJoCo warned (it stops a rollout at the first warning). Both are
    detected from the states the rollout returns; models with other constraints (contacts, friction
    loss, equalities, tendon limits) are refused.

    Episode statistics (``info["episode"]``) come from SB3's ``VecMonitor`` on top (see
    :func:`make_rollout_vec_env`); ``VecNormalize`` goes on top of that, as usual. ``get_attr``,
    ``set_attr`` and ``env_method`` reach the sub-env objects, as with ``DummyVecEnv``; the task code of
    sub-env 0 serves all sub-envs, so a task parameter changed with ``set_attr`` must be changed on all.

    :param env_id: a registered env whose unwrapped env is a ``MujocoEnv`` implementing ``BatchTask``
    :param num_envs: number of sub-envs
    :param n_threads: threads of the rollout pool; None (the default), 0 or 1: no pool, the physics runs on the
        calling thread. A pool pays off only when a control step's physics outweighs handing it out and waking
        the threads: 17 cart-poles step 1.35x faster on the calling thread than on a 2-thread pool of a 2-core
        machine (docs/BENCHMARKS.md), and even back-to-back bare rollout calls gain at most 1.1x from it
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
        task = self.envs[0].unwrapped
        if not isinstance(task, BatchTask) or not hasattr(task, "model"):
            raise ValueError(
                f"env_id must name a MuJoCo env whose task implements sb3_wp.envs.mujoco_batch.BatchTask, "
                f"got {env_id!r} ({type(task).__name__})"
            )
        _check_constraints(task.model, env_id)
        super().__init__(num_envs, task.observation_space, task.action_space)
        self.render_mode = task.render_mode
        spec_limit = self.envs[0].spec.max_episode_steps if self.envs[0].spec is not None else None
        self.max_episode_steps = spec_limit if max_episode_steps is None else int(max_episode_steps)
        self.n_threads = 0 if n_threads is None else int(n_threads)
        # Rollout(nthread=1) would hand every call to one worker thread: slower than the calling thread, and no
        # more parallel (mujoco.rollout.rollout itself runs on the calling thread below 2 threads).
        #: Worker threads of the rollout pool; 0: the physics runs on the calling thread.
        self.pool_threads = self.n_threads if self.n_threads > 1 else 0
        self.task: BatchTask = task
        self.model: mujoco.MjModel = task.model
        self.frame_skip = int(task.frame_skip)

        model = self.model
        self._states = np.zeros((num_envs, state_size(model)))
        # Start and controls of the last step, to redo it on a sub-env's own MjData when the next step needs that.
        self._previous_states = np.zeros_like(self._states)
        self._previous_controls = np.zeros((num_envs, model.nu))
        self._rollout_controls = np.zeros((num_envs, self.frame_skip, model.nu))
        self._rollout_states = np.zeros((num_envs, self.frame_skip, self._states.shape[1]))
        self._rollout_sensordata = np.zeros((num_envs, self.frame_skip, model.nsensordata))
        # True where the sub-env's own MjData holds exactly the batch state, solver warm start included.
        self._data_current = np.zeros(num_envs, dtype=bool)
        self._task_states = np.stack([task.initial_task_state() for _ in range(num_envs)])
        self._elapsed_steps = np.zeros(num_envs, dtype=np.int64)
        self._actions = np.zeros((num_envs, *self.action_space.shape), dtype=self.action_space.dtype)
        self._limited = np.flatnonzero(
            model.jnt_limited.astype(bool)
            & np.isin(model.jnt_type, (mujoco.mjtJoint.mjJNT_SLIDE, mujoco.mjtJoint.mjJNT_HINGE))
        )
        # Columns of the limited joints' positions, then of their velocities, in a state row (time comes first).
        self._limit_columns = np.concatenate(
            [1 + model.jnt_qposadr[self._limited], 1 + model.nq + model.jnt_dofadr[self._limited]]
        )
        low = model.jnt_range[self._limited, 0] + model.jnt_margin[self._limited]
        high = model.jnt_range[self._limited, 1] - model.jnt_margin[self._limited]
        self._limit_center = (low + high) / 2
        self._limit_half_width = (high - low) / 2 - _LIMIT_SLACK * (high - low)
        self._start_near_limit = np.zeros(num_envs, dtype=bool)
        self._models = [model] * num_envs
        #: Sub-envs per task of the rollout pool: one task per thread. mujoco.rollout's default (a tenth of that)
        #: suits long open-loop rollouts; for one control step, handing out a task costs more than the physics in it.
        self.chunk_size = max(1, -(-num_envs // max(1, self.pool_threads)))
        self._pool: mujoco.rollout.Rollout | None = None
        self._pool_data: list[mujoco.MjData] = []

    # Physics.

    def _rollout(self) -> mujoco.rollout.Rollout:
        if self._pool is None:
            self._pool = mujoco.rollout.Rollout(nthread=self.pool_threads)
            self._pool_data = [mujoco.MjData(self.model) for _ in range(max(1, self.pool_threads))]
        return self._pool

    def _advance(self, controls: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        Advance every sub-env by one control step.

        :return: where MuJoCo reported an instability, shape ``(num_envs,)``, and ``qpos`` after each physics
            step, shape ``(num_envs, frame_skip, nq)``
        """
        start = self._states.copy()
        self._rollout_controls[:] = controls[:, None, :]
        # No warm start: a step the rollout keeps meets no constraint, so the solver never runs.
        self._rollout().rollout(
            self._models,
            self._pool_data,
            self._states,
            self._rollout_controls,
            skip_checks=True,
            nstep=self.frame_skip,
            state=self._rollout_states,
            sensordata=self._rollout_sensordata,
            chunk_size=self.chunk_size,
        )
        states = self._rollout_states
        expected_time = start[:, 0]
        for _ in range(self.frame_skip):
            expected_time = expected_time + self.model.opt.timestep
        # A warning stops the rollout or resets the data: either way the clock is off.
        redo = states[:, -1, 0] != expected_time
        # The last state's verdict is about the next step's first physics step.
        near_limit = self._near_limit(states)
        # logical_or.reduce: ndarray.any's Python wrapper costs more than the reduction, at every step.
        redo |= self._start_near_limit | np.logical_or.reduce(near_limit[:, :-1], axis=1)
        self._start_near_limit = near_limit[:, -1]
        self._states[:] = states[:, -1]
        substep_qpos = positions(self.model, states).copy()
        unstable = np.zeros(self.num_envs, dtype=bool)
        self._data_current &= redo
        redone = redo.nonzero()[0]
        for index in redone:
            unstable[index] = self._step_own_data(index, controls[index], substep_qpos[index])
        if len(redone):
            self._start_near_limit[redone] = self._near_limit(self._states[redone])
        self._previous_states, self._previous_controls = start, controls
        return unstable, substep_qpos

    def _near_limit(self, states: np.ndarray) -> np.ndarray:
        """
        Whether a joint limit may be active during the physics step that starts at each state.

        The step's Runge-Kutta stages sample positions up to about ``timestep × |velocity|`` away from the
        state; a slack of 1 % of the joint's range covers the change of velocity within the step.

        :param states: shape ``(..., nstate)``
        :return: shape ``(...)``
        """
        if not len(self._limited):
            return np.zeros(states.shape[:-1], dtype=bool)
        limits = states[..., self._limit_columns]
        n_limited = len(self._limited)
        reach = np.abs(limits[..., :n_limited] - self._limit_center)
        reach += np.abs(limits[..., n_limited:]) * self.model.opt.timestep
        return np.logical_or.reduce(reach >= self._limit_half_width, axis=-1)

    def _step_own_data(self, index: int, controls: np.ndarray, substep_qpos: np.ndarray) -> bool:
        """
        Step sub-env ``index`` from the start of this control step as its single env would, on its own ``MjData``.

        :param substep_qpos: filled with ``qpos`` after each physics step, shape ``(frame_skip, nq)``
        :return: whether MuJoCo reported an instability
        """
        model, data = self.model, self.envs[index].unwrapped.data
        if not self._data_current[index]:
            # The previous step met no limit, so its result did not depend on the solver's warm start;
            # redoing it leaves the warm start this step starts from.
            mujoco.mj_setState(model, data, self._previous_states[index], STATE_SPEC)
            data.ctrl[:] = self._previous_controls[index]
            mujoco.mj_step(model, data, nstep=self.frame_skip)
        before = instability_count(data)
        data.ctrl[:] = controls
        for frame in range(self.frame_skip):
            mujoco.mj_step(model, data)
            substep_qpos[frame] = data.qpos
        mujoco.mj_getState(model, data, self._states[index], STATE_SPEC)
        self._data_current[index] = True
        return instability_count(data) > before

    def _reset_sub_env(
        self, index: int, seed: int | None = None, options: dict | None = None
    ) -> tuple[np.ndarray, dict]:
        obs, info = self.envs[index].reset(seed=seed, options=options)
        env = self.envs[index].unwrapped
        mujoco.mj_getState(self.model, env.data, self._states[index], STATE_SPEC)
        self._data_current[index] = True
        self._task_states[index] = self.task.initial_task_state()
        self._elapsed_steps[index] = 0
        self._start_near_limit[index] = self._near_limit(self._states[index])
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
        observations, rewards, terminated, truncated, columns = self.step_arrays(self._actions)
        dones = terminated | truncated
        # As DummyVecEnv over gymnasium's TimeLimit reports it, in every info.
        columns["TimeLimit.truncated"] = truncated & ~terminated
        keys = list(columns)
        infos = [dict(zip(keys, values)) for values in zip(*[column.tolist() for column in columns.values()])]
        for index in dones.nonzero()[0]:
            infos[index]["terminal_observation"] = observations[index].copy()
            observations[index], self.reset_infos[index] = self._reset_sub_env(index)
        # DummyVecEnv stores rewards as float32.
        return observations, rewards.astype(np.float32), dones, infos

    def step_arrays(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """
        One control step of every sub-env, without auto-reset.

        :param actions: shape ``(num_envs, *action_shape)``
        :return: observations, rewards, terminated, truncated
            (time limit included) and the task's ``info`` entries, one array of shape ``(num_envs,)`` each
        """
        actions = np.asarray(actions).reshape(self.num_envs, *self.action_space.shape)
        controls = self.task.batch_controls(actions)
        unstable, substep_qpos = self._advance(controls)
        qpos, qvel = positions(self.model, self._states), velocities(self.model, self._states)
        result = self.task.batch_task_step(qpos, qvel, controls, unstable, self._task_states, substep_qpos)
        self._task_states = result.task_state
        self._elapsed_steps += 1
        truncated = result.truncated.copy()
        if self.max_episode_steps is not None:
            truncated |= self._elapsed_steps >= self.max_episode_steps
        observations = self.task.batch_observations(qpos, qvel, self._task_states)
        return observations, result.rewards, result.terminated, truncated, dict(result.infos)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.close()
            self._pool, self._pool_data = None, []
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
        if not self._data_current[index]:
            mujoco.mj_setState(self.model, env.unwrapped.data, self._states[index], STATE_SPEC)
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
        # The C thread pool and its per-thread data are rebuilt on first use after unpickling.
        state = self.__dict__.copy()
        state.update(_pool=None, _pool_data=[])
        return state


def _check_constraints(model: mujoco.MjModel, env_id: str) -> None:
    """Refuse models whose constraint solver would need a warm start at every step (see :class:`RolloutVecEnv`)."""
    collides = not (model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT) and bool(
        np.any(model.geom_contype) and np.any(model.geom_conaffinity)
    )
    ball_or_free_limits = np.any(
        model.jnt_limited.astype(bool)
        & ~np.isin(model.jnt_type, (mujoco.mjtJoint.mjJNT_SLIDE, mujoco.mjtJoint.mjJNT_HINGE))
    )
    sources = {
        "contacts": collides,
        "friction loss": bool(np.any(model.dof_frictionloss > 0)),
        "equality constraints": model.neq > 0,
        "tendon limits": bool(np.any(model.tendon_limited)),
        "ball-joint limits": bool(ball_or_free_limits),
    }
    found = [name for name, present in sources.items() if present]
    if found:
        raise ValueError(
            f"RolloutVecEnv steps models whose only constraints are slide and hinge joint limits; {env_id!r} has "
            f"{', '.join(found)}, for which mujoco.rollout cannot carry the solver's warm start between control steps"
        )


def make_rollout_vec_env(
    env_id: str,
    n_envs: int = 1,
    seed: int | None = None,
    n_threads: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    monitor_dir: str | None = None,
    monitor_kwargs: dict[str, Any] | None = None,
) -> VecMonitor:
    """
    The batched counterpart of SB3's ``make_vec_env``: a :class:`RolloutVecEnv` under a ``VecMonitor``, seeded
    as ``make_vec_env`` seeds (sub-env ``i`` gets ``seed + i`` at the first reset).

    :param env_id: a registered MuJoCo env implementing ``BatchTask``
    :param n_envs: number of sub-envs
    :param seed: seed of the first reset, or None
    :param n_threads: threads of the rollout pool (default: none, the calling thread; see :class:`RolloutVecEnv`)
    :param env_kwargs: keyword arguments of ``gym.make`` for every sub-env
    :param monitor_dir: folder of the ``VecMonitor`` log file, or None for no file
    :param monitor_kwargs: keyword arguments of ``VecMonitor`` (e.g. ``info_keywords``)
    :return: the vector env, with Monitor-style ``info["episode"]`` at every episode end
    """
    venv = RolloutVecEnv(env_id, n_envs, n_threads=n_threads, env_kwargs=env_kwargs)
    if seed is not None:
        venv.seed(seed)
        venv.action_space.seed(seed)
    filename = None if monitor_dir is None else os.path.join(monitor_dir, "rollout")
    if monitor_dir is not None:
        os.makedirs(monitor_dir, exist_ok=True)
    return VecMonitor(venv, filename=filename, **(monitor_kwargs or {}))


class RolloutVectorEnv(VectorEnv):
    """
    :class:`RolloutVecEnv` through gymnasium's ``VectorEnv`` API: what ``gym.make_vec(env_id, num_envs,
    vectorization_mode="vector_entry_point")`` returns for the project's MuJoCo envs.

    Sub-envs reset in the step that ends their episode (``AutoresetMode.SAME_STEP``): the returned
    observation starts the next episode, and ``infos["final_obs"]`` / ``infos["final_info"]`` hold the
    last ones where ``infos["_final_obs"]`` is True. The task's ``info`` entries are arrays over sub-envs.

    :param env_id: a registered MuJoCo env implementing ``BatchTask``
    :param num_envs: number of sub-envs
    :param n_threads: threads of the rollout pool (default: none, the calling thread; see :class:`RolloutVecEnv`)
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
        for index in range(self.num_envs):
            observations[index], _ = self.vec_env._reset_sub_env(index, seeds[index], options)
        return observations, {}

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        observations, rewards, terminated, truncated, columns = self.vec_env.step_arrays(actions)
        done = terminated | truncated
        # As gymnasium's SAME_STEP vector envs: a finished sub-env's step info moves to final_info, and its
        # top-level info is that of the reset (empty).
        infos = _masked(columns, ~done)
        if done.any():
            final_obs = np.full(self.num_envs, None, dtype=object)
            for index in np.flatnonzero(done):
                final_obs[index] = observations[index].copy()
                observations[index], _ = self.vec_env._reset_sub_env(index)
            infos.update(final_obs=final_obs, _final_obs=done, final_info=_masked(columns, done), _final_info=done)
        return observations, rewards, terminated, truncated, infos

    def render(self) -> tuple[Any, ...] | None:
        return tuple(self.vec_env.get_images())

    def close_extras(self, **kwargs: Any) -> None:
        self.vec_env.close()


def _masked(columns: dict[str, np.ndarray], present: np.ndarray) -> dict[str, Any]:
    """Per-key arrays over sub-envs as gymnasium's vector ``infos`` hold them, each with its ``_key`` mask."""
    if not present.any():
        return {}
    infos: dict[str, Any] = {}
    for key, column in columns.items():
        infos[key], infos[f"_{key}"] = column, present
    return infos
