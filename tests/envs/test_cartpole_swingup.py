import pickle

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gymnasium_check_env
from hypothesis import given, settings
from hypothesis import strategies as st
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from experiments.swingup import (
    SWINGUP_CONFIG,
    learning_curves,
    make_model,
    mean_curve,
    train_swingup,
)
from sb3_wp.envs import CartPoleSwingUpEnv
from sb3_wp.envs.cartpole_swingup_v0 import batch_task_terms, clipped_controls, wrapped_observations
from sb3_wp.envs.wrappers import angle_as_cos_sin

ENV_ID = "sb3_wp/CartPoleSwingUp-v0"
CART_MASS, POLE_MASS, LENGTH, GRAVITY = 10.0, 1.0, 0.5, 9.81
# MuJoCo needs a positive rotational inertia for the point mass; the model gives it 1e-6 kg m² (4e-6 of m l²).
POLE_INERTIA = 1e-6


def textbook_accelerations(theta: float, theta_dot: float, force: float) -> np.ndarray:
    """Solve Tedrake's cart-pole equations of motion for (ẍ, θ̈)."""
    mass_matrix = np.array(
        [
            [CART_MASS + POLE_MASS, POLE_MASS * LENGTH * np.cos(theta)],
            [POLE_MASS * LENGTH * np.cos(theta), POLE_MASS * LENGTH**2],
        ]
    )
    rhs = np.array(
        [force + POLE_MASS * LENGTH * theta_dot**2 * np.sin(theta), -POLE_MASS * GRAVITY * LENGTH * np.sin(theta)]
    )
    return np.linalg.solve(mass_matrix, rhs)


def textbook_energy(theta: float, x_dot: float, theta_dot: float) -> float:
    kinetic = 0.5 * (CART_MASS + POLE_MASS) * x_dot**2 + POLE_MASS * LENGTH * x_dot * theta_dot * np.cos(theta)
    kinetic += 0.5 * (POLE_MASS * LENGTH**2 + POLE_INERTIA) * theta_dot**2
    return kinetic - POLE_MASS * GRAVITY * LENGTH * np.cos(theta)


@pytest.fixture
def env():
    environment = CartPoleSwingUpEnv()
    yield environment
    environment.close()


@settings(max_examples=60, deadline=None)
@given(
    x=st.floats(-1.5, 1.5),
    theta=st.floats(-10.0, 10.0),
    x_dot=st.floats(-5.0, 5.0),
    theta_dot=st.floats(-15.0, 15.0),
    action=st.floats(-1.0, 1.0),
)
def test_accelerations_match_textbook_equations(x, theta, x_dot, theta_dot, action):
    environment = CartPoleSwingUpEnv()
    model, data = environment.model, environment.data
    data.qpos[:] = x, theta
    data.qvel[:] = x_dot, theta_dot
    data.ctrl[:] = action
    mujoco.mj_forward(model, data)
    expected = textbook_accelerations(theta, theta_dot, 100.0 * action)
    # The textbook point mass leaves out POLE_INERTIA, a relative 4e-6.
    np.testing.assert_allclose(data.qacc, expected, rtol=1e-4, atol=1e-4)


def test_energy_is_conserved_without_force(env):
    env.reset(seed=0)
    theta, theta_dot = 2.5, -1.0
    # Zero total momentum, so that the cart oscillates in place instead of drifting into an end stop.
    x_dot = -POLE_MASS * LENGTH * theta_dot * np.cos(theta) / (CART_MASS + POLE_MASS)
    env.set_state(np.array([0.0, theta]), np.array([x_dot, theta_dot]))
    start = textbook_energy(theta, x_dot, theta_dot)
    energies = []
    for _ in range(500):  # 10 s
        env.step(np.zeros(1))
        energies.append(textbook_energy(env.data.qpos[1], *env.data.qvel))
        assert abs(env.data.qpos[0]) < 1.0, "the cart must stay clear of the end stops for energy to be conserved"
    # The swing exchanges ~5 J between kinetic and potential energy; RK4 keeps the total to ~1e-7 J.
    assert np.max(np.abs(np.array(energies) - start)) < 1e-5


def test_force_limit_scales_the_action():
    environment = CartPoleSwingUpEnv(force_limit=40.0)
    environment.reset(seed=0)
    environment.step(np.array([-0.5], dtype=np.float32))
    assert environment.data.qfrc_actuator[0] == pytest.approx(-20.0)
    environment.step(np.array([3.0], dtype=np.float32))
    assert environment.data.qfrc_actuator[0] == pytest.approx(40.0), "actions beyond ±1 are clipped"


