import pickle
import re

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils import seeding
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from experiments.plate import amplitude_sweep
from sb3_wp.envs import FlappingPlateEnv
from sb3_wp.envs.flapping_plate_v0 import ASSET

ENV_ID = "sb3_wp/FlappingPlate-v0"


def sine(env: FlappingPlateEnv, amplitude: float) -> np.ndarray:
    """Sinusoidal heave at ``amplitude`` (fraction of the env's amplitude), one action per step."""
    return amplitude * env.clock_observations()[:, :1]


def run_episode(env: FlappingPlateEnv, actions: np.ndarray, seed: int | None = None):
    """The step API over one episode: total reward, spin rates, infos."""
    env.reset(seed=seed)
    total, rates, infos = 0.0, [], []
    for action in actions:
        _, reward, terminated, truncated, info = env.step(action)
        total += reward
        rates.append(info["spin_rate"])
        infos.append(info)
    assert terminated and not truncated
    return total, np.array(rates), infos


def test_registered_and_checked():
    env = gym.make(ENV_ID)
    assert isinstance(env.unwrapped, FlappingPlateEnv)
    gym_check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(FlappingPlateEnv(), warn=True)


def test_sine_above_threshold_turns_steadily_and_earns_a_positive_reward():
    env = FlappingPlateEnv(noise_std=0.0)
    reward, rates, infos = run_episode(env, sine(env, 1.0), seed=0)
    assert reward > 0
    assert reward == pytest.approx(infos[-1]["displacement"] / infos[-1]["energy"] * np.sign(infos[-1]["displacement"]))
    period = env.steps_per_period
    last, before = rates[-period:].mean(), rates[-2 * period : -period].mean()
    assert np.all(np.sign(rates[-2 * period :]) == np.sign(last))
    assert abs(last) > 0.5
    assert last == pytest.approx(before, rel=0.02)


def test_no_heave_earns_zero_not_nan():
    env = FlappingPlateEnv(noise_std=0.0)
    reward, _, infos = run_episode(env, np.zeros((env.episode_steps, 1)), seed=0)
    assert reward == 0.0
    assert infos[-1]["energy"] == 0.0
    assert FlappingPlateEnv.efficiency(0.0, 0.0) == 0.0


def test_below_threshold_earns_about_zero():
    env = FlappingPlateEnv(noise_std=0.0)
    below, rates, _ = run_episode(env, sine(env, 0.3), seed=0)
    above, _, _ = run_episode(env, sine(env, 1.0), seed=0)
    assert abs(rates[-1]) < 1e-3
    assert below < 1e-3 * above


def test_noise_cannot_pay_a_plate_that_does_not_propel_itself():
    # A heave below the start threshold, down to a barely moving plate, with the default noise on:
    # the noise must not turn the plate for free (a random torque on the spin axis did, and a 1 mm
    # heave then scored about as much as real propulsion).
    env = FlappingPlateEnv()
    assert env.noise_std > 0
    propulsion = FlappingPlateEnv(noise_std=0.0).simulate_actions(sine(env, 1.0)[None], seed=0)[0][0]
    amplitudes = (0.02, 0.1, 0.3, 0.5)
    actions = np.stack([a * sine(env, 1.0) for a in amplitudes] * 5)
    returns, _, infos = env.simulate_actions(actions, seed=0)
    assert propulsion > 1.0
    assert np.all(returns >= 0)
    assert returns.max() < 1e-3 * propulsion
    assert max(abs(info["displacement"]) for info in infos) < 1e-3
    # The step API agrees, at the smallest heave.
    reward, _, _ = run_episode(env, 0.02 * sine(env, 1.0), seed=1)
    assert 0 <= reward < 1e-3 * propulsion


