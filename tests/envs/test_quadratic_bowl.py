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


def test_documented_defaults():
    env = QuadraticBowlEnv()
    assert env.n_params == 2 and env.noise_std == 0.0 and env.action_bound == 10.0 and env.render_mode is None
    np.testing.assert_array_equal(env.matrix, np.eye(2))
    assert env.observation_space == gym.spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32)
    assert env.action_space == gym.spaces.Box(-10.0, 10.0, shape=(2,), dtype=np.float32)
    factor = np.random.default_rng(0).standard_normal((3, 3))
    np.testing.assert_allclose(QuadraticBowlEnv(n_params=3, matrix="random").matrix, factor.T @ factor / 3)
    assert QuadraticBowlEnv(n_params=np.int64(3)).n_params == 3
    integer_matrix = QuadraticBowlEnv(n_params=2, matrix=[[2, 1], [1, 2]]).matrix
    assert integer_matrix.dtype == np.float64 and integer_matrix.tolist() == [[2.0, 1.0], [1.0, 2.0]]


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(n_params=True), "n_params must be an integer >= 1, got True"),
        (dict(n_params=1.5), "n_params must be an integer >= 1, got 1.5"),
        (dict(n_params=0), "n_params must be an integer >= 1, got 0"),
        (dict(noise_std=float("nan")), "noise_std must be a finite number >= 0, got nan"),
        (dict(noise_std=float("inf")), "noise_std must be a finite number >= 0, got inf"),
        (dict(noise_std=-0.5), "noise_std must be a finite number >= 0, got -0.5"),
        (dict(action_bound=-1.0), "action_bound must be a positive finite number, got -1.0"),
        (dict(action_bound=float("inf")), "action_bound must be a positive finite number, got inf"),
        (dict(render_mode="human"), "render_mode must be None or 'rgb_array', got 'human'"),
        (dict(matrix="diagonal"), "matrix must be 'identity', 'random' or a symmetric PSD array, got 'diagonal'"),
        (dict(matrix=np.ones((2, 3))), "matrix must be square with shape (2, 2), got (2, 3)"),
        (dict(matrix=np.array([[1.0, np.inf], [np.inf, 1.0]])), "matrix must be finite"),
        (dict(matrix=np.array([[1.0, 0.0], [1e-6, 1.0]])), "matrix must be symmetric"),
        (dict(matrix=np.diag([1.0, -0.25])), "matrix must be positive semi-definite, its smallest eigenvalue is -0.25"),
    ],
)
def test_bad_arguments_are_refused_with_their_exact_message(kwargs, message):
    with pytest.raises(ValueError) as error:
        QuadraticBowlEnv(**(dict(n_params=2) | kwargs))
    assert str(error.value) == message


@pytest.mark.parametrize(
    "matrix, accepted",
    [
        # Symmetry is checked to rounding error: a 1e-14 asymmetry is rounding, 1e-9 is not.
        (np.array([[1.0, 0.5], [0.5 + 1e-14, 1.0]]), True),
        (np.array([[1.0, 0.5], [0.5 + 1e-9, 1.0]]), False),
        # Definiteness is relative to the largest eigenvalue's magnitude, never finer than 1e-10.
        (np.diag([1.0, -1e-11]), True),
        (np.diag([1.0, -1e-9]), False),
        (np.diag([1.0, -1.5e-10]), False),
        (np.diag([1e-3, -1e-11]), True),
        (np.diag([1e6, -1e-5]), True),
        (np.diag([1e6, -1e-3]), False),
    ],
)
def test_matrix_checks_tolerate_rounding_only(matrix, accepted):
    if accepted:
        np.testing.assert_array_equal(QuadraticBowlEnv(n_params=2, matrix=matrix).matrix, matrix)
    else:
        with pytest.raises(ValueError, match=r"^matrix must be"):
            QuadraticBowlEnv(n_params=2, matrix=matrix)


def test_step_is_float64_clipped_per_coordinate_and_draws_noise_from_the_env_rng():
    from gymnasium.utils.seeding import np_random

    matrix = np.array([[2.0, 0.3, 0.0], [0.3, 1.0, 0.1], [0.0, 0.1, 0.5]])
    env = QuadraticBowlEnv(n_params=3, matrix=matrix, action_bound=1.0)
    observation, info = env.reset(seed=4)
    assert observation.dtype == np.float32 and observation.tolist() == [1.0] and info == {}
    state = env.np_random.bit_generator.state
    action = np.array([[5.0, -7.0, 0.123456789012345]])  # float64, extra leading axis
    observation, reward, terminated, truncated, info = env.step(action)
    clipped = np.array([1.0, -1.0, 0.123456789012345])
    assert reward == -(clipped @ matrix @ clipped) and info == {"cost": -reward, "noise": 0.0}
    assert observation.dtype == np.float32 and observation.tolist() == [1.0] and terminated and not truncated
    assert env.np_random.bit_generator.state == state, "a noise-free bowl draws no random numbers"

    noisy = QuadraticBowlEnv(n_params=3, matrix=matrix, noise_std=0.5)
    noisy.reset(seed=4)
    reference, _ = np_random(4)
    for _ in range(3):
        _, reward, _, _, info = noisy.step(np.zeros(3))
        assert info["noise"] == 0.5 * reference.standard_normal() and reward == info["noise"]