def test_reward_is_the_documented_cost(env):
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(100):
        action = rng.uniform(-1, 1, size=1).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        x, theta = obs[0], obs[1]
        angle_from_upright = (theta - np.pi + np.pi) % (2 * np.pi) - np.pi
        expected = -(angle_from_upright**2 + 0.1 * x**2 + 0.01 * float(action[0]) ** 2) * 0.02
        assert reward == pytest.approx(expected, rel=1e-6, abs=1e-12)
        assert info["cost_angle"] + info["cost_position"] + info["cost_control"] == pytest.approx(-reward)
        assert not terminated and not truncated


def test_hanging_still_for_an_episode_scores_minus_four_pi_squared():
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    total, steps, truncated = 0.0, 0, False
    while not truncated:
        _, reward, _, truncated, _ = env.step(np.zeros(1, dtype=np.float32))
        total += reward
        steps += 1
    assert steps == 200
    assert total == pytest.approx(-4 * np.pi**2, rel=1e-9)


def test_is_success_after_one_second_upright(env):
    env.reset(seed=0)
    env.set_state(np.array([0.0, np.pi]), np.zeros(2))
    flags = [env.step(np.zeros(1))[4]["is_success"] for _ in range(60)]
    # 1 s at 50 Hz: the 50th upright control step is the first success.
    assert flags == [False] * 49 + [True] * 11
    env.set_state(np.array([0.0, np.pi + 0.5]), np.zeros(2))
    assert not env.step(np.zeros(1))[4]["is_success"]


def test_observation_wraps_the_angle(env):
    env.reset(seed=0)
    env.set_state(np.array([0.5, -0.25]), np.array([1.0, 2.0]))
    np.testing.assert_allclose(env._get_obs(), [0.5, 2 * np.pi - 0.25, 1.0, 2.0])
    env.set_state(np.array([0.5, 7 * np.pi]), np.zeros(2))
    assert env._get_obs()[1] == pytest.approx(np.pi)


def test_end_stops_keep_the_cart_on_the_track(env):
    env.reset(seed=0)
    positions = [env.step(np.ones(1))[0][0] for _ in range(200)]
    # MuJoCo's limit is a soft constraint (time constant 2 physics steps): a full-force hit overshoots by cm.
    assert max(positions) < 2.1
    assert max(positions) > 1.9


def test_checkers_pass(env):
    sb3_check_env(env)
    gymnasium_check_env(env, skip_render_check=True)


def test_registered_env_has_the_four_second_horizon():
    env = gym.make(ENV_ID)
    assert env.spec.max_episode_steps == 200
    assert env.unwrapped.dt == pytest.approx(0.02)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)


def rollout(environment, seed, n_steps=100):
    obs, _ = environment.reset(seed=seed)
    actions = np.random.default_rng(seed).uniform(-1, 1, size=(n_steps, 1)).astype(np.float32)
    trajectory = [obs]
    for action in actions:
        obs, reward, *_ = environment.step(action)
        trajectory.append(np.append(obs, reward))
    return np.concatenate(trajectory)


def test_same_seed_same_trajectory_and_random_starts():
    first = rollout(CartPoleSwingUpEnv(reset_noise_scale=0.1), seed=3)
    second = rollout(CartPoleSwingUpEnv(reset_noise_scale=0.1), seed=3)
    np.testing.assert_array_equal(first, second)
    starts = np.array([CartPoleSwingUpEnv(reset_noise_scale=0.1).reset(seed=seed)[0] for seed in range(20)])
    assert np.all(np.abs(starts[:, [0, 2, 3]]) <= 0.1)
    assert np.all((starts[:, 1] <= 0.1) | (starts[:, 1] >= 2 * np.pi - 0.1))
    assert len(np.unique(starts[:, 0])) == 20
    np.testing.assert_array_equal(CartPoleSwingUpEnv().reset(seed=5)[0], np.zeros(4))