def test_reward_independent_of_spin_direction():
    env = FlappingPlateEnv(noise_std=0.0, initial_spin_range=(0.5, 0.5))
    results = {}
    for seed in range(20):
        reward, rates, _ = run_episode(env, sine(env, 0.8), seed=seed)
        results.setdefault(np.sign(rates[-1]), reward)
    assert set(results) == {-1.0, 1.0}
    assert results[1.0] > 0
    assert results[1.0] == pytest.approx(results[-1.0], rel=1e-9)


def test_symmetric_state_is_an_equilibrium():
    env = FlappingPlateEnv(noise_std=0.0, initial_spin_range=(0.0, 0.0))
    reward, rates, _ = run_episode(env, sine(env, 1.0), seed=0)
    assert reward == 0.0
    assert np.all(rates == 0.0)


def test_thrust_comes_from_the_fluid_model():
    env = FlappingPlateEnv(noise_std=0.0)
    env.model.opt.density = 0.0
    env.model.opt.viscosity = 0.0
    reward, rates, _ = run_episode(env, sine(env, 1.0), seed=0)
    assert reward == 0.0
    assert abs(rates[-1]) < 1e-9


def test_a_single_plate_geom_gets_no_propulsion():
    # The fluid model uses each geom's centre velocity: one geom on the spin axis sees no forward flow.
    xml = ASSET.read_text()
    segments = re.findall(r'<geom class="segment" pos="[^"]*"/>', xml)
    assert len(segments) == 4
    single = xml.replace(segments[0], '<geom class="segment" size="0.15 0.04 0.001"/>')
    for segment in segments[1:]:
        single = single.replace(segment, "")
    rates = {}
    for name, text in (("segments", xml), ("single", single)):
        model = mujoco.MjModel.from_xml_string(text)
        data = mujoco.MjData(model)
        data.qvel[model.joint("spin").dofadr[0]] = 0.5
        for step in range(8000):
            data.ctrl[0] = 0.05 * np.sin(2 * np.pi * step / 2000)
            mujoco.mj_step(model, data)
        rates[name] = data.qvel[model.joint("spin").dofadr[0]]
    assert abs(rates["segments"]) > 1.0
    assert abs(rates["single"]) < 1e-9


def test_without_bearing_friction_efficiency_grows_as_amplitude_shrinks():
    env = FlappingPlateEnv(noise_std=0.0)
    env.model.dof_frictionloss[:] = 0.0
    amplitudes = np.array([0.1, 0.2, 0.4, 0.7, 1.0])
    efficiency, _, _ = env.simulate_actions(amplitudes[:, None, None] * sine(env, 1.0)[None], seed=0)
    assert np.all(np.diff(efficiency) < 0)


def test_square_wave_turns_the_plate_for_more_energy_than_a_sine():
    env = FlappingPlateEnv(noise_std=0.0)
    square = np.sign(env.clock_observations()[:, :1])
    (square_reward, sine_reward), _, infos = env.simulate_actions(np.stack([square, sine(env, 1.0)]), seed=0)
    assert 0 < square_reward < sine_reward
    assert infos[0]["energy"] > infos[1]["energy"]


def test_efficiency_has_an_interior_optimum_over_amplitude():
    sweep = amplitude_sweep(np.linspace(0.2, 1.0, 17))
    best = int(np.argmax(sweep["efficiency"]))
    assert 0 < best < 16
    assert sweep["efficiency"][best] > sweep["efficiency"][0]
    assert sweep["efficiency"][best] > 1.5 * sweep["efficiency"][-1]
    assert np.all(np.diff(sweep["energy"]) > 0)


