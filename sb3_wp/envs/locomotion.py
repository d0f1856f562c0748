r"""
Gymnasium's MuJoCo locomotion tasks (v5) written once for arrays of sub-envs.

``Swimmer-v5``, ``Hopper-v5``, ``HalfCheetah-v5``, ``Walker2d-v5`` and ``Ant-v5`` stay gymnasium's envs: their
models, action and observation spaces, starting states and time limits are gymnasium's, and a batch env runs
their physics. What a step makes of the physics (observation, reward and its terms, ``terminated`` and the
step's ``info``) is computed here for ``B`` sub-envs at once, with the numpy operations gymnasium's envs use
for one, in the same order, so that each sub-env's results equal ``gym.make(env_id)``'s bit for bit under the
same seed and actions. Where gymnasium's order decides a rounding, the batched form keeps it:

* the control cost is ``w * np.sum(np.square(action))`` row by row, in the action's own dtype (a float32 action
  gives a float32 cost, as in gymnasium);
* ``distance_from_origin`` is ``np.linalg.norm(xy, ord=2)`` of a 2-vector, which numpy computes as
  ``sqrt(xy.dot(xy))`` (BLAS); ``np.vecdot`` runs the same dot per row, whereas ``np.hypot`` or
  ``np.sqrt(x * x + y * y)`` round differently;
* velocities are ``(after - before) / dt`` with ``dt = timestep * frame_skip``;
* Ant's contact forces are ``data.cfrc_ext`` after ``mj_rnePostConstraint`` following the step, as gymnasium's
  ``do_simulation`` leaves them, and its forward velocity is that of the main body's ``xpos``, which ``mj_step``
  leaves one physics step behind ``qpos``.

Keyword arguments are those of the gymnasium env's ``__init__`` (same names, same defaults, read from its
signature), plus ``MujocoEnv``'s rendering ones and ``gym.make``'s own; any other name, or a value of the wrong
type, is refused by name before anything is built. No argument is refused for want of exactness: every argument
these envs take is reproduced. Gymnasium's other MuJoCo envs (``Humanoid``, ``Reacher``, the pendulums, the v4
versions, ...) have no batch task, and :func:`~sb3_wp.envs.make_batch_vec_env` refuses them by name.

:data:`LOCOMOTION_TASKS` maps each env id to its task class, which :mod:`sb3_wp.envs` registers with
:func:`~sb3_wp.envs.mujoco_batch.register_batch_task` (``factory(model, **env_kwargs)``).
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from typing import Any, ClassVar

import mujoco
import numpy as np
from gymnasium.envs.mujoco import MujocoEnv
from gymnasium.envs.mujoco.ant_v5 import AntEnv
from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv
from gymnasium.envs.mujoco.hopper_v5 import HopperEnv
from gymnasium.envs.mujoco.swimmer_v5 import SwimmerEnv
from gymnasium.envs.mujoco.walker2d_v5 import Walker2dEnv

from sb3_wp.envs.mujoco_batch import PhysicsStep, TaskStep

#: ``MujocoEnv`` arguments the locomotion envs pass through ``**kwargs``: rendering only, no part of the task.
RENDERING_KWARGS = ("render_mode", "width", "height", "camera_id", "camera_name", "max_geom", "visual_options")
#: ``gym.make``'s own arguments, which reach the batch env through the same ``env_kwargs`` and are no part of the task.
MAKE_KWARGS = ("max_episode_steps", "disable_env_checker")


class LocomotionTask:
    """
    The task of a gymnasium v5 locomotion env for ``B`` sub-envs at once, as a
    :class:`~sb3_wp.envs.mujoco_batch.BatchTask`: forward reward minus control cost (the subclasses add the
    healthy reward, the contact cost and the episode end).

    Array arguments are per sub-env along their first axis: the step's ``actions`` ``(B, nu)`` in the dtype the
    caller stepped with, physics fields by ``MjData`` name (those of :attr:`step_fields`) as the sub-env's
    ``MjData`` holds them, ``before`` at the start of the step and ``after`` once gymnasium's ``do_simulation``
    has run (``frame_skip`` calls of ``mj_step``, then ``mj_rnePostConstraint``). Starting states are the gymnasium
    env's own ``reset`` (its draws from ``np_random``); the task keeps no state of its own.

    :param model: the env's compiled model (gymnasium's, for the given ``xml_file``)
    :param env_kwargs: keyword arguments of ``gym.make(env_id, ...)``
    """

    env_id: ClassVar[str]
    env_class: ClassVar[type[MujocoEnv]]
    #: Leading ``qpos`` entries (the root's world position) that ``exclude_current_positions_from_observation``
    #: leaves out of the observation.
    skipped_positions: ClassVar[int]
    #: ``qpos`` columns whose change over a step gives the forward (and, if two, the sideways) velocity.
    tracked_positions: ClassVar[slice]

    #: Fields of the batch's physics the task reads at the start and the end of a step (BatchTask).
    step_fields: ClassVar[tuple[str, ...]] = ("qpos", "qvel")
    #: No field between the physics steps of a control step (BatchTask).
    substep_fields: ClassVar[tuple[str, ...]] = ()

    def __init__(self, model: mujoco.MjModel, **env_kwargs: Any) -> None:
        #: The env's arguments, gymnasium's defaults where not given, each as given (its type decides roundings).
        self.parameters = self.env_parameters(env_kwargs)
        self.model = model
        self.frame_skip = self.parameters["frame_skip"]
        #: Seconds per control step, as ``MujocoEnv.dt`` computes it.
        self.dt = model.opt.timestep * self.frame_skip
        self.init_qpos = model.qpos0.copy()

    @classmethod
    def env_parameters(cls, env_kwargs: Mapping[str, Any]) -> dict[str, Any]:
        """
        Check the keyword arguments of ``gym.make(env_id, ...)`` before anything is built.

        :param env_kwargs: the keyword arguments
        :return: the env's task arguments, gymnasium's defaults where not given
        :raises ValueError: naming an argument the env does not take, or one of the wrong type
        """
        defaults = task_parameters(cls.env_class)
        unknown = sorted(set(env_kwargs) - set(defaults) - set(RENDERING_KWARGS) - set(MAKE_KWARGS))
        if unknown:
            raise ValueError(
                f"env_kwargs: {cls.env_id} takes no argument {', '.join(map(repr, unknown))}; it takes "
                f"{', '.join(sorted(defaults))}, the rendering arguments {', '.join(RENDERING_KWARGS)} and "
                f"gym.make's {', '.join(MAKE_KWARGS)}"
            )
        parameters = {**defaults, **{key: env_kwargs[key] for key in defaults if key in env_kwargs}}
        frame_skip = parameters["frame_skip"]
        if isinstance(frame_skip, bool) or not isinstance(frame_skip, (int, np.integer)) or frame_skip < 1:
            raise ValueError(f"env_kwargs: frame_skip must be an integer >= 1, got {frame_skip!r}")
        for name, value in parameters.items():
            if name.endswith(("_weight", "_reward", "_noise_scale")):
                _check_real(name, value)
            elif name.endswith("_range"):
                if not (isinstance(value, (tuple, list)) and len(value) == 2):
                    raise ValueError(f"env_kwargs: {name} must be a pair (low, high) of numbers, got {value!r}")
                for bound in value:
                    _check_real(name, bound)
            elif name.startswith(("exclude_", "include_", "terminate_")) and not isinstance(value, (bool, np.bool_)):
                raise ValueError(f"env_kwargs: {name} must be a bool, got {value!r}")
        return parameters

    # The task, for B sub-envs (sb3_wp.envs.mujoco_batch.BatchTask).

    def initial_task_state(self) -> np.ndarray:
        """:return: no state: gymnasium's locomotion tasks depend on the physics alone"""
        return np.zeros(0)

    def batch_controls(self, actions: np.ndarray) -> np.ndarray:
        """:return: the actions as float64 controls, unclipped, as gymnasium writes them (MuJoCo clamps them)"""
        return np.asarray(actions, dtype=np.float64).reshape(len(actions), self.model.nu)

    def batch_observations(self, physics: Mapping[str, np.ndarray], task_state: np.ndarray) -> np.ndarray:
        """:return: the observations, shape ``(B, observation_size)``, float64"""
        position = physics["qpos"]
        if self.parameters["exclude_current_positions_from_observation"]:
            position = position[:, self.skipped_positions :]
        return np.concatenate((position, self.observed_velocities(physics["qvel"])), axis=1)

    def observed_velocities(self, qvel: np.ndarray) -> np.ndarray:
        """:return: the velocities as the observation holds them"""
        return qvel

    def position_infos(self, qpos: np.ndarray) -> dict[str, np.ndarray]:
        """
        :return: the position entries of the env's ``info`` (in its key order), copies: the batch env may overwrite
            the physics arrays (a reset) while the step's ``info`` is still read
        """
        return {"x_position": qpos[:, 0].copy()}

    def tracked_position(self, physics: Mapping[str, np.ndarray]) -> np.ndarray:
        """:return: the positions whose change gives the velocities, shape ``(B, 1)`` (x) or ``(B, 2)`` (x, y)"""
        return physics["qpos"][:, self.tracked_positions]

    def control_cost(self, actions: np.ndarray) -> np.ndarray:
        """:return: ``ctrl_cost_weight * sum(action²)`` per sub-env, in the actions' dtype as gymnasium's"""
        return self.parameters["ctrl_cost_weight"] * np.sum(np.square(actions), axis=1)

    def is_healthy(self, physics: Mapping[str, np.ndarray]) -> np.ndarray | None:
        """:return: whether each sub-env is healthy after the step, or None for a task without a healthy state"""
        return None

    def batch_task_step(self, step: PhysicsStep, task_state: np.ndarray) -> TaskStep:
        """:return: rewards, ``terminated`` and the step's ``info`` entries in the env's key order; never truncated"""
        velocity = (self.tracked_position(step.after) - self.tracked_position(step.before)) / self.dt
        healthy = self.is_healthy(step.after)
        rewards, reward_infos = self.rewards(velocity[:, 0], step.actions, healthy, step.after)
        never = np.zeros(len(rewards), dtype=bool)
        terminated = never if healthy is None or not self.parameters["terminate_when_unhealthy"] else ~healthy
        infos = {**self.step_infos(step.after["qpos"], velocity), **reward_infos}
        return TaskStep(rewards, terminated, never, infos, task_state)

    def rewards(
        self,
        x_velocity: np.ndarray,
        actions: np.ndarray,
        healthy: np.ndarray | None,
        after: Mapping[str, np.ndarray],
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """:return: the rewards and their terms (``info``'s ``reward_*`` entries), as the env's ``_get_rew``"""
        forward_reward = self.parameters["forward_reward_weight"] * x_velocity
        ctrl_cost = self.control_cost(actions)
        return forward_reward - ctrl_cost, {"reward_forward": forward_reward, "reward_ctrl": -ctrl_cost}

    def step_infos(self, qpos: np.ndarray, velocity: np.ndarray) -> dict[str, np.ndarray]:
        """:return: the entries of the step's ``info`` before the reward terms"""
        return {**self.position_infos(qpos), "x_velocity": velocity[:, 0]}


class _PlanarTask(LocomotionTask):
    """Tasks that track the root's x and y: their ``info`` holds y and the distance from the origin too."""

    skipped_positions = 2
    tracked_positions = slice(0, 2)

    def position_infos(self, qpos: np.ndarray) -> dict[str, np.ndarray]:
        x_position, y_position = qpos[:, 0].copy(), qpos[:, 1].copy()
        return {"x_position": x_position, "y_position": y_position, "distance_from_origin": distance(qpos[:, 0:2])}

    def step_infos(self, qpos: np.ndarray, velocity: np.ndarray) -> dict[str, np.ndarray]:
        return {**self.position_infos(qpos), "x_velocity": velocity[:, 0], "y_velocity": velocity[:, 1]}


class SwimmerTask(_PlanarTask):
    """``Swimmer-v5``: forward velocity of the tip minus control cost; no termination."""

    env_id = "Swimmer-v5"
    env_class = SwimmerEnv


class HalfCheetahTask(LocomotionTask):
    """``HalfCheetah-v5``: forward velocity of the root minus control cost; no termination."""

    env_id = "HalfCheetah-v5"
    env_class = HalfCheetahEnv
    skipped_positions = 1
    tracked_positions = slice(0, 1)


class _UprightWalkerTask(LocomotionTask):
    """
    Hopper and Walker2d: forward velocity plus a healthy reward minus control cost; unhealthy (the torso's height
    or angle out of range) ends the episode unless ``terminate_when_unhealthy=False``. Observed velocities are
    clipped to ``[-10, 10]``.
    """

    skipped_positions = 1
    tracked_positions = slice(0, 1)

    def observed_velocities(self, qvel: np.ndarray) -> np.ndarray:
        return np.clip(qvel, -10, 10)

    def position_infos(self, qpos: np.ndarray) -> dict[str, np.ndarray]:
        return {"x_position": qpos[:, 0].copy(), "z_distance_from_origin": qpos[:, 1] - self.init_qpos[1]}

    def is_healthy(self, physics: Mapping[str, np.ndarray]) -> np.ndarray:
        z, angle = physics["qpos"][:, 1], physics["qpos"][:, 2]
        min_z, max_z = self.parameters["healthy_z_range"]
        min_angle, max_angle = self.parameters["healthy_angle_range"]
        return (min_z < z) & (z < max_z) & (min_angle < angle) & (angle < max_angle)

    def rewards(
        self,
        x_velocity: np.ndarray,
        actions: np.ndarray,
        healthy: np.ndarray | None,
        after: Mapping[str, np.ndarray],
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        forward_reward = self.parameters["forward_reward_weight"] * x_velocity
        healthy_reward = healthy * self.parameters["healthy_reward"]
        ctrl_cost = self.control_cost(actions)
        rewards = (forward_reward + healthy_reward) - ctrl_cost
        return rewards, {"reward_forward": forward_reward, "reward_ctrl": -ctrl_cost, "reward_survive": healthy_reward}


class HopperTask(_UprightWalkerTask):
    """``Hopper-v5``; healthy also needs every state entry but x and z within ``healthy_state_range``."""

    env_id = "Hopper-v5"
    env_class = HopperEnv

    def is_healthy(self, physics: Mapping[str, np.ndarray]) -> np.ndarray:
        # gymnasium's state_vector()[2:]: qpos without x and z, then qvel
        state = np.concatenate((physics["qpos"][:, 2:], physics["qvel"]), axis=1)
        min_state, max_state = self.parameters["healthy_state_range"]
        healthy_state = np.all((min_state < state) & (state < max_state), axis=1)
        return healthy_state & super().is_healthy(physics)


class Walker2dTask(_UprightWalkerTask):
    """``Walker2d-v5``."""

    env_id = "Walker2d-v5"
    env_class = Walker2dEnv


class AntTask(_PlanarTask):
    """
    ``Ant-v5``: forward velocity of the main body plus a healthy reward minus control and contact costs; a torso
    height outside ``healthy_z_range`` or a non-finite state ends the episode unless
    ``terminate_when_unhealthy=False``. The observation ends with the clipped external forces on every body but
    the world (``include_cfrc_ext_in_observation``).
    """

    env_id = "Ant-v5"
    env_class = AntEnv
    step_fields = ("qpos", "qvel", "xpos", "cfrc_ext")

    def __init__(self, model: mujoco.MjModel, **env_kwargs: Any) -> None:
        super().__init__(model, **env_kwargs)
        main_body = self.parameters["main_body"]
        try:
            #: Index of the body whose horizontal velocity is rewarded (``main_body``, an index or a name).
            self.main_body = model.body(main_body).id
        except (KeyError, IndexError, TypeError) as error:
            raise ValueError(
                f"env_kwargs: main_body must be a body index in [0, {model.nbody}) or a body name of the model, "
                f"got {main_body!r}"
            ) from error

    def batch_observations(self, physics: Mapping[str, np.ndarray], task_state: np.ndarray) -> np.ndarray:
        observations = super().batch_observations(physics, task_state)
        if not self.parameters["include_cfrc_ext_in_observation"]:
            return observations
        contact_forces = self.contact_forces(physics["cfrc_ext"])[:, 1:].reshape(len(observations), -1)
        return np.concatenate((observations, contact_forces), axis=1)

    def contact_forces(self, cfrc_ext: np.ndarray) -> np.ndarray:
        """:return: the external forces on the bodies, ``(B, nbody, 6)``, clipped to ``contact_force_range``"""
        min_value, max_value = self.parameters["contact_force_range"]
        return np.clip(cfrc_ext, min_value, max_value)

    def tracked_position(self, physics: Mapping[str, np.ndarray]) -> np.ndarray:
        return physics["xpos"][:, self.main_body, :2]

    def is_healthy(self, physics: Mapping[str, np.ndarray]) -> np.ndarray:
        qpos, qvel = physics["qpos"], physics["qvel"]
        min_z, max_z = self.parameters["healthy_z_range"]
        finite = np.all(np.isfinite(qpos), axis=1) & np.all(np.isfinite(qvel), axis=1)
        return finite & (min_z <= qpos[:, 2]) & (qpos[:, 2] <= max_z)

    def rewards(
        self,
        x_velocity: np.ndarray,
        actions: np.ndarray,
        healthy: np.ndarray | None,
        after: Mapping[str, np.ndarray],
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        forward_reward = x_velocity * self.parameters["forward_reward_weight"]
        healthy_reward = healthy * self.parameters["healthy_reward"]
        ctrl_cost = self.control_cost(actions)
        squared_forces = np.square(self.contact_forces(after["cfrc_ext"]))
        # One sum over all bodies' six components, as gymnasium's np.sum over the (nbody, 6) array.
        contact_cost = self.parameters["contact_cost_weight"] * np.sum(
            squared_forces.reshape(len(squared_forces), -1), axis=1
        )
        rewards = (forward_reward + healthy_reward) - (ctrl_cost + contact_cost)
        return rewards, {
            "reward_forward": forward_reward,
            "reward_ctrl": -ctrl_cost,
            "reward_contact": -contact_cost,
            "reward_survive": healthy_reward,
        }


#: The batch task of each supported gymnasium env id.
LOCOMOTION_TASKS: dict[str, type[LocomotionTask]] = {
    task.env_id: task for task in (SwimmerTask, HopperTask, HalfCheetahTask, Walker2dTask, AntTask)
}


def task_parameters(env_class: type[MujocoEnv]) -> dict[str, Any]:
    """:return: the arguments of a gymnasium env's ``__init__`` with their defaults (``xml_file`` included)"""
    signature = inspect.signature(env_class.__init__)
    return {
        name: parameter.default
        for name, parameter in signature.parameters.items()
        if name != "self" and parameter.kind is not inspect.Parameter.VAR_KEYWORD
    }


def distance(xy: np.ndarray) -> np.ndarray:
    """:return: ``np.linalg.norm(row, ord=2)`` of each row of ``xy`` ``(B, 2)``, bit for bit (see the module)"""
    return np.sqrt(np.vecdot(xy, xy))


def _check_real(name: str, value: Any) -> None:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"env_kwargs: {name} must be a real number, got {value!r}")