def test_pickle_round_trip():
    environment = CartPoleSwingUpEnv(force_limit=60.0, reset_noise_scale=0.05, upright_tolerance=0.3)
    clone = pickle.loads(pickle.dumps(environment))
    assert clone.force_limit == 60.0 and clone.upright_tolerance == 0.3
    np.testing.assert_array_equal(rollout(environment, seed=1), rollout(clone, seed=1))


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        (dict(force_limit=0.0), "force_limit"),
        (dict(force_limit=float("nan")), "force_limit"),
        (dict(angle_cost_weight=-1.0), "angle_cost_weight"),
        (dict(control_cost_weight="0.1"), "control_cost_weight"),
        (dict(upright_tolerance=0), "upright_tolerance"),
        (dict(success_duration=-1.0), "success_duration"),
        (dict(reset_noise_scale=-0.1), "reset_noise_scale"),
        (dict(frame_skip=0), "frame_skip"),
    ],
)
def test_bad_arguments_raise(kwargs, name):
    with pytest.raises(ValueError, match=name):
        CartPoleSwingUpEnv(**kwargs)


@pytest.mark.parametrize("kind", ["random", "extreme"])
def test_hundred_thousand_steps_stay_finite(env, kind):
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    if kind == "random":
        actions = rng.uniform(-1, 1, size=(100_000, 1))
    else:
        # Full force, switching sign at random: the hardest the actuator can pump energy and hit the stops.
        actions = np.repeat(rng.choice([-1.0, 1.0], size=(2_000, 1)), 50, axis=0)
    observations = np.empty((len(actions), 4))
    rewards = np.empty(len(actions))
    for index, action in enumerate(actions):
        observations[index], rewards[index], _, truncated, _ = env.step(action)
        assert not truncated
    assert np.all(np.isfinite(observations)) and np.all(np.isfinite(rewards))
    assert np.all(np.abs(observations[:, 0]) < 2.1)


def test_instability_truncates_and_is_flagged():
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(np.zeros(1, dtype=np.float32))
    assert not truncated and not info["physics_unstable"]
    # Beyond MuJoCo's largest allowed velocity (1e10): it warns and resets its state.
    env.unwrapped.data.qvel[:] = 1e12
    obs, reward, terminated, truncated, info = env.step(np.zeros(1, dtype=np.float32))
    assert truncated and info["physics_unstable"] and not terminated
    assert np.all(np.isfinite(obs)) and np.isfinite(reward)
    env.reset(seed=0)
    assert not env.step(np.zeros(1, dtype=np.float32))[4]["physics_unstable"]


def test_rgb_array_rendering(tmp_path, check_rgb_array):
    check_rgb_array("sb3_wp/CartPoleSwingUp-v0", "sb3_wp.envs.cartpole_swingup_v0", tmp_path)


def test_swingup_config_trains_deterministically_and_improves():
    config = {**SWINGUP_CONFIG, "n_envs": 17}
    first = make_model(seed=4, config=config).learn(3 * 17 * 200)
    second = make_model(seed=4, config=config).learn(3 * 17 * 200)
    assert first.num_timesteps == 3 * 17 * 200
    np.testing.assert_array_equal(first.policy.flat_parameters().numpy(), second.policy.flat_parameters().numpy())
    # From the zero policy (hanging still: -4π² ≈ -39.5), 30 updates already pump the pole far up.
    result = train_swingup(seed=0, timesteps=30 * 17 * 200)
    assert result.mean_return > -25.0


def test_cos_sin_wrapper_for_network_policies():
    env = angle_as_cos_sin(gym.make(ENV_ID))
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs, [0.0, 1.0, 0.0, 0.0, 0.0])
    env.unwrapped.set_state(np.array([0.2, np.pi / 2]), np.array([0.1, -0.3]))
    obs, *_ = env.step(np.zeros(1, dtype=np.float32))
    x, theta, x_dot, theta_dot = env.unwrapped._get_obs()
    np.testing.assert_allclose(obs, [x, np.cos(theta), np.sin(theta), x_dot, theta_dot])
    assert obs in env.observation_space


def test_learning_curves_rejects_unknown_algorithm():
    with pytest.raises(ValueError, match="algorithm"):
        learning_curves([0], 1_000, algorithm="sac")