def test_determinism_and_initial_state_randomisation():
    actions = sine(FlappingPlateEnv(), 0.7)[:120]

    def trajectory(seed):
        env = FlappingPlateEnv(n_periods=2, warmup_periods=1)
        obs, _ = env.reset(seed=seed)
        observations, rewards = [obs], []
        for action in np.resize(actions, (env.episode_steps, 1)):
            obs, reward, *_ = env.step(action)
            observations.append(obs)
            rewards.append(reward)
        return np.array(observations), np.array(rewards)

    (first, first_rewards), (again, again_rewards), (other, other_rewards) = trajectory(3), trajectory(3), trajectory(4)
    assert np.array_equal(first, again) and np.array_equal(first_rewards, again_rewards)
    assert not np.array_equal(first, other)
    assert first_rewards[-1] != other_rewards[-1]
    spins = []
    for seed in range(40):
        obs, _ = FlappingPlateEnv(initial_spin_range=(0.4, 0.6)).reset(seed=seed)
        spins.append(obs[2])
    spins = np.array(spins)
    assert np.all((np.abs(spins) >= 0.4) & (np.abs(spins) <= 0.6))
    assert (spins > 0).any() and (spins < 0).any()


def test_evaluation_noise_is_on_by_default():
    env = FlappingPlateEnv()
    assert env.noise_std > 0
    actions = np.repeat(sine(env, 1.0)[None], 4, axis=0)
    noisy, _, infos = env.simulate_actions(actions, seed=0)
    assert np.unique(noisy).size == 4
    quiet, _, quiet_infos = FlappingPlateEnv(noise_std=0.0).simulate_actions(actions, seed=0)
    # Without noise only the initial spin's magnitude differs, and the steady state forgets it.
    np.testing.assert_allclose(quiet, quiet[0], rtol=1e-6)
    assert np.ptp(noisy) > 100 * np.ptp(quiet)
    # The physics is the same with the noise on (up to the forgotten initial spins, which the noise
    # draws shift): only the score is measured with an error.
    for info, quiet_info in zip(infos, quiet_infos, strict=True):
        assert abs(info["displacement"]) == pytest.approx(abs(quiet_info["displacement"]), rel=1e-6)
        assert info["energy"] == pytest.approx(quiet_info["energy"], rel=1e-6)
        assert quiet_info["measurement_factor"] == 1.0


def test_noise_is_one_log_normal_factor_per_episode_in_documented_draw_order():
    # Reference: the documented model replayed on a generator seeded as reset(seed=...) seeds the env's.
    env = FlappingPlateEnv(noise_std=0.2)
    actions = np.stack([sine(env, 1.0), sine(env, 0.8), sine(env, 1.0)])
    noisy, _, infos = env.simulate_actions(actions, seed=11)
    rng, _ = seeding.np_random(11)
    factors = []
    for _ in actions:
        rng.uniform(0.4, 0.6), rng.random()  # the initial spin's magnitude and sign
        factors.append(np.exp(0.2 * rng.standard_normal() - 0.5 * 0.2**2))
    ratios = np.array([abs(info["displacement"]) / info["energy"] for info in infos])
    np.testing.assert_allclose(noisy, np.array(factors) * ratios, rtol=1e-12)
    reward, _, infos = run_episode(env, sine(env, 0.8), seed=11)
    last = infos[-1]
    assert last["measurement_factor"] == pytest.approx(factors[0], rel=1e-12)
    assert reward == pytest.approx(last["measurement_factor"] * abs(last["displacement"]) / last["energy"], rel=1e-12)


def test_measurement_factor_has_mean_one_and_the_documented_spread():
    # Short episodes (one 0.1 s period, window from the start) to draw many factors cheaply.
    env = FlappingPlateEnv(heave_period=0.1, n_periods=1, warmup_periods=0)
    n = 4000
    actions = np.repeat(sine(env, 1.0)[None], n, axis=0)
    noisy, _, infos = env.simulate_actions(actions, seed=0)
    factors = np.array([info["measurement_factor"] for info in infos])
    ratios = np.array([abs(info["displacement"]) / info["energy"] for info in infos])
    assert np.all(ratios > 0)
    np.testing.assert_allclose(noisy, factors * ratios, rtol=1e-12)
    # E[factor] = 1 and std(log factor) = noise_std = 0.07: 5-sigma bands for n = 4000 draws.
    assert abs(factors.mean() - 1.0) < 5 * 0.07 / np.sqrt(n)
    assert abs(np.log(factors).std() - 0.07) < 5 * 0.07 / np.sqrt(2 * n)


