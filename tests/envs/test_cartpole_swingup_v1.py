"""sb3_wp/CartPoleSwingUp-v1 against v0 and against MuJoCo stepped by hand; end-stop contact in both versions."""

import pickle

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gymnasium_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from sb3_wp.envs import CartPoleSwingUpEnv, CartPoleSwingUpV1Env
from sb3_wp.envs.cartpole_swingup_v0 import DEFAULT_XML, touching_stop
from sb3_wp.envs.cartpole_swingup_v1 import stop_charge

V0, V1 = "sb3_wp/CartPoleSwingUp-v0", "sb3_wp/CartPoleSwingUp-v1"
STOP, DT, EPISODE_STEPS = 2.0, 0.02, 200
#: Full force right into the stop, then back left through the track and into the other stop.
INTO_THE_STOPS = np.concatenate([np.ones(60), -np.ones(80), np.ones(60)])[:, None]


def hand_stepped(actions):
    """MuJoCo stepped one physics step at a time: the observation and the cart position at every physics step."""
    model = mujoco.MjModel.from_xml_path(DEFAULT_XML)
    data = mujoco.MjData(model)
    observations, positions = [], []
    for action in actions:
        data.ctrl[:] = action
        steps = []
        for _ in range(2):
            mujoco.mj_step(model, data)
            steps.append(data.qpos[0])
        positions.append(steps)
        observations.append(np.array([data.qpos[0], data.qpos[1] % (2 * np.pi), *data.qvel]))
    return np.array(observations), np.array(positions)


def run(env, actions):
    env.reset(seed=0)
    steps = [env.step(action) for action in actions]
    return steps


def test_v0_steps_as_before_and_reports_every_physics_step_against_the_stop():
    expected_obs, positions = hand_stepped(INTO_THE_STOPS)
    steps = run(CartPoleSwingUpEnv(), INTO_THE_STOPS)
    # Bitwise: v0 is the physics the paper studies ran on.
    np.testing.assert_array_equal(np.array([step[0] for step in steps]), expected_obs)
    touched = np.array([step[4]["touching_stop"] for step in steps])
    np.testing.assert_array_equal(touched, (np.abs(positions) >= STOP).any(axis=1))
    assert (positions >= STOP).any() and (positions <= -STOP).any()  # both stops were hit
    # A touch between two control steps counts, though the observation after it is back off the stop.
    assert (touched & (np.abs(expected_obs[:, 0]) < STOP)).any()
    assert not any(step[2] for step in steps)  # v0 does not end there


def test_touching_stop_works_on_one_state_and_on_batches():
    assert touching_stop(2.0, STOP) and not touching_stop(-1.999, STOP)
    positions = np.random.default_rng(0).uniform(-2.1, 2.1, size=(5, 3, 2))
    np.testing.assert_array_equal(
        touching_stop(positions, STOP), np.vectorize(lambda x: bool(touching_stop(x, STOP)))(positions)
    )


def test_stop_charge_is_the_hanging_cost_for_the_steps_left_on_one_env_and_on_batches():
    assert stop_charge(True, 150, 1.0, DT) == pytest.approx(4 * np.pi**2 * 150 / EPISODE_STEPS)
    assert stop_charge(False, 150, 1.0, DT) == 0.0
    touched, steps_left = np.array([True, False, True]), np.array([0, 10, 199])
    np.testing.assert_allclose(stop_charge(touched, steps_left, 2.0, DT), [0.0, 0.0, 2.0 * np.pi**2 * DT * 199])


def test_v1_ends_at_the_first_touch_and_charges_hanging_for_the_time_left():
    v0_steps = run(gym.make(V0), INTO_THE_STOPS)
    env = gym.make(V1)
    env.reset(seed=0)
    rewards = []
    for t, action in enumerate(INTO_THE_STOPS, start=1):
        obs, reward, terminated, truncated, info = env.step(action)
        rewards.append(reward)
        np.testing.assert_array_equal(obs, v0_steps[t - 1][0])
        if terminated:
            break
    first_touch = next(i for i, step in enumerate(v0_steps, start=1) if step[4]["touching_stop"])
    assert t == first_touch and terminated and not truncated and info["touching_stop"]
    v0_rewards = [step[1] for step in v0_steps[:t]]
    np.testing.assert_array_equal(rewards[:-1], v0_rewards[:-1])
    # Hanging still at the centre costs w_θ π² Δt per step (v0's docstring: -4π² over the 4 s).
    hanging_per_step = -v0_hanging_return() / EPISODE_STEPS
    assert info["cost_stop"] == pytest.approx(hanging_per_step * (EPISODE_STEPS - t), rel=1e-3)
    assert rewards[-1] == pytest.approx(v0_rewards[-1] - info["cost_stop"], abs=1e-12)