def test_mean_curve_is_the_sample_mean_and_std_over_seeds_up_to_the_shortest_run():
    # Runs of one study may stop at different evaluations: the curve is cut to the shortest.
    rng = np.random.default_rng(0)
    curves = [rng.normal(size=length) for length in (6, 5, 7)]
    study = {"runs": [{"timesteps": list(range(0, 100 * len(c), 100)), "returns": list(c)} for c in curves]}
    steps, mean, std = mean_curve(study)
    np.testing.assert_array_equal(steps, [0, 100, 200, 300, 400])
    for index in range(5):
        values = [c[index] for c in curves]
        assert mean[index] == pytest.approx(sum(values) / 3)
        assert std[index] == pytest.approx((sum((v - mean[index]) ** 2 for v in values) / 2) ** 0.5)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(frame_skip=2.0), "frame_skip must be an integer >= 1, got 2.0"),
        (dict(force_limit=0.0), "force_limit must be a finite number > 0, got 0.0"),
        (dict(force_limit="100"), "force_limit must be a finite number > 0, got '100'"),
        (dict(angle_cost_weight=-1.0), "angle_cost_weight must be a finite number >= 0, got -1.0"),
        (dict(reset_noise_scale=float("nan")), "reset_noise_scale must be a finite number >= 0, got nan"),
        (dict(position_cost_weight=-0.5), "position_cost_weight must be a finite number >= 0, got -0.5"),
        (dict(control_cost_weight=float("inf")), "control_cost_weight must be a finite number >= 0, got inf"),
        (dict(upright_tolerance=0.0), "upright_tolerance must be a finite number > 0, got 0.0"),
        (dict(success_duration=0.0), "success_duration must be a finite number > 0, got 0.0"),
    ],
)
def test_bad_arguments_exact_messages(kwargs, message):
    with pytest.raises(ValueError) as error:
        CartPoleSwingUpEnv(**kwargs)
    assert str(error.value) == message


def test_a_misshapen_action_is_refused_by_shape():
    env = CartPoleSwingUpEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError) as error:
        env.step(np.zeros(2, np.float32))
    assert str(error.value) == "action must have shape (1,), got (2,)"


def test_the_start_is_uniform_noise_around_hanging_still_drawn_as_documented():
    from gymnasium.utils.seeding import np_random

    env = CartPoleSwingUpEnv(reset_noise_scale=0.3)
    observation, _ = env.reset(seed=12)
    reference, _ = np_random(12)
    qpos, qvel = reference.uniform(-0.3, 0.3, size=2), reference.uniform(-0.3, 0.3, size=2)
    np.testing.assert_array_equal(env.data.qpos, qpos)
    np.testing.assert_array_equal(env.data.qvel, qvel)
    np.testing.assert_array_equal(observation, [qpos[0], qpos[1] % (2 * np.pi), *qvel])


def test_actions_beyond_the_bounds_push_with_the_force_limit():
    model = mujoco.MjModel.from_xml_path(CartPoleSwingUpEnv().fullpath)
    for action, control in ((1.7, 1.0), (-2.5, -1.0)):
        env = CartPoleSwingUpEnv()
        env.reset(seed=0)
        data = mujoco.MjData(model)
        for _ in range(20):
            observation, *_, info = env.step(np.array([action], np.float32))
            data.ctrl[:] = control
            mujoco.mj_step(model, data, nstep=2)
            np.testing.assert_array_equal(observation[[0, 2, 3]], [data.qpos[0], *data.qvel])
        assert info["cost_control"] == env.control_cost_weight * control**2 * env.dt


def test_physics_accessors_read_the_state_with_the_angle_wrapped():
    env = CartPoleSwingUpEnv()
    env.reset(seed=0)
    env.data.qpos[:], env.data.qvel[:] = (0.3, 7.0), (1.5, -2.0)
    physics = env.physics
    assert physics.cart_position() == 0.3 and physics.pole_angle() == 7.0 - 2 * np.pi
    assert physics.angle_from_upright() == (7.0 - 2 * np.pi) - np.pi and physics.stop_position() == 2.0
    state = physics.state()
    np.testing.assert_array_equal(state, [0.3, 7.0 % (2 * np.pi), 1.5, -2.0])
    state[0] = 9.0
    assert env.data.qpos[0] == 0.3, "state() is a copy"


def test_documented_spaces_rates_and_one_step_success():
    from sb3_wp.envs.cartpole_swingup_v0 import DEFAULT_CAMERA_CONFIG

    env = CartPoleSwingUpEnv()
    high = np.array([np.inf, 2 * np.pi, np.inf, np.inf])
    assert env.observation_space == gym.spaces.Box(-high * [1, 0, 1, 1], high, dtype=np.float64)
    assert env.metadata["render_fps"] == 50 and CartPoleSwingUpEnv(frame_skip=1).metadata["render_fps"] == 100
    assert env.mujoco_renderer.default_cam_config is DEFAULT_CAMERA_CONFIG
    # A success time shorter than one control step: success at the first step in the band.
    env = CartPoleSwingUpEnv(upright_tolerance=4.0, success_duration=0.001)
    env.reset(seed=0)
    assert env.step(np.zeros(1, np.float32))[4]["is_success"]