def reference_window(env: FlappingPlateEnv, actions: np.ndarray, seed: int) -> tuple[float, float, float]:
    """
    The reward window integrated independently of the env: a bare MuJoCo model of the asset stepped by hand,
    the power computed from the slide's actuator force and joint velocity (not from the sensors).

    :return: displacement (rad), positive heave work (J) and negative heave work (J) over the window
    """
    env.reset(seed=seed)
    model = mujoco.MjModel.from_xml_path(str(ASSET))
    data = mujoco.MjData(model)
    data.qvel[:] = env.data.qvel  # the seeded initial spin
    heave, spin = model.joint("heave").dofadr[0], model.joint("spin").qposadr[0]
    positive = negative = 0.0
    start = data.qpos[spin]
    for step, action in enumerate(actions):
        if step == env.warmup_steps:
            start = data.qpos[spin]
        data.ctrl[0] = env.amplitude * action[0]
        for _ in range(env.frame_skip):
            mujoco.mj_forward(model, data)  # force and velocity at the start of the physics step
            power = data.actuator_force[0] * data.qvel[heave]
            if step >= env.warmup_steps:
                positive += model.opt.timestep * max(power, 0.0)
                negative += model.opt.timestep * min(power, 0.0)
            mujoco.mj_step(model, data)
    return data.qpos[spin] - start, positive, negative


def test_energy_is_the_positive_heave_work_integrated_from_force_and_velocity():
    env = FlappingPlateEnv(heave_period=0.2, n_periods=3, warmup_periods=1, noise_std=0.0)
    actions = np.sign(env.clock_observations()[:, :1])  # a square wave: the servo brakes the carriage
    displacement, positive, negative = reference_window(env, actions, seed=3)
    # The water and the servo's braking do push back: counting that work would change the energy by
    # far more than the tolerance below.
    assert -negative > 1e-3 * positive
    reward, _, infos = run_episode(env, actions, seed=3)
    assert infos[-1]["energy"] == pytest.approx(positive, rel=1e-9)
    assert infos[-1]["displacement"] == pytest.approx(displacement, rel=1e-9)
    assert reward == pytest.approx(abs(displacement) / positive, rel=1e-9)
    returns, _, fast_infos = env.simulate_actions(actions[None], seed=3)
    assert fast_infos[0]["energy"] == pytest.approx(positive, rel=1e-9)
    assert returns[0] == pytest.approx(abs(displacement) / positive, rel=1e-9)


def test_every_argument_is_kept_and_survives_pickling():
    from sb3_wp.envs.flapping_plate_v0 import DEFAULT_CAMERA_CONFIG

    kwargs = dict(
        amplitude=0.04,
        heave_period=0.5,
        n_periods=4,
        warmup_periods=1,
        initial_spin_range=(0.2, 0.3),
        noise_std=0.1,
        frame_skip=10,
        n_rollout_threads=2,
        render_mode="rgb_array",
        width=64,
        height=48,
    )
    env = FlappingPlateEnv(**kwargs)
    for candidate in (env, pickle.loads(pickle.dumps(env))):
        assert (candidate.amplitude, candidate.heave_period, candidate.episode_steps, candidate.warmup_steps) == (
            0.04,
            0.5,
            400,
            100,
        )
        assert (candidate.initial_spin_range, candidate.noise_std, candidate.frame_skip) == ((0.2, 0.3), 0.1, 10)
        assert (candidate.n_rollout_threads, candidate.render_mode, candidate.width, candidate.height) == (
            2,
            "rgb_array",
            64,
            48,
        )
        assert candidate.metadata["render_fps"] == 200
        assert candidate.mujoco_renderer.default_cam_config is DEFAULT_CAMERA_CONFIG