def _red_block(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rows, columns = np.nonzero(np.all(image == (220, 30, 30), axis=-1))
    return rows, columns


@pytest.mark.parametrize("n_params, held", [(1, 0.0), (2, 0.0), (3, 4.0)])
def test_render_shades_the_cost_over_the_first_two_coordinates(n_params, held):
    bound, size = 10.0, 96
    env = QuadraticBowlEnv(n_params=n_params, render_mode="rgb_array")
    assert QuadraticBowlEnv(n_params=n_params).render() is None
    env.reset(seed=0)
    before = env.render()
    rows, columns = _red_block(before)
    assert len(rows) == 9 and set(columns) == {47, 48, 49}, "marker at w = 0 before any step"
    action = np.array([-5.0, 2.5, held][:n_params], dtype=np.float32)
    env.step(action)
    image = env.render()
    assert image.shape == (size, size, 3) and image.dtype == np.uint8
    # The marker: a 3 x 3 block centred on the action's pixel (x to the right, y up).
    rows, columns = _red_block(image)
    pixel = (size - 1) * (action[:2] + bound) / (2 * bound)
    assert len(rows) == 9 and np.ptp(rows) == 2 and np.ptp(columns) == 2
    assert abs(columns.mean() - pixel[0]) <= 1
    expected_row = size - 1 - (pixel[1] if n_params > 1 else (size - 1) / 2)
    assert abs(rows.mean() - expected_row) <= 1
    # Elsewhere grey, white at the minimum and black at the costliest pixel: for the identity the shade
    # is 255 (1 - sqrt(cost / max cost)) with cost = x^2 + y^2 + held^2 in closed form.
    grid = np.linspace(-bound, bound, size)
    x, y = np.meshgrid(grid, grid[::-1] if n_params > 1 else np.zeros(size))
    cost = x**2 + y**2 + held**2
    expected = 255 * (1 - np.sqrt(cost / cost.max()))
    grey = np.ones((size, size), dtype=bool)
    grey[rows, columns] = False
    assert np.all(image[grey] == image[grey][:, :1])
    np.testing.assert_allclose(image[..., 0][grey], expected[grey], atol=1.0)


@pytest.mark.parametrize(
    "corner, rows, columns", [((10.0, 10.0), {0, 1}, {94, 95}), ((-10.0, -10.0), {94, 95}, {0, 1})]
)
def test_render_marker_is_cut_at_the_image_edge(corner, rows, columns):
    env = QuadraticBowlEnv(n_params=2, render_mode="rgb_array")
    env.reset()
    env.step(np.array(corner, dtype=np.float32))
    found_rows, found_columns = _red_block(env.render())
    assert len(found_rows) == 4 and set(found_rows) == rows and set(found_columns) == columns


def test_render_of_a_flat_bowl_is_white():
    env = QuadraticBowlEnv(n_params=2, matrix=np.zeros((2, 2)), render_mode="rgb_array")
    env.reset()
    env.step(np.array([3.0, 3.0], dtype=np.float32))
    image = env.render()
    rows, columns = _red_block(image)
    grey = np.ones(image.shape[:2], dtype=bool)
    grey[rows, columns] = False
    assert len(rows) == 9 and np.all(image[grey] == 255)


def test_render_puts_y_up_for_a_tilted_bowl():
    """An off-diagonal term makes the shade tell x from y and up from down: check it against xᵀAx in closed form."""
    bound, size = 10.0, 96
    matrix = np.array([[2.0, 0.8], [0.8, 1.0]])
    env = QuadraticBowlEnv(n_params=2, matrix=matrix, render_mode="rgb_array")
    env.reset()
    env.step(np.array([-9.0, -9.0], dtype=np.float32))  # the marker in a corner, away from the checks below
    image = env.render()[..., 0].astype(float)
    grid = np.linspace(-bound, bound, size)
    x, y = np.meshgrid(grid, grid[::-1])
    cost = matrix[0, 0] * x**2 + 2 * matrix[0, 1] * x * y + matrix[1, 1] * y**2
    expected = 255 * (1 - np.sqrt(cost / cost.max()))
    np.testing.assert_allclose(image[:80, 16:], expected[:80, 16:], atol=1.0)
