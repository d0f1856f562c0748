r"""A heaving plate in water, free to spin: the system of the paper's Fig. 4, driven by MuJoCo's fluid forces."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar

import mujoco
import mujoco.rollout
import numpy as np
from gymnasium import spaces, utils
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv
from gymnasium.utils import seeding

from sb3_wp.envs.mujoco_batch import PhysicsStep, TaskStep, data_fields

ASSET = Path(__file__).parent / "assets" / "flapping_plate.xml"

DEFAULT_CAMERA_CONFIG = {"distance": 0.7, "elevation": -25.0, "azimuth": 90.0, "lookat": np.zeros(3)}


class FlappingPlateEnv(MujocoEnv, utils.EzPickle):
    r"""
    ## Description

    A thin rigid plate (span 0.3 m, chord 0.08 m, 2 mm aluminium) is heaved up and down in water
    by a position servo and is free to spin in the horizontal plane about a vertical axis through
    its centre: the flapping-wing rig of Vandenberghe, Zhang and Childress (2004) that Roberts and
    Tedrake (2008, Fig. 4) learned to drive efficiently. The task is to choose the heave waveform
    that turns the plate furthest per joule of heave work.

    **Physics.** All hydrodynamic forces come from MuJoCo's ellipsoid fluid model (water:
    density 1000 kg/m³, viscosity 1e-3 Pa·s): blunt and slender drag, angular drag, Kutta lift and
    Magnus lift on each of the plate's four spanwise segments. When the plate already travels
    along its chord at speed ``U`` and heaves at speed ``V``, each segment meets the water at an angle
    of attack ``atan(V / U)``; the Kutta lift, perpendicular to the relative flow, then tilts forward
    and pushes the plate along (the Knoller–Betz effect), in whichever direction it is already
    going. The state with no spin is therefore an unstable equilibrium of the symmetric plate, as in
    the real rig; a small initial spin breaks the symmetry. The bearing's Coulomb friction
    (``frictionloss``) must be overcome by that thrust, which gives a start threshold: below some heave
    amplitude the plate stops, and the efficiency ``displacement / energy`` has an optimum at a
    finite amplitude instead of growing without bound as the amplitude shrinks. The plate's weight is
    carried by the rig (no gravity), so all of the drive's work goes into the water and the moving
    mass. MuJoCo's implicitfast integrator with a 0.5 ms time step keeps the velocity-dependent
    fluid forces stable.

    ## Action Space

    ``Box(-1, 1, (1,), float32)``:

    | Num | Action | Min | Max | Unit |
    |-----|--------|-----|-----|------|
    | 0 | heave target as a fraction of `amplitude` | -1 | 1 | dimensionless |

    The servo target is ``amplitude × action`` metres, held for one control step (``frame_skip``
    physics steps of 0.5 ms) and smoothed by the servo's 10 ms first-order filter.

    ## Observation Space

    ``Box(-inf, inf, (3,), float64)``:

    | Num | Observation | Unit |
    |-----|-------------|------|
    | 0 | ``sin(2π t / heave_period)``, phase of the heave cycle | dimensionless |
    | 1 | ``cos(2π t / heave_period)`` | dimensionless |
    | 2 | spin rate of the plate | rad/s |

    ``t`` counts control steps exactly (``step index × control_dt``), so the phase features of a given
    step are the same in every episode; entries 0 and 1 are the clock an open-loop controller reads
    (see :meth:`clock_observations`).

    ## Rewards

    The rig's figure of merit, paid once at the end of the episode (every other step earns 0):

    .. math:: r = \frac{|\theta(t_\text{end}) - \theta(t_\text{w})|}{\int_{t_\text{w}}^{t_\text{end}} \max(F v, 0)\, dt}

    with ``θ`` the spin angle, ``F`` the heave servo's force and ``v`` the heave velocity. Both are
    measured over a steady window that starts after `warmup_periods` heave periods, ``t_w``, so that
    coasting on the initial spin earns nothing. Negative power (water pushing the plate back) is not
    recovered, as with a real motor. The energy integral is a left Riemann sum over the 0.5 ms physics
    steps. Zero energy input gives reward 0 (not NaN). With evaluation noise on, the reward is this
    ratio times a random measurement factor (see Evaluation Noise). ``info`` holds ``spin_rate``
    (rad/s), ``heave_power`` (W, mean over the step), ``energy`` (J, in the window so far) and
    ``displacement`` (rad, in the window so far), all simulated values without measurement noise; the
    last step's ``info`` also holds ``measurement_factor`` and ``efficiency`` (the reward, noise
    included).

    ## Starting State

    Plate and carriage at rest at zero heave, except for a spin rate drawn uniformly from
    `initial_spin_range` (rad/s) with a random sign: the symmetry breaking of the real rig, seeded
    through ``reset(seed=...)``.

    ## Episode End

    The episode terminates after `n_periods` heave periods (``n_periods × heave_period / control_dt``
    steps): the trial's end is part of the task, since the reward is measured over the trial.

    ## Evaluation Noise

    The rig's trial-to-trial variability is modelled as measurement noise on the score, not as a
    force: the physics is deterministic, and each episode's efficiency is multiplied by one log-normal
    factor ``exp(noise_std · z − noise_std² / 2)``, ``z ~ N(0, 1)``, drawn from the env's generator
    when the episode ends (displacement and energy measured with relative errors; their product is one
    log-normal factor). The factor's mean is 1, so the expected reward is the noise-free efficiency,
    and its relative standard deviation is ``≈ noise_std``. Because the noise only scales the score,
    it cannot create reward: a plate that does not turn scores 0 whatever the draw. (Noise acting on
    the physics, such as a random torque on the spin axis, could: it would turn a plate that barely
    heaves, below the friction threshold, for almost no energy, and pay that trial a huge
    efficiency.) ``noise_std=0`` gives the deterministic system and draws nothing.

    The default, 0.07, puts the reward noise at the size of the learning signal where the paper's
    learning starts: at the smoothed square wave (1.92 rad/J) the efficiency's gradient with respect
    to the five free spline knots has norm ≈ 2.7 rad/J per unit knot value (central differences,
    noise off), so a perturbation of the paper's size ``σ = 0.05`` changes the score by
    ``σ |∇R| ≈ 0.13`` rad/J, 7 % of the score. With ``noise_std = 0.07`` one trial's noise has that
    standard deviation, i.e. the noise-to-signal ratio of the SNR analysis is of order 1: the regime
    in which the sampling distribution's handling of noise matters, without swamping the gradient.

    ## Arguments

    | Parameter | Type | Default | Description |
    |-----------|------|---------|-------------|
    | `amplitude` | float | 0.05 | heave target (m) at ``action = ±1`` |
    | `heave_period` | float | 1.0 | period (s) of the phase features; a whole number of control steps |
    | `n_periods` | int | 6 | episode length in heave periods |
    | `warmup_periods` | int | 2 | periods before the reward window opens, in [0, `n_periods`) |
    | `initial_spin_range` | tuple | (0.4, 0.6) | range (rad/s) of the initial spin's magnitude |
    | `noise_std` | float | 0.07 | standard deviation of the log of the score's measurement factor |
    | `frame_skip` | int | 20 | physics steps per control step (control_dt = 10 ms) |
    | `n_rollout_threads` | int or None | None | threads of :meth:`simulate_actions` (None: all cores) |
    | `render_mode` | str or None | None | ``"human"``, ``"rgb_array"`` or ``"depth_array"`` |
    | `width`, `height` | int | 480 | size of rendered frames |

    ## Version History

    * v0: initial version; evaluation noise is multiplicative measurement noise on the score.
    """

    # render_fps depends on frame_skip, so each instance adds it to its own copy.
    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"]}
    step_fields: ClassVar[tuple[str, ...]] = ("qpos", "qvel")
    #: The heave servo's force and velocity at every physics step, for the energy.
    substep_fields: ClassVar[tuple[str, ...]] = ("sensordata",)

    def __init__(
        self,
        amplitude: float = 0.05,
        heave_period: float = 1.0,
        n_periods: int = 6,
        warmup_periods: int = 2,
        initial_spin_range: tuple[float, float] = (0.4, 0.6),
        noise_std: float = 0.07,
        frame_skip: int = 20,
        n_rollout_threads: int | None = None,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
    ) -> None:
        _check_positive_number(amplitude, "amplitude")
        _check_positive_number(heave_period, "heave_period")
        _check_positive_int(n_periods, "n_periods")
        _check_positive_int(frame_skip, "frame_skip")
        if isinstance(warmup_periods, bool) or not isinstance(warmup_periods, (int, np.integer)):
            raise ValueError(f"warmup_periods must be an integer in [0, n_periods), got {warmup_periods!r}")
        if not 0 <= warmup_periods < n_periods:
            raise ValueError(f"warmup_periods must be in [0, n_periods={n_periods}), got {warmup_periods}")
        spin_range = np.asarray(initial_spin_range, dtype=np.float64)
        if spin_range.shape != (2,) or not np.all(np.isfinite(spin_range)) or not 0 <= spin_range[0] <= spin_range[1]:
            raise ValueError(
                f"initial_spin_range must be (low, high) with 0 <= low <= high, got {initial_spin_range!r}"
            )
        if isinstance(noise_std, bool) or not isinstance(noise_std, (int, float)) or not 0 <= noise_std < np.inf:
            raise ValueError(f"noise_std must be a finite number >= 0, got {noise_std!r}")
        if n_rollout_threads is not None:
            _check_positive_int(n_rollout_threads, "n_rollout_threads")
        utils.EzPickle.__init__(
            self,
            amplitude,
            heave_period,
            n_periods,
            warmup_periods,
            initial_spin_range,
            noise_std,
            frame_skip,
            n_rollout_threads,
            render_mode,
            width,
            height,
        )
        observation_space = spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float64)
        MujocoEnv.__init__(
            self,
            str(ASSET),
            frame_skip,
            observation_space=observation_space,
            render_mode=render_mode,
            width=width,
            height=height,
            default_camera_config=DEFAULT_CAMERA_CONFIG,
        )
        self.metadata = {**type(self).metadata, "render_fps": round(1.0 / self.dt)}
        steps_per_period = heave_period / self.dt
        if abs(steps_per_period - round(steps_per_period)) > 1e-9:
            raise ValueError(
                f"heave_period must be a whole number of control steps of {self.dt} s, got {heave_period!r}"
            )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.amplitude = float(amplitude)
        self.heave_period = float(heave_period)
        self.steps_per_period = round(steps_per_period)
        self.episode_steps = n_periods * self.steps_per_period
        self.warmup_steps = warmup_periods * self.steps_per_period
        phase = 2.0 * np.pi * np.arange(self.steps_per_period) / self.steps_per_period
        self._clock_table = np.stack([np.sin(phase), np.cos(phase)], axis=1)
        self.initial_spin_range = (float(spin_range[0]), float(spin_range[1]))
        self.noise_std = float(noise_std)
        self.n_rollout_threads = (os.cpu_count() or 1) if n_rollout_threads is None else int(n_rollout_threads)

        self._heave_force = self.model.sensor("heave_force").adr[0]
        self._heave_velocity = self.model.sensor("heave_velocity").adr[0]
        self._spin_angle = self.model.joint("spin").qposadr[0]
        self._spin_rate = self.model.joint("spin").dofadr[0]
        self._rollout: mujoco.rollout.Rollout | None = None
        self._rollout_data: list[mujoco.MjData] = []
        self._task_state = self.initial_task_state()

    # Physics: what the rig measures.

    def spin_angle(self) -> float:
        """:return: the plate's spin angle (rad), unwrapped"""
        return float(self.data.qpos[self._spin_angle])

    def spin_rate(self) -> float:
        """:return: the plate's spin rate (rad/s)"""
        return float(self.data.qvel[self._spin_rate])

    def heave_power(self) -> float:
        """:return: the heave servo's power ``F v`` (W) at the current state"""
        return float(self.data.sensordata[self._heave_force] * self.data.sensordata[self._heave_velocity])

    # Task.

    @property
    def physics_dt(self) -> float:
        return float(self.model.opt.timestep)

    def _clock(self, step_index: int | np.ndarray) -> np.ndarray:
        # One table for every caller: numpy's vectorised sin and cos may differ from the scalar ones
        # in the last bit, and the open-loop path must see exactly the phases step() reports.
        return self._clock_table[np.asarray(step_index) % self.steps_per_period]

    def _get_obs(self) -> np.ndarray:
        return self.batch_observations(data_fields(self.data, self.step_fields), self._task_state[None])[0]

    def clock_observations(self) -> np.ndarray:
        """
        The observations an open-loop controller acts on, one per step of an episode.

        :return: shape ``(episode_steps, 3)``: the phase features of steps ``0 .. episode_steps - 1``
            exactly as :meth:`step` reports them, with the state entry (spin rate) set to 0
        """
        return np.concatenate([self._clock(np.arange(self.episode_steps)), np.zeros((self.episode_steps, 1))], axis=1)

    def _initial_spin(self) -> float:
        low, high = self.initial_spin_range
        magnitude = self.np_random.uniform(low, high)
        return float(magnitude if self.np_random.random() < 0.5 else -magnitude)

    def _measurement_factor(self, generator: np.random.Generator) -> float:
        # One draw per episode, at its end, whatever the score (so the draw order does not depend on
        # the physics); none when the noise is off, so that noise-free episodes leave the generator
        # untouched.
        if self.noise_std == 0:
            return 1.0
        return float(np.exp(self.noise_std * generator.standard_normal() - 0.5 * self.noise_std**2))

    @staticmethod
    def efficiency(displacement: float | np.ndarray, energy: float | np.ndarray) -> float | np.ndarray:
        """
        :param displacement: rotational displacement (rad) over the reward window
        :param energy: heave energy input (J) over the window
        :return: ``|displacement| / energy``, and 0 where no energy went in
        """
        displacement, energy = np.asarray(displacement, dtype=np.float64), np.asarray(energy, dtype=np.float64)
        positive = energy > 0
        ratio = np.abs(displacement) / np.where(positive, energy, 1.0)
        result = np.where(positive, ratio, 0.0)
        return float(result) if result.ndim == 0 else result

    def reset_model(self) -> np.ndarray:
        qvel = self.init_qvel.copy()
        qvel[self._spin_rate] = self._initial_spin()
        self.set_state(self.init_qpos.copy(), qvel)
        self._task_state = self.initial_task_state()
        return self._get_obs()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        actions = np.asarray(action).reshape(1, 1)
        before = data_fields(self.data, self.step_fields)
        controls = self.batch_controls(actions)
        self.data.ctrl[:] = controls[0]
        sensordata = np.empty((1, self.frame_skip, self.model.nsensordata))
        for substep in range(self.frame_skip):
            mujoco.mj_step(self.model, self.data)
            sensordata[0, substep] = self.data.sensordata
        after = data_fields(self.data, self.step_fields)
        step = PhysicsStep(
            actions, controls, before, after, {"sensordata": sensordata}, np.zeros(1, bool), [self.np_random]
        )
        result = self.batch_task_step(step, self._task_state[None])
        self._task_state = result.task_state[0]
        info = {key: values[0].item() for key, values in result.infos.items() if result.info_masks.get(key, [True])[0]}
        if self.render_mode == "human":
            self.render()
        return self._get_obs(), result.rewards[0].item(), bool(result.terminated[0]), False, info

    # The task, for B sub-envs at once (sb3_wp.envs.mujoco_batch.BatchTask).

    def initial_task_state(self) -> np.ndarray:
        """:return: control steps taken, heave energy in the window (J) and the spin angle where the window opens"""
        return np.array([0.0, 0.0, self.init_qpos[self._spin_angle]])

    def batch_controls(self, actions: np.ndarray) -> np.ndarray:
        """:return: the servo targets, ``amplitude × action`` clipped to ``[-1, 1]``, shape ``(B, 1)``"""
        return self.amplitude * np.clip(np.asarray(actions, dtype=np.float64).reshape(len(actions), 1), -1.0, 1.0)

    def batch_observations(self, physics: Mapping[str, np.ndarray], task_state: np.ndarray) -> np.ndarray:
        """:return: the heave phase of the step and the spin rate, shape ``(B, 3)``"""
        clock = self._clock(task_state[:, 0].astype(np.int64))
        return np.concatenate([clock, physics["qvel"][:, self._spin_rate, None]], axis=1)

    def batch_task_step(self, step: PhysicsStep, task_state: np.ndarray) -> TaskStep:
        """The spin, the heave energy in the window and, at the end of the trial, the efficiency (class docstring)."""
        step_index, energy, window_start = task_state[:, 0] + 1, task_state[:, 1], task_state[:, 2]
        sensordata = step.substeps["sensordata"]
        # Sensors are evaluated at the start of each physics step, with that step's control.
        power = sensordata[:, :, self._heave_force] * sensordata[:, :, self._heave_velocity]
        in_window = step_index > self.warmup_steps
        energy = np.where(in_window, energy + self.physics_dt * np.maximum(power, 0.0).sum(axis=1), energy)
        angle = step.after["qpos"][:, self._spin_angle]
        window_start = np.where(step_index == self.warmup_steps, angle, window_start)
        displacement = np.where(in_window, angle - window_start, 0.0)
        terminated = step_index >= self.episode_steps
        factors = np.ones(len(step_index))
        for index in np.flatnonzero(terminated):
            factors[index] = self._measurement_factor(step.generators[index])
        rewards = np.where(terminated, factors * self.efficiency(displacement, energy), 0.0)
        infos = {
            "spin_rate": step.after["qvel"][:, self._spin_rate],
            "heave_power": power.mean(axis=1),
            "energy": energy,
            "displacement": displacement,
            "measurement_factor": factors,
            "efficiency": rewards,
        }
        ends = {"measurement_factor": terminated, "efficiency": terminated}
        task_state = np.stack([step_index, energy, window_start], axis=1)
        return TaskStep(rewards, terminated, np.zeros(len(rewards), bool), infos, task_state, ends)

    # Open-loop simulation in C threads.

    def simulate_actions(
        self, actions: np.ndarray, seed: int | None = None, episode_seeds: Sequence[int] | None = None
    ) -> tuple[np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """
        Simulate whole episodes under given action sequences with ``mujoco.rollout`` (C threads).

        Each sequence is scored exactly as :meth:`step` scores an episode, and the episodes draw
        their random initial spins and measurement factors from this env's generator in the order that
        back-to-back ``reset``/``step`` episodes would: with the same seed, ``simulate_actions`` on
        K sequences gives the returns of K consecutive step-API episodes. The env's own episode
        state is left untouched; its random generator advances.

        :param actions: shape ``(K, episode_steps, 1)`` (or ``(K, episode_steps)``), clipped to [-1, 1]
        :param seed: if given, reseed the generator first, as ``reset(seed=seed)`` does
        :param episode_seeds: if given, one seed per sequence: episode ``i`` draws from a generator
            reseeded with ``episode_seeds[i]``, as an episode started by ``reset(seed=episode_seeds[i])`` would
        :return: the returns ``(K,)``, the final observations ``(K, 3)`` and the final step's ``info`` per episode
        """
        actions = np.asarray(actions, dtype=np.float64)
        if actions.ndim == 2:
            actions = actions[..., None]
        if actions.ndim != 3 or actions.shape[1:] != (self.episode_steps, 1):
            raise ValueError(f"actions must have shape (K, episode_steps={self.episode_steps}, 1), got {actions.shape}")
        if seed is not None:
            self._np_random, self._np_random_seed = seeding.np_random(seed)
        n_episodes = len(actions)
        if episode_seeds is not None and len(episode_seeds) != n_episodes:
            raise ValueError(f"episode_seeds must have one seed per sequence ({n_episodes}), got {len(episode_seeds)}")
        state_spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        initial_state = np.empty((n_episodes, mujoco.mj_stateSize(self.model, state_spec)))
        controls = np.empty((n_episodes, self.episode_steps, self.model.nu))
        scratch = mujoco.MjData(self.model)
        controls[:, :, 0] = self.amplitude * np.clip(actions[:, :, 0], -1.0, 1.0)
        factors = np.empty(n_episodes)
        for episode in range(n_episodes):
            # The order of draws is that of reset() followed by episode_steps calls of step().
            if episode_seeds is not None:
                self._np_random, self._np_random_seed = seeding.np_random(int(episode_seeds[episode]))
            scratch.qvel[self._spin_rate] = self._initial_spin()
            mujoco.mj_getState(self.model, scratch, initial_state[episode], state_spec)
            factors[episode] = self._measurement_factor(self.np_random)
        states, sensordata = self._rollout_pool().rollout(
            self.model,
            self._rollout_data,
            initial_state,
            np.repeat(controls, self.frame_skip, axis=1),
            initial_warmstart=np.zeros((n_episodes, self.model.nv)),
        )
        return self._score_rollouts(initial_state, states, sensordata, factors)

    def _rollout_pool(self) -> mujoco.rollout.Rollout:
        if self._rollout is None:
            self._rollout = mujoco.rollout.Rollout(nthread=self.n_rollout_threads)
            self._rollout_data = [mujoco.MjData(self.model) for _ in range(max(1, self.n_rollout_threads))]
        return self._rollout

    def _score_rollouts(
        self, initial_state: np.ndarray, states: np.ndarray, sensordata: np.ndarray, factors: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, list[dict[str, Any]]]:
        # Full-physics state layout: time, qpos, qvel, act, ...
        angle_column, rate_column = 1 + self._spin_angle, 1 + self.model.nq + self._spin_rate
        window_start = self.warmup_steps * self.frame_skip
        start_angle = initial_state[:, angle_column] if window_start == 0 else states[:, window_start - 1, angle_column]
        displacement = states[:, -1, angle_column] - start_angle
        power = sensordata[:, :, self._heave_force] * sensordata[:, :, self._heave_velocity]
        energy = self.physics_dt * np.maximum(power[:, window_start:], 0.0).sum(axis=1)
        returns = factors * np.asarray(self.efficiency(displacement, energy), dtype=np.float64).reshape(-1)
        spin_rate = states[:, -1, rate_column]
        clock = np.broadcast_to(self._clock(self.episode_steps), (len(spin_rate), 2))
        final_observations = np.concatenate([clock, spin_rate[:, None]], axis=1)
        final_power = power[:, -self.frame_skip :].mean(axis=1)
        infos = [
            {
                "spin_rate": float(spin_rate[k]),
                "heave_power": float(final_power[k]),
                "energy": float(energy[k]),
                "displacement": float(displacement[k]),
                "measurement_factor": float(factors[k]),
                "efficiency": float(returns[k]),
            }
            for k in range(len(returns))
        ]
        return returns, final_observations, infos

    def close(self) -> None:
        if self._rollout is not None:
            self._rollout.close()
            self._rollout = None
        super().close()


def _check_positive_number(value: Any, name: str) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) or not 0 < value < np.inf:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")


def _check_positive_int(value: Any, name: str) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