def test_pickle():
    env = FlappingPlateEnv(amplitude=0.04, noise_std=0.1)
    clone = pickle.loads(pickle.dumps(env))
    assert clone.amplitude == 0.04 and clone.noise_std == 0.1
    for e in (env, clone):
        e.reset(seed=5)
    action = np.array([0.5], dtype=np.float32)
    for _ in range(10):
        assert np.array_equal(env.step(action)[0], clone.step(action)[0])


def test_rgb_array(tmp_path, check_rgb_array):
    check_rgb_array(ENV_ID, "sb3_wp.envs.flapping_plate_v0", tmp_path)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(amplitude=0.0), "amplitude"),
        (dict(heave_period=-1.0), "heave_period"),
        (dict(heave_period=0.015), "heave_period"),
        (dict(n_periods=0), "n_periods"),
        (dict(warmup_periods=6), "warmup_periods"),
        (dict(initial_spin_range=(0.6, 0.4)), "initial_spin_range"),
        (dict(noise_std=-1.0), "noise_std"),
        (dict(frame_skip=0), "frame_skip"),
        (dict(n_rollout_threads=0), "n_rollout_threads"),
    ],
)
def test_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FlappingPlateEnv(**kwargs)


def test_simulate_actions_rejects_wrong_shapes():
    env = FlappingPlateEnv()
    with pytest.raises(ValueError, match="actions"):
        env.simulate_actions(np.zeros((2, env.episode_steps - 1, 1)))


SHORT = dict(heave_period=0.1, n_periods=3, warmup_periods=1)  # 30 control steps, window from step 10


def test_documented_defaults():
    import os

    env = FlappingPlateEnv()
    assert (env.amplitude, env.heave_period, env.episode_steps, env.warmup_steps) == (0.05, 1.0, 600, 200)
    assert (env.initial_spin_range, env.noise_std, env.frame_skip, env.dt) == ((0.4, 0.6), 0.07, 20, 0.01)
    assert env.n_rollout_threads == (os.cpu_count() or 1) and env.render_mode is None
    assert (env.width, env.height) == (480, 480) and env.metadata["render_fps"] == 100
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    assert env.observation_space == gym.spaces.Box(-np.inf, np.inf, (3,), np.float64)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(n_periods=2.0), "n_periods must be an integer >= 1, got 2.0"),
        (dict(frame_skip=True), "frame_skip must be an integer >= 1, got True"),
        (dict(amplitude=float("inf")), "amplitude must be a positive finite number, got inf"),
        (dict(warmup_periods=1.0), "warmup_periods must be an integer in [0, n_periods), got 1.0"),
        (dict(warmup_periods=-1), "warmup_periods must be in [0, n_periods=6), got -1"),
        (dict(noise_std=True), "noise_std must be a finite number >= 0, got True"),
        (dict(noise_std="0.1"), "noise_std must be a finite number >= 0, got '0.1'"),
        (dict(noise_std=float("inf")), "noise_std must be a finite number >= 0, got inf"),
        (dict(heave_period=0.0), "heave_period must be a positive finite number, got 0.0"),
        (dict(amplitude="0.05"), "amplitude must be a positive finite number, got '0.05'"),
        (dict(n_rollout_threads=0), "n_rollout_threads must be an integer >= 1, got 0"),
        (
            dict(initial_spin_range=(0.1, 0.2, 0.3)),
            ("initial_spin_range must be (low, high) with 0 <= low <= high, got (0.1, 0.2, 0.3)"),
        ),
        (
            dict(initial_spin_range=(float("nan"), 1.0)),
            ("initial_spin_range must be (low, high) with 0 <= low <= high, got (nan, 1.0)"),
        ),
    ],
)
def test_bad_input_exact_messages(kwargs, message):
    with pytest.raises(ValueError) as error:
        FlappingPlateEnv(**kwargs)
    assert str(error.value) == message


