r"""Cart-pole swing-up in MuJoCo: the paper's Fig. 2, on the cart-pole of Tedrake's Underactuated notes."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar

import mujoco
import numba
import numpy as np
from gymnasium import spaces, utils
from gymnasium.envs.mujoco import MujocoEnv

from sb3_wp.envs.mujoco_batch import PhysicsStep, TaskStep, instability_count

DEFAULT_XML = str(Path(__file__).parent / "assets" / "cartpole_swingup.xml")

DEFAULT_CAMERA_CONFIG: dict[str, Any] = {"distance": 4.8, "elevation": 0.0, "azimuth": 90.0, "lookat": [0.0, 0.0, 0.1]}


@numba.njit(cache=True)
def touching_stop(cart_positions: np.ndarray | float, stop_position: float) -> np.ndarray:
    """
    Whether the cart is pressed into an end stop (the slider's joint limit is active there).

    A compiled function of arrays or numbers, so that one state, a batch of states or the physics steps of a
    rollout are checked alike, the task's compiled step (:func:`batch_task_terms`) included.

    :param cart_positions: cart positions ``x`` (m), any shape
    :param stop_position: the stops' distance from the centre of the track (m)
    :return: booleans of the same shape, True where ``|x| >= stop_position``
    """
    return np.abs(cart_positions) >= stop_position


@numba.njit(cache=True)
def batch_task_terms(
    x: np.ndarray,
    theta: np.ndarray,
    control: np.ndarray,
    upright_steps: np.ndarray,
    cart_substeps: np.ndarray,
    stop_position: float,
    dt: float,
    angle_cost_weight: float,
    position_cost_weight: float,
    control_cost_weight: float,
    upright_tolerance: float,
    success_steps: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    The cart-pole's task for ``B`` sub-envs, compiled: what a control step earns and how the task state moves on
    (see :class:`CartPoleSwingUpEnv`, whose single env and batch both call it).

    :param x: cart positions after the step, ``(B,)``
    :param theta: pole angles after the step, unwrapped, ``(B,)``
    :param control: the applied controls, in [-1, 1], ``(B,)``
    :param upright_steps: control steps spent upright in a row before the step, ``(B,)``
    :param cart_substeps: cart positions after each physics step of the control step, ``(B, frame_skip)``
    :param stop_position: the end stops' distance from the centre of the track
    :param dt: the control step (s)
    :param angle_cost_weight: ``w_θ``
    :param position_cost_weight: ``w_x``
    :param control_cost_weight: ``w_u``
    :param upright_tolerance: largest angle from upright that counts as upright
    :param success_steps: control steps upright in a row that count as a success
    :return: the rewards and the angle, position and control cost terms, rows of shape ``(4, B)``; the new upright
        counts, ``(B,)``; ``is_success`` and whether the cart touched a stop during the step, rows of ``(2, B)``
        (three arrays rather than seven: handing each array back to Python has a cost)
    """
    n_envs = len(x)
    terms = np.empty((4, n_envs))
    new_upright_steps = np.empty(n_envs, dtype=np.int64)
    flags = np.zeros((2, n_envs), dtype=np.bool_)
    for env in range(n_envs):
        angle_error = theta[env] % (2 * np.pi) - np.pi
        cost_angle = angle_cost_weight * (angle_error * angle_error) * dt
        cost_position = position_cost_weight * (x[env] * x[env]) * dt
        cost_control = control_cost_weight * (control[env] * control[env]) * dt
        terms[:, env] = -(cost_angle + cost_position + cost_control), cost_angle, cost_position, cost_control
        # A count that restarts at 0 whenever the pole leaves the upright band.
        new_upright_steps[env] = upright_steps[env] + 1 if abs(angle_error) <= upright_tolerance else 0
        flags[0, env] = new_upright_steps[env] >= success_steps
        for frame in range(cart_substeps.shape[1]):
            flags[1, env] |= touching_stop(cart_substeps[env, frame], stop_position)
    return terms, new_upright_steps, flags


@numba.njit(cache=True)
def clipped_controls(actions: np.ndarray) -> np.ndarray:
    """
    :param actions: shape ``(B, 1)``, of any real dtype
    :return: the actions as float64 controls clipped to [-1, 1] (``np.clip``'s definition, NaN kept), ``(B, 1)``
    """
    controls = np.empty((len(actions), 1))
    for env in range(len(actions)):
        control = np.float64(actions[env, 0])
        if control < -1.0:
            control = -1.0
        if control > 1.0:
            control = 1.0
        controls[env, 0] = control
    return controls


@numba.njit(cache=True)
def wrapped_observations(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """
    :param qpos: ``(x, θ)`` per sub-env, ``(B, 2)``
    :param qvel: ``(ẋ, θ̇)`` per sub-env, ``(B, 2)``
    :return: ``(x, θ, ẋ, θ̇)`` per sub-env with ``θ`` wrapped to ``[0, 2π)`` (as numpy's remainder), ``(B, 4)``
    """
    observations = np.empty((len(qpos), 4))
    for env in range(len(qpos)):
        observations[env, 0] = qpos[env, 0]
        observations[env, 1] = qpos[env, 1] % (2 * np.pi)
        observations[env, 2] = qvel[env, 0]
        observations[env, 3] = qvel[env, 1]
    return observations


class CartPolePhysics:
    """
    Named accessors to the cart-pole's MuJoCo state (the physics side; the task lives in the env).

    :param model: the compiled cart-pole model
    :param data: its simulation data
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self.model = model
        self.data = data

    def cart_position(self) -> float:
        """Cart position ``x`` along the track (m)."""
        return float(self.data.qpos[0])

    def pole_angle(self) -> float:
        """Pole angle ``θ`` from the downward vertical (rad), wrapped to ``[0, 2π)``: ``π`` is upright."""
        return float(self.data.qpos[1] % (2 * np.pi))

    def angle_from_upright(self) -> float:
        """Signed angle between the pole and the upward vertical (rad), in ``[-π, π)``."""
        return float(self.data.qpos[1] % (2 * np.pi) - np.pi)

    def stop_position(self) -> float:
        """Distance of the end stops from the centre of the track (m): the slider's joint limit."""
        return float(self.model.jnt_range[0, 1])

    def state(self) -> np.ndarray:
        """A copy of ``(x, θ, ẋ, θ̇)``, with ``θ`` wrapped as in :meth:`pole_angle`."""
        state = np.concatenate([self.data.qpos, self.data.qvel])
        state[1] = self.pole_angle()
        return state

    def instability_count(self) -> int:
        """How often MuJoCo found a bad position, velocity or acceleration since the last reset."""
        return instability_count(self.data)


class CartPoleSwingUpEnv(MujocoEnv, utils.EzPickle):
    r"""
    ## Description

    The cart-pole swing-up of Roberts & Tedrake (2008, Fig. 2), with the cart-pole of Tedrake's
    *Underactuated Robotics* notes: a cart of mass ``m_c = 10 kg`` slides without friction on a
    track, and a point mass ``m_p = 1 kg`` hangs from it on a massless rod of length ``l = 0.5 m``
    (``g = 9.81 m/s²``). A horizontal force on the cart must swing the pole up from hanging at rest
    and balance it upright. The dynamics are the textbook equations of motion, with ``θ = 0`` hanging
    down and ``f`` the force:

    .. math::

        (m_c + m_p)\ddot x + m_p l \ddot\theta \cos\theta - m_p l \dot\theta^2 \sin\theta = f

        m_p l \ddot x \cos\theta + m_p l^2 \ddot\theta + m_p g l \sin\theta = 0

    MuJoCo integrates them with RK4 at a 0.01 s step; the agent acts at 50 Hz (``frame_skip = 2``).
    The track ends in stops at ``x = ±2 m`` (a joint limit): the cart cannot leave the track.

    ## Action Space

    ``Box(-1, 1, (1,), float32)``, scaled to the force limit:

    | Num | Action | Control Min | Control Max | Name (in XML) | Joint | Type (Unit) |
    |-----|--------|-------------|-------------|---------------|-------|-------------|
    | 0 | force on the cart ÷ `force_limit` | -1 | 1 | force | slider | force (N) = action × `force_limit` |

    ## Observation Space

    ``Box(4,)``, float64:

    | Num | Observation | Min | Max | Name (in XML) | Joint | Type (Unit) |
    |-----|-------------|-----|-----|---------------|-------|-------------|
    | 0 | cart position ``x`` | -Inf | Inf | slider | slide | position (m) |
    | 1 | pole angle ``θ`` from hanging, in ``[0, 2π)``: ``π`` is upright | 0 | 2π | hinge | hinge | angle (rad) |
    | 2 | cart velocity ``ẋ`` | -Inf | Inf | slider | slide | velocity (m/s) |
    | 3 | pole angular velocity ``θ̇`` | -Inf | Inf | hinge | hinge | angular velocity (rad/s) |

    The wrap puts the target in the middle of the range and the discontinuity at hanging down.
    Agents that prefer a continuous encoding can map ``θ`` to ``(cos θ, sin θ)`` with an observation wrapper.

    The velocities are unbounded (nothing in the physics bounds them), so the env declares the region
    a grid policy should cover in the attribute ``observation_grid``: ``low = (-2, 0, -4, -10)``,
    ``high = (2, 2π, 4, 10)``, ``periodic = (False, True, False, False)`` — the track between its stops,
    every angle (wrapping), and the velocities a swing-up reaches (the pole passes upright at ≈ 8.9 rad/s
    when it swings through from hanging at rest). ``WeightPerturbation`` passes it to
    ``BarycentricPolicy`` as the default grid.

    ## Rewards

    The paper's cost, weighted actuation plus squared distance from upright, integrated over the
    control step ``Δt = 0.02 s``; the reward is its negative:

    .. math::

        r = -\big(w_\theta\, \varphi^2 + w_x\, x^2 + w_u\, u^2\big)\,\Delta t

    with ``φ ∈ [-π, π)`` the angle from upright, ``u ∈ [-1, 1]`` the action and the weights
    ``w_θ`` = `angle_cost_weight`, ``w_x`` = `position_cost_weight`, ``w_u`` = `control_cost_weight`.
    The return of the full 4 s episode is the integral ``-∫ (w_θ φ² + w_x x² + w_u u²) dt``; hanging
    still scores ``-4π² ≈ -39.5``. ``info`` holds the three cost terms (``cost_angle``,
    ``cost_position``, ``cost_control``, each already multiplied by ``Δt``).

    ## Starting State

    Hanging at rest at the centre of the track, ``(x, θ, ẋ, θ̇) = 0``, plus independent uniform noise
    in ``[-reset_noise_scale, reset_noise_scale]`` on each of the four (none by default).

    ## Episode End

    * Truncation: the registered env ``sb3_wp/CartPoleSwingUp-v0`` lasts 200 steps (4 s) through
      gymnasium's ``TimeLimit``.
    * Truncation: if MuJoCo reports an unstable simulation (bad position, velocity or acceleration,
      after which it resets its state), the episode is truncated and ``info["physics_unstable"]`` is
      True.
    * There is no termination: the end stops keep the cart on the track.

    ``info["touching_stop"]`` is True if the cart was pressed into an end stop (``|x| >= 2 m``) at any physics
    step of the control step. In this version the stops are part of the task: a policy may push against
    them (``sb3_wp/CartPoleSwingUp-v1`` ends the episode there instead).

    ## Batched stepping

    The task (observation, reward, cost terms, success, truncation) is written once for arrays of sub-envs
    (:class:`~sb3_wp.envs.mujoco_batch.BatchTask`): :meth:`step` runs it on one, and
    :class:`~sb3_wp.envs.RolloutVecEnv` (``gym.make_vec(..., vectorization_mode="vector_entry_point")``)
    on all sub-envs after one call of a ``mujoco.batch.Batch``, with the same results bit for bit.

    ``info["is_success"]`` is True once the pole has been within `upright_tolerance` of upright at every
    control step of the last `success_duration` seconds; at the end of an episode it says whether
    the swing-up succeeded.

    ## Arguments

    | Parameter | Type | Default | Description |
    |-----------|------|---------|-------------|
    | `xml_file` | str | bundled `cartpole_swingup.xml` | path to the MJCF model |
    | `frame_skip` | int | 2 | physics steps per control step (control rate ``1 / (0.01 frame_skip)`` Hz) |
    | `force_limit` | float | 100.0 | force (N) at action ±1 |
    | `angle_cost_weight` | float | 1.0 | ``w_θ`` |
    | `position_cost_weight` | float | 0.1 | ``w_x`` |
    | `control_cost_weight` | float | 0.01 | ``w_u`` |
    | `upright_tolerance` | float | 0.2 | largest ``|φ|`` (rad) that counts as upright |
    | `success_duration` | float | 1.0 | seconds the pole must stay upright for ``is_success`` |
    | `reset_noise_scale` | float | 0.0 | half-width of the uniform noise on the initial state |
    | `render_mode`, ... | | | passed to ``MujocoEnv``; with no display, ``"rgb_array"`` needs ``MUJOCO_GL=egl`` |

    ## Version History

    * v0: initial version.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"]}
    observation_grid: ClassVar[dict[str, list[Any]]] = {
        "low": [-2.0, 0.0, -4.0, -10.0],
        "high": [2.0, 2 * np.pi, 4.0, 10.0],
        "periodic": [False, True, False, False],
    }
    step_fields: ClassVar[tuple[str, ...]] = ("qpos", "qvel")
    #: Cart positions at every physics step, to see a stop touched between two control steps.
    substep_fields: ClassVar[tuple[str, ...]] = ("qpos",)

    def __init__(
        self,
        xml_file: str = DEFAULT_XML,
        frame_skip: int = 2,
        force_limit: float = 100.0,
        angle_cost_weight: float = 1.0,
        position_cost_weight: float = 0.1,
        control_cost_weight: float = 0.01,
        upright_tolerance: float = 0.2,
        success_duration: float = 1.0,
        reset_noise_scale: float = 0.0,
        default_camera_config: dict[str, Any] = DEFAULT_CAMERA_CONFIG,
        **kwargs: Any,
    ) -> None:
        if isinstance(frame_skip, bool) or not isinstance(frame_skip, (int, np.integer)) or frame_skip < 1:
            raise ValueError(f"frame_skip must be an integer >= 1, got {frame_skip!r}")
        _check_number(force_limit, "force_limit", positive=True)
        _check_number(angle_cost_weight, "angle_cost_weight")
        _check_number(position_cost_weight, "position_cost_weight")
        _check_number(control_cost_weight, "control_cost_weight")
        _check_number(upright_tolerance, "upright_tolerance", positive=True)
        _check_number(success_duration, "success_duration", positive=True)
        _check_number(reset_noise_scale, "reset_noise_scale")
        utils.EzPickle.__init__(
            self,
            xml_file,
            frame_skip,
            force_limit,
            angle_cost_weight,
            position_cost_weight,
            control_cost_weight,
            upright_tolerance,
            success_duration,
            reset_noise_scale,
            default_camera_config,
            **kwargs,
        )
        self.force_limit = float(force_limit)
        self.angle_cost_weight = float(angle_cost_weight)
        self.position_cost_weight = float(position_cost_weight)
        self.control_cost_weight = float(control_cost_weight)
        self.upright_tolerance = float(upright_tolerance)
        self.success_duration = float(success_duration)
        self.reset_noise_scale = float(reset_noise_scale)
        observation_space = spaces.Box(
            low=np.array([-np.inf, 0.0, -np.inf, -np.inf]),
            high=np.array([np.inf, 2 * np.pi, np.inf, np.inf]),
            dtype=np.float64,
        )
        MujocoEnv.__init__(
            self,
            xml_file,
            frame_skip,
            observation_space=observation_space,
            default_camera_config=default_camera_config,
            **kwargs,
        )
        self.model.actuator_gear[0, 0] = self.force_limit
        self.physics = CartPolePhysics(self.model, self.data)
        self.metadata = {**self.metadata, "render_fps": int(np.round(1.0 / self.dt))}
        self._success_steps = max(1, int(np.ceil(self.success_duration / self.dt - 1e-9)))
        self._upright_steps = 0  # control steps upright in a row, as initial_task_state says

    def _step_mujoco_simulation(self, ctrl: np.ndarray | float, n_frames: int) -> None:
        # MujocoEnv also runs mj_rnePostConstraint for contact-force sensors; this model has none.
        self.data.ctrl[:] = ctrl
        mujoco.mj_step(self.model, self.data, nstep=n_frames)

    def _advance(self, controls: np.ndarray) -> np.ndarray:
        """
        One control step: the controls set once, then ``frame_skip`` physics steps (as ``mj_step(nstep=frame_skip)``
        does, bitwise, and as the batch env steps).

        :param controls: the controls, from :meth:`batch_controls`
        :return: ``qpos`` after each physics step, shape ``(frame_skip, nq)``, so that a stop touched between
            two control steps is seen
        """
        self.data.ctrl[:] = controls
        substep_qpos = np.empty((self.frame_skip, self.model.nq))
        for frame in range(self.frame_skip):
            mujoco.mj_step(self.model, self.data)
            substep_qpos[frame] = self.data.qpos
        return substep_qpos

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if np.shape(action) != (1,):
            raise ValueError(f"action must have shape (1,), got {np.shape(action)}")
        controls = self.batch_controls(np.asarray(action)[None])
        instabilities = self.physics.instability_count()
        substep_qpos = self._advance(controls[0])
        unstable = self.physics.instability_count() > instabilities
        # The batch's task code on a batch of one.
        qpos = self.data.qpos[None]
        upright_steps = np.array([self._upright_steps])
        rewards, costs, upright_steps, is_success, touching = self.task_terms(
            qpos[:, 0], qpos[:, 1], controls[:, 0], upright_steps, substep_qpos[None, :, 0]
        )
        self._upright_steps = int(upright_steps[0])
        info = {name: float(cost[0]) for name, cost in costs.items()}
        info.update(is_success=bool(is_success[0]), physics_unstable=unstable, touching_stop=bool(touching[0]))
        if self.render_mode == "human":
            self.render()
        # The time limit is gymnasium's TimeLimit (added by `make`); instability truncates here.
        return self._get_obs(), float(rewards[0]), False, unstable, info

    def reset_model(self) -> np.ndarray:
        scale = self.reset_noise_scale
        qpos = self.init_qpos + self.np_random.uniform(low=-scale, high=scale, size=self.model.nq)
        qvel = self.init_qvel + self.np_random.uniform(low=-scale, high=scale, size=self.model.nv)
        self.set_state(qpos, qvel)
        self._upright_steps = 0  # control steps upright in a row, as initial_task_state says
        return self._get_obs()

    def _get_obs(self) -> np.ndarray:
        return self.batch_observations({"qpos": self.data.qpos[None], "qvel": self.data.qvel[None]}, None)[0]

    # The task, for B sub-envs at once (sb3_wp.envs.mujoco_batch.BatchTask).

    def initial_task_state(self) -> np.ndarray:
        """:return: control steps spent upright in a row (0 at the start of an episode)"""
        return np.zeros((), dtype=np.int64)

    def batch_controls(self, actions: np.ndarray) -> np.ndarray:
        """:return: the actions clipped to [-1, 1] as float64 controls, shape ``(B, 1)``"""
        return clipped_controls(actions)

    def batch_observations(self, physics: Mapping[str, np.ndarray], task_state: np.ndarray) -> np.ndarray:
        """:return: ``(x, θ, ẋ, θ̇)`` per sub-env, with ``θ`` wrapped to ``[0, 2π)``"""
        return wrapped_observations(physics["qpos"], physics["qvel"])

    def batch_task_step(self, step: PhysicsStep, task_state: np.ndarray) -> TaskStep:
        """The cost terms, ``is_success``, end-stop contact and the truncation on instability (class docstring)."""
        qpos, controls, unstable = step.after["qpos"], step.controls, step.unstable
        rewards, costs, upright_steps, is_success, touching = self.task_terms(
            qpos[:, 0], qpos[:, 1], controls[:, 0], task_state, step.substeps["qpos"][:, :, 0]
        )
        infos = {**costs, "is_success": is_success, "physics_unstable": unstable, "touching_stop": touching}
        return TaskStep(rewards, np.zeros(len(rewards), dtype=bool), unstable, infos, upright_steps)

    def task_terms(
        self,
        x: np.ndarray,
        theta: np.ndarray,
        control: np.ndarray,
        upright_steps: np.ndarray,
        cart_substeps: np.ndarray,
    ) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray]:
        """
        The task's arithmetic for ``B`` sub-envs (:func:`batch_task_terms` with this env's parameters): what
        :meth:`step` runs on one and :meth:`batch_task_step` on all sub-envs, so both give the same bits.

        :param x: cart positions after the step, ``(B,)``
        :param theta: pole angles after the step, unwrapped, ``(B,)``
        :param control: the applied controls, in [-1, 1], ``(B,)``
        :param upright_steps: control steps spent upright in a row before the step, ``(B,)``
        :param cart_substeps: cart positions after each physics step of the control step, ``(B, frame_skip)``
        :return: rewards, the three cost terms by name, the new upright counts, ``is_success`` and whether the cart
            touched a stop
        """
        (rewards, *cost_terms), upright_steps, (is_success, touching) = batch_task_terms(
            x,
            theta,
            control,
            upright_steps,
            cart_substeps,
            self.physics.stop_position(),
            self.dt,
            self.angle_cost_weight,
            self.position_cost_weight,
            self.control_cost_weight,
            self.upright_tolerance,
            self._success_steps,
        )
        costs = dict(zip(("cost_angle", "cost_position", "cost_control"), cost_terms, strict=True))
        return rewards, costs, upright_steps, is_success, touching


def _check_number(value: Any, name: str, positive: bool = False) -> None:
    accepted = "a finite number > 0" if positive else "a finite number >= 0"
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be {accepted}, got {value!r}")
    if not np.isfinite(value) or value < 0 or (positive and value == 0):
        raise ValueError(f"{name} must be {accepted}, got {value!r}")