def test_every_argument_survives_pickling():
    kwargs = dict(
        frame_skip=3,
        force_limit=70.0,
        angle_cost_weight=2.0,
        position_cost_weight=0.3,
        control_cost_weight=0.05,
        upright_tolerance=0.4,
        success_duration=0.5,
        reset_noise_scale=0.1,
    )
    clone = pickle.loads(pickle.dumps(CartPoleSwingUpEnv(**kwargs)))
    assert {name: getattr(clone, name) for name in kwargs} == kwargs


def test_the_compiled_task_equals_a_loop_of_the_documented_arithmetic_bit_for_bit():
    # The documented cost on Python floats (Python's % is numpy's remainder, the products IEEE's), at angles on
    # and around the wrap and the upright band's edges, and positions on and around the stops.
    rng = np.random.default_rng(0)
    n_envs, frame_skip, stop, dt, success_steps = 400, 3, 2.0, 0.02, 5
    # A tolerance that the angle of pi + 0.2 meets exactly, the band's edge.
    tolerance = (np.pi + 0.2) % (2 * np.pi) - np.pi
    weights = (1.5, 0.1, 0.01)
    theta = rng.uniform(-20.0, 20.0, n_envs)
    theta[:40] = rng.integers(-3, 4, 40) * 2 * np.pi + rng.choice([0.0, np.pi, np.pi + 0.2, np.pi - 0.2, -1e-16], 40)
    theta[40:50] = [np.nan, np.inf, -np.inf, 0.0, -0.0, np.pi, 3 * np.pi, -np.pi, np.pi + 0.2, 1e300]
    x, control = rng.uniform(-2.5, 2.5, n_envs), rng.uniform(-1.0, 1.0, n_envs)
    upright_before = rng.integers(0, 8, n_envs)
    substeps = rng.uniform(-2.1, 2.1, (n_envs, frame_skip))
    substeps[:30] = rng.choice([stop, -stop, np.nextafter(stop, 0.0), -np.nextafter(stop, 0.0)], (30, frame_skip))
    terms = batch_task_terms(x, theta, control, upright_before, substeps, stop, dt, *weights, tolerance, success_steps)
    for env in range(n_envs):
        angle_error = float(theta[env]) % (2 * np.pi) - np.pi
        costs = [
            weights[0] * (angle_error * angle_error) * dt,
            weights[1] * (float(x[env]) * float(x[env])) * dt,
            weights[2] * (float(control[env]) * float(control[env])) * dt,
        ]
        upright = int(upright_before[env]) + 1 if abs(angle_error) <= tolerance else 0
        touching = any(abs(float(position)) >= stop for position in substeps[env])
        expected = [-(costs[0] + costs[1] + costs[2]), *costs, upright, upright >= success_steps, touching]
        actual = [*terms[0][:, env].tolist(), terms[1][env].item(), *terms[2][:, env].tolist()]
        # Bit patterns: the floats as bytes, NaN and signed zeros included.
        assert [np.float64(value).tobytes() for value in actual] == [np.float64(value).tobytes() for value in expected]
    assert terms[2][0].any() and terms[2][1].any() and not terms[2][1].all()


def test_the_compiled_observations_and_controls_equal_numpys_wrap_and_clip_bit_for_bit():
    rng = np.random.default_rng(1)
    qpos, qvel = rng.uniform(-30.0, 30.0, (300, 2)), rng.normal(scale=5.0, size=(300, 2))
    qpos[:60, 1] = rng.integers(-4, 5, 60) * 2 * np.pi + rng.choice([0.0, -1e-16, 1e-16, -0.0], 60)
    qpos[60:66, 1] = [np.nan, np.inf, -np.inf, -0.0, 1e300, -1e-300]
    expected = np.concatenate([qpos, qvel], axis=1)
    expected[:, 1] = np.remainder(qpos[:, 1], 2 * np.pi)
    np.testing.assert_array_equal(wrapped_observations(qpos, qvel).view(np.uint64), expected.view(np.uint64))
    for dtype in (np.float32, np.float64):
        actions = rng.uniform(-3.0, 3.0, (300, 1)).astype(dtype)
        actions[:6, 0] = [np.nan, -np.inf, np.inf, -0.0, 1.0, -1.0]
        expected = np.clip(actions.astype(np.float64), -1.0, 1.0)
        np.testing.assert_array_equal(clipped_controls(actions).view(np.uint64), expected.view(np.uint64))