def test_the_fast_path_ends_each_episode_as_the_step_api_does():
    env = FlappingPlateEnv(noise_std=0.07, **SHORT)
    rng = np.random.default_rng(0)
    # Out-of-range actions are clipped to [-1, 1] on both paths.
    actions = np.clip(sine(env, 1.0)[None] + 0.3 * rng.standard_normal((2, env.episode_steps, 1)), -2.0, 2.0)
    assert np.abs(actions).max() > 1.0
    returns, final_observations, infos = env.simulate_actions(actions[:, :, 0], episode_seeds=[3, 9])
    for k, seed in enumerate((3, 9)):
        step_env = FlappingPlateEnv(noise_std=0.07, **SHORT)
        reward, _, step_infos = run_episode(step_env, actions[k], seed=seed)
        assert returns[k] == pytest.approx(reward, rel=1e-9)
        assert (
            infos[k].keys()
            == step_infos[-1].keys()
            == {"spin_rate", "heave_power", "energy", "displacement", "measurement_factor", "efficiency"}
        )
        for key, value in step_infos[-1].items():
            assert infos[k][key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
        assert step_infos[-1]["efficiency"] == reward
        np.testing.assert_allclose(final_observations[k], step_env._get_obs(), rtol=1e-9, atol=1e-12)
        clipped_reward, *_ = run_episode(FlappingPlateEnv(noise_std=0.07, **SHORT), np.clip(actions[k], -1, 1), seed)
        assert clipped_reward == reward
    with pytest.raises(ValueError) as error:
        env.simulate_actions(actions, episode_seeds=[1, 2, 3])
    assert str(error.value) == "episode_seeds must have one seed per sequence (2), got 3"
    env.close()
    env.close()  # closing twice is harmless, as gymnasium's envs allow


@pytest.mark.parametrize("warmup_periods", [0, 1])
def test_nothing_is_measured_before_the_window_opens(warmup_periods):
    env = FlappingPlateEnv(noise_std=0.0, **{**SHORT, "warmup_periods": warmup_periods})
    env.reset(seed=1)
    window = warmup_periods * env.steps_per_period
    start_angle = env.spin_angle() if window == 0 else None
    for step, action in enumerate(sine(env, 1.0), start=1):
        *_, info = env.step(action)
        if step == window:
            start_angle = env.spin_angle()
        if step <= window:
            assert info["displacement"] == 0.0 and info["energy"] == 0.0
    assert info["displacement"] == env.spin_angle() - start_angle != 0.0


def test_noise_free_episodes_leave_the_generator_untouched():
    env = FlappingPlateEnv(noise_std=0.0, **SHORT)
    env.reset(seed=5)
    state = env.np_random.bit_generator.state  # after the initial spin's draws
    for action in sine(env, 1.0):
        env.step(action)
    assert env.np_random.bit_generator.state == state


def test_efficiency_is_a_float_for_scalars_and_an_array_for_arrays():
    value = FlappingPlateEnv.efficiency(-1.5, 3.0)
    assert type(value) is float and value == 0.5
    values = FlappingPlateEnv.efficiency(np.array([1.0, 2.0, 3.0]), np.array([2.0, 0.0, -1.0]))
    assert isinstance(values, np.ndarray) and values.tolist() == [0.5, 0.0, 0.0]


def test_clock_observations_are_the_step_api_phases_with_a_zero_state():
    env = FlappingPlateEnv(**SHORT)
    clock = env.clock_observations()
    assert clock.shape == (env.episode_steps, 3) and np.all(clock[:, 2] == 0.0)
    observation, _ = env.reset(seed=0)
    for step in range(env.episode_steps):
        np.testing.assert_array_equal(clock[step, :2], observation[:2])
        observation, *_ = env.step(np.zeros(1))
