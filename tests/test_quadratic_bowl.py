import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env

from sb3_wp.envs import QuadraticBowlEnv


def test_check_env_sb3_and_gymnasium():
    check_env(QuadraticBowlEnv(n_params=4, noise_std=0.1))
    gym_check_env(gym.make("sb3_wp/QuadraticBowl-v0", n_params=4).unwrapped)


def test_reward_is_minus_quadratic_cost_and_gradient_is_exact():
    env = QuadraticBowlEnv(n_params=5, matrix="random", matrix_seed=3)
    generator = np.random.default_rng(0)
    matrix = env.matrix
    w = generator.normal(size=5)
    env.reset(seed=0)
    _, reward, terminated, truncated, info = env.step(w.astype(np.float32))
    w32 = w.astype(np.float32).astype(np.float64)
    assert reward == pytest.approx(-(w32 @ matrix @ w32))
    assert terminated and not truncated and info["cost"] == pytest.approx(-reward)
    # Gradient against central finite differences of the cost.
    step = 1e-6
    numeric = [(env.cost(w + step * e) - env.cost(w - step * e)) / (2 * step) for e in np.eye(5)]
    np.testing.assert_allclose(env.gradient(w), numeric, rtol=1e-6, atol=1e-6)


def test_random_matrix_is_btb_over_n_and_seeded():
    env = QuadraticBowlEnv(n_params=4, matrix="random", matrix_seed=7)
    factor = np.random.default_rng(7).standard_normal((4, 4))
    np.testing.assert_allclose(env.matrix, factor.T @ factor / 4)
    assert not np.allclose(env.matrix, QuadraticBowlEnv(n_params=4, matrix="random", matrix_seed=8).matrix)


def test_noise_has_the_given_std_and_is_seeded():
    env = QuadraticBowlEnv(n_params=2, noise_std=0.5)
    env.reset(seed=1)
    rewards = [env.step(np.zeros(2, dtype=np.float32))[1] for _ in range(20_000)]
    assert np.std(rewards) == pytest.approx(0.5, rel=0.03)
    assert abs(np.mean(rewards)) < 0.02
    env.reset(seed=1)
    assert env.step(np.zeros(2, dtype=np.float32))[1] == rewards[0]


def test_actions_are_clipped_to_the_bound():
    env = QuadraticBowlEnv(n_params=2, action_bound=1.0)
    env.reset()
    assert env.step(np.array([5.0, 0.0], dtype=np.float32))[2 - 1] == pytest.approx(-1.0)


def test_explicit_matrix_pickle_and_render():
    matrix = np.array([[2.0, 0.5], [0.5, 1.0]])
    env = QuadraticBowlEnv(n_params=2, matrix=matrix, render_mode="rgb_array")
    clone = pickle.loads(pickle.dumps(env))
    np.testing.assert_array_equal(clone.matrix, matrix)
    env.reset()
    env.step(np.array([1.0, 1.0], dtype=np.float32))
    image = env.render()
    assert image.shape == (96, 96, 3) and image.dtype == np.uint8