def v0_hanging_return():
    env = gym.make(V0)
    env.reset(seed=0)
    return sum(env.step(np.zeros(1, np.float32))[1] for _ in range(EPISODE_STEPS))


def test_v1_is_v0_for_a_policy_that_stays_off_the_stops():
    rng = np.random.default_rng(1)
    actions = rng.uniform(-0.2, 0.2, size=(EPISODE_STEPS, 1)).astype(np.float32)
    v0, v1 = run(gym.make(V0), actions), run(gym.make(V1), actions)
    assert not any(step[4]["touching_stop"] for step in v1)
    for before, after in zip(v0, v1, strict=True):
        np.testing.assert_array_equal(before[0], after[0])
        assert before[1:4] == after[1:4] and after[4]["cost_stop"] == 0.0
    assert v1[-1][3]  # truncated by the TimeLimit, at 200 steps


def test_v1_charges_for_the_horizon_it_is_given():
    env = gym.make(V1, max_episode_steps=300, episode_steps=300)
    env.reset(seed=0)
    steps, terminated = 0, False
    while not terminated:
        *_, terminated, _, info = env.step(np.ones(1, np.float32))
        steps += 1
    assert info["cost_stop"] == pytest.approx(np.pi**2 * DT * (300 - steps))
    for value in (0, 2.5, True):
        with pytest.raises(ValueError, match="episode_steps"):
            CartPoleSwingUpV1Env(episode_steps=value)


@pytest.mark.parametrize("horizon_after_touch", [0, -3])
def test_a_touch_at_or_past_the_horizon_is_charged_nothing(horizon_after_touch):
    """No time is left to hang for: the charge is 0, never negative, and the reward is v0's."""
    touch = next(t for t, step in enumerate(run(gym.make(V0), INTO_THE_STOPS), 1) if step[4]["touching_stop"])
    v0_reward = run(gym.make(V0), INTO_THE_STOPS[:touch])[-1][1]
    env = CartPoleSwingUpV1Env(episode_steps=touch + horizon_after_touch)
    *_, (_, reward, terminated, _, info) = run(env, INTO_THE_STOPS[:touch])
    assert terminated and info["touching_stop"] and info["cost_stop"] == 0.0 and reward == v0_reward


def test_one_step_episodes_are_accepted():
    env = gym.make(V1, max_episode_steps=1, episode_steps=1)
    env.reset(seed=0)
    *_, truncated, info = env.step(np.zeros(1, np.float32))
    assert truncated and info["cost_stop"] == 0.0


def test_v1_passes_the_checkers_pickles_and_is_deterministic():
    env = CartPoleSwingUpV1Env(force_limit=60.0, episode_steps=150, reset_noise_scale=0.05)
    sb3_check_env(env)
    gymnasium_check_env(env, skip_render_check=True)
    clone = pickle.loads(pickle.dumps(env))
    assert clone.episode_steps == 150 and clone.force_limit == 60.0
    first, second = run(env, INTO_THE_STOPS[:40]), run(clone, INTO_THE_STOPS[:40])
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a[0], b[0])
        assert a[1:4] == b[1:4]
    assert gym.make(V1).spec.max_episode_steps == EPISODE_STEPS


def test_v1_counts_steps_upright_in_a_row_for_success_on_one_env_and_in_the_batch():
    from sb3_wp.envs import RolloutVecEnv

    # A wide upright band and a short success time: the swinging pole enters and leaves the band many times,
    # so the count of steps upright in a row and the count of steps taken part ways.
    kwargs = dict(upright_tolerance=2.5, success_duration=0.1, reset_noise_scale=0.2)
    actions = np.sign(np.sin(np.arange(300) / 9.0))[:, None, None].repeat(3, axis=1).astype(np.float32) * 0.6
    venv = RolloutVecEnv(V1, 3, env_kwargs=kwargs)
    venv.seed(2)
    venv.reset()
    env = gym.make(V1, **kwargs)
    env.reset(seed=2)
    success, angles = [], []
    for action in actions:
        _, _, terminated, truncated, infos, _ = venv.step_arrays(action)
        _, _, single_terminated, _, info = env.step(action[0])
        assert infos["is_success"][0] == info["is_success"] and terminated[0] == single_terminated
        success.append(info["is_success"])
        angles.append(abs(env.unwrapped.physics.angle_from_upright()))
        if terminated[0] or truncated[0]:
            break
    success, angles = np.array(success), np.array(angles)
    # The reference: success after 5 control steps (0.1 s) in a row within the band.
    inside = angles <= 2.5
    in_a_row = np.zeros(len(inside), dtype=int)
    for step, upright in enumerate(inside):
        in_a_row[step] = (in_a_row[step - 1] + 1 if step else 1) if upright else 0
    np.testing.assert_array_equal(success, in_a_row >= 5)
    assert success.any() and (~success[np.argmax(success) :]).any(), "success must come and go"
