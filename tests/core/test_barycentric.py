import itertools
import re

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from experiments.swingup import FINE_GRID_CONFIG, SWINGUP_CONFIG, evaluate_swingup
from sb3_wp import WeightPerturbation
from sb3_wp.algorithm import PAPER_UPDATE
from sb3_wp.envs.wrappers import angle_as_cos_sin
from sb3_wp.policies import BarycentricPolicy

ACTION_SPACE = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
CARTPOLE = "sb3_wp/CartPoleSwingUp-v0"


def make_policy(low, high, n_points, periodic=None, output_dim=1):
    observation_space = spaces.Box(-np.inf, np.inf, shape=(len(low),), dtype=np.float32)
    action_space = spaces.Box(-1.0, 1.0, shape=(output_dim,), dtype=np.float32)
    return BarycentricPolicy(observation_space, action_space, low=low, high=high, n_points=n_points, periodic=periodic)


def reference_weights(policy, state):
    """
    Slow reference: find the Kuhn simplex holding the query by trying all d! simplices of its cell and
    solving for barycentric coordinates with a linear solve; returns {flat vertex index: weight}.
    """
    low, high = np.array(policy.low), np.array(policy.high)
    n_points, periodic = np.array(policy.n_points), np.array(policy.periodic)
    dims = len(low)
    spacing = np.where(periodic, (high - low) / n_points, (high - low) / (n_points - 1))
    coordinate = np.empty(dims)
    cell = np.empty(dims, dtype=int)
    for i in range(dims):
        if periodic[i]:
            u = ((state[i] - low[i]) % (high[i] - low[i])) / spacing[i]
            cell[i] = min(int(np.floor(u)), n_points[i] - 1)
        else:
            u = (min(max(state[i], low[i]), high[i]) - low[i]) / spacing[i]
            cell[i] = min(int(np.floor(u)), n_points[i] - 2)
        coordinate[i] = u - cell[i]
    for permutation in itertools.permutations(range(dims)):
        corners = [np.zeros(dims)]
        for axis in permutation:
            corners.append(corners[-1] + np.eye(dims)[axis])
        system = np.vstack([np.array(corners).T, np.ones(dims + 1)])
        weights = np.linalg.solve(system, np.append(coordinate, 1.0))
        if np.all(weights >= -1e-9):
            result = {}
            for corner, weight in zip(corners, weights):
                index = cell + corner.astype(int)
                index = np.where(periodic, index % n_points, index)
                flat = int(np.ravel_multi_index(tuple(index), tuple(n_points)))
                result[flat] = result.get(flat, 0.0) + weight
            return result
    raise AssertionError("no simplex of the cell contains the query")


grids = st.integers(1, 4).flatmap(
    lambda dims: st.tuples(
        st.lists(st.floats(-5, 5), min_size=dims, max_size=dims),
        st.lists(st.floats(0.5, 5), min_size=dims, max_size=dims),
        st.lists(st.integers(2, 5), min_size=dims, max_size=dims),
        st.integers(0, 2**31 - 1),
    )
)


def vertex_coordinates(policy):
    axes = [np.linspace(lo, hi, n) for lo, hi, n in zip(policy.low, policy.high, policy.n_points)]
    return np.array(list(itertools.product(*axes)))


@settings(max_examples=40, deadline=None)
@given(grids)
def test_reproduces_affine_functions_inside_and_projected_outside(grid):
    low, width, n_points, seed = grid
    high = [lo + w for lo, w in zip(low, width)]
    policy = make_policy(low, high, n_points, output_dim=2)
    rng = np.random.default_rng(seed)
    slope, intercept = rng.normal(size=(len(low), 2)), rng.normal(size=2)
    values = vertex_coordinates(policy) @ slope + intercept
    params = th.as_tensor(values.reshape(1, -1)).expand(64, -1)
    inside = rng.uniform(low, high, size=(64, len(low)))
    outputs = policy.forward_batch(th.as_tensor(inside), params).numpy()
    np.testing.assert_allclose(outputs, inside @ slope + intercept, atol=1e-9)
    outside = inside + rng.choice([-1.0, 0.0, 1.0], size=inside.shape) * 3 * np.array(width)
    outputs = policy.forward_batch(th.as_tensor(outside), params).numpy()
    np.testing.assert_allclose(outputs, np.clip(outside, low, high) @ slope + intercept, atol=1e-9)


def cartpole_policy():
    kwargs = SWINGUP_CONFIG["policy_kwargs"]
    return make_policy(kwargs["low"], kwargs["high"], kwargs["n_points"], kwargs["periodic"])


def random_states(rng, n):
    # Spread beyond the grid in every dimension, angles over several turns.
    return rng.uniform([-3, -10, -6, -15], [3, 10, 6, 15], size=(n, 4))


def test_weights_form_one_simplex():
    policy = cartpole_policy()
    states = random_states(np.random.default_rng(0), 2_000)
    vertices, weights = policy.vertices_and_weights(th.as_tensor(states))
    assert vertices.shape == weights.shape == (2_000, 5)
    assert th.all(weights >= 0)
    np.testing.assert_allclose(weights.sum(dim=1).numpy(), 1.0, atol=1e-12)
    assert th.all((vertices >= 0) & (vertices < policy.n_vertices))
    for row_vertices, row_weights in zip(vertices, weights):
        assert len(set(row_vertices[row_weights > 0].tolist())) == int((row_weights > 0).sum())


def test_agrees_with_slow_reference():
    policy = cartpole_policy()
    rng = np.random.default_rng(1)
    states = random_states(rng, 200)
    params = th.as_tensor(rng.normal(size=(200, policy.n_params)))
    outputs = policy.forward_batch(th.as_tensor(states), params).numpy()[:, 0]
    for state, row, output in zip(states, params.numpy(), outputs):
        expected = sum(weight * row[vertex] for vertex, weight in reference_weights(policy, state).items())
        assert output == pytest.approx(expected, abs=1e-9)


def test_gradient_with_respect_to_parameters_is_the_weights():
    policy = cartpole_policy()
    rng = np.random.default_rng(2)
    states = random_states(rng, 16)
    params = th.as_tensor(rng.normal(size=(16, policy.n_params)), dtype=th.float64).requires_grad_(True)
    policy.forward_batch(th.as_tensor(states), params).sum().backward()
    for state, gradient in zip(states, params.grad.numpy()):
        expected = np.zeros(policy.n_params)
        for vertex, weight in reference_weights(policy, state).items():
            expected[vertex] = weight
        np.testing.assert_allclose(gradient, expected, atol=1e-12)


def test_angle_wraps_continuously():
    policy = cartpole_policy()
    rng = np.random.default_rng(3)
    params = th.as_tensor(rng.normal(size=(1, policy.n_params))).expand(100, -1)
    states = random_states(rng, 100)
    below, above, turned = states.copy(), states.copy(), states.copy()
    below[:, 1], above[:, 1] = 2 * np.pi - 1e-9, 1e-9
    turned[:, 1] += 2 * np.pi * rng.integers(-3, 4, size=100)
    out = {
        name: policy.forward_batch(th.as_tensor(s), params).numpy()
        for name, s in [("states", states), ("below", below), ("above", above), ("turned", turned)]
    }
    # Across the seam the output moves by at most (largest jump between neighbouring vertices) × distance.
    np.testing.assert_allclose(out["below"], out["above"], atol=1e-6)
    np.testing.assert_allclose(out["turned"], out["states"], atol=1e-9)


def test_batched_forward_matches_each_policy_alone():
    policy = cartpole_policy()
    rng = np.random.default_rng(4)
    for n_candidates in (1, 8, 64):
        params = th.as_tensor(rng.normal(size=(n_candidates, policy.n_params)), dtype=th.float32)
        states = th.as_tensor(random_states(rng, n_candidates), dtype=th.float32)
        batched = policy.forward_batch(states, params)
        for state, row, output in zip(states, params, batched):
            policy.set_flat_parameters(row)
            assert th.equal(policy(state.unsqueeze(0))[0], output)


def test_parameters_start_at_zero_and_count_vertices_times_outputs():
    policy = make_policy([0, 0, 0], [1, 1, 1], [3, 4, 5], output_dim=2)
    assert policy.n_params == 3 * 4 * 5 * 2
    assert th.all(policy.flat_parameters() == 0)


def test_periodic_grid_has_no_duplicate_seam_vertex():
    policy = make_policy([0.0], [2 * np.pi], [4], periodic=[True])
    params = th.tensor([[0.0, 1.0, 2.0, 3.0]], dtype=th.float64).expand(3, -1)
    states = th.tensor([[0.0], [np.pi / 2], [7 * np.pi / 4]], dtype=th.float64)
    # Vertices at 0, π/2, π, 3π/2; 7π/4 is halfway between vertex 3 and vertex 0 (= 2π).
    np.testing.assert_allclose(policy.forward_batch(states, params).numpy()[:, 0], [0.0, 1.0, 1.5])


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        (dict(), "low"),
        (dict(low=[0.0], high=[1.0, 2.0]), "low"),
        (dict(low=[0.0, 0.0], high=[1.0, np.inf]), "high"),
        (dict(low=[0.0, 1.0], high=[1.0, 1.0]), "high must exceed low"),
        (dict(low=[0.0, 0.0], high=[1.0, 1.0], n_points=1), "n_points"),
        (dict(low=[0.0, 0.0], high=[1.0, 1.0], n_points=[2, 2.5]), "n_points"),
        (dict(low=[0.0, 0.0], high=[1.0, 1.0], n_points=[2, 2], periodic=[False, True]), "n_points"),
        (dict(low=[0.0, 0.0], high=[1.0, 1.0], periodic=[1, 0]), "periodic"),
    ],
)
def test_bad_grid_raises(kwargs, name):
    observation_space = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
    with pytest.raises(ValueError, match=name):
        BarycentricPolicy(observation_space, ACTION_SPACE, **kwargs)


def test_default_bounds_come_from_a_finite_observation_space():
    policy = BarycentricPolicy(spaces.Box(-1.0, 2.0, shape=(2,)), ACTION_SPACE, n_points=3)
    assert policy.low == [-1.0, -1.0] and policy.high == [2.0, 2.0]


def test_wp_alias_and_save_load(tmp_path):
    model = WeightPerturbation(
        "BarycentricPolicy", "sb3_wp/CartPoleSwingUp-v0", policy_kwargs=FINE_GRID_CONFIG["policy_kwargs"], seed=0
    )
    assert model.policy.n_params == 5 * 8 * 5 * 9
    model.policy.set_flat_parameters(th.arange(model.policy.n_params, dtype=th.float32) / 1000)
    model.save(tmp_path / "model.zip")
    loaded = WeightPerturbation.load(tmp_path / "model.zip")
    assert loaded.policy.n_points == [5, 8, 5, 9] and loaded.policy.periodic == [False, True, False, False]
    assert th.equal(loaded.policy.flat_parameters(), model.policy.flat_parameters())
    obs = np.array([[0.3, 3.0, -0.5, 1.0]])
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def swingup_controller(state, gains):
    """Energy pumping far from upright, LQR near it (Åström & Furuta style), in actions of the env (pre-clip)."""
    x, theta, x_dot, theta_dot = state
    mass, length, gravity = 1.0, 0.5, 9.81
    angle_error = (theta - np.pi + np.pi) % (2 * np.pi) - np.pi
    if abs(angle_error) < 0.8:
        return -gains @ np.array([x, angle_error, x_dot, theta_dot])
    if abs(theta_dot) < 0.1 and abs(angle_error) > 2.5:
        return 1.0  # kick the pole out of rest
    energy = 0.5 * mass * length**2 * theta_dot**2 - mass * gravity * length * np.cos(theta)
    return -2.0 * (mass * gravity * length - energy) * theta_dot * np.cos(theta) - 0.3 * x - 0.3 * x_dot


def upright_lqr_gains():
    import scipy.linalg

    cart, pole, length, gravity, force = 10.0, 1.0, 0.5, 9.81, 100.0
    mass_matrix = np.array([[cart + pole, -pole * length], [-pole * length, pole * length**2]])
    inverse = np.linalg.inv(mass_matrix)
    a = np.zeros((4, 4))
    a[0, 2] = a[1, 3] = 1.0
    a[2:, 1] = inverse @ np.array([0.0, pole * gravity * length])
    b = np.zeros((4, 1))
    b[2:, 0] = inverse @ np.array([force, 0.0])
    q, r = np.diag([0.1, 1.0, 0.01, 0.01]), np.array([[0.01]])
    riccati = scipy.linalg.solve_continuous_are(a, b, q, r)
    return np.linalg.solve(r, b.T @ riccati)[0]


def test_default_grid_represents_a_swingup_controller():
    # A hand-designed swing-up-and-balance controller sampled at the vertices of the documented grid
    # swings the pole up and balances it: the grid can express a solution (with vertex values far beyond ±1).
    model = WeightPerturbation(
        "BarycentricPolicy", "sb3_wp/CartPoleSwingUp-v0", policy_kwargs=FINE_GRID_CONFIG["policy_kwargs"], seed=0
    )
    policy, gains = model.policy, upright_lqr_gains()
    axes = [
        np.linspace(lo, hi, n, endpoint=not wraps)
        for lo, hi, n, wraps in zip(policy.low, policy.high, policy.n_points, policy.periodic)
    ]
    values = np.array([swingup_controller(vertex, gains) for vertex in itertools.product(*axes)])
    policy.set_flat_parameters(th.as_tensor(values, dtype=th.float32))
    mean_return, success_rate, _ = evaluate_swingup(model)
    assert success_rate == 1.0
    assert np.abs(values).max() > 5.0
    assert mean_return > -8.0


def test_the_cartpole_declares_its_grid_and_wp_uses_it_by_default(tmp_path):
    # The observation space is unbounded in x, ẋ and θ̇; the env's observation_grid bounds the grid.
    env = gym.make(CARTPOLE)
    assert not np.all(np.isfinite(env.observation_space.high))
    model = WeightPerturbation("BarycentricPolicy", CARTPOLE, seed=0)
    grid = env.unwrapped.observation_grid
    declared = (grid["low"], grid["high"], grid["periodic"])
    assert (model.policy.low, model.policy.high, model.policy.periodic) == declared
    # The declared box lies in the observation space, periodic exactly where the angle wraps.
    assert env.observation_space.contains(np.array(grid["low"]))
    assert env.observation_space.contains(np.array(grid["high"]))
    assert grid["periodic"] == [False, True, False, False]
    # The user's kwargs win over the declaration; a saved model rebuilds the grid without an env.
    narrow = WeightPerturbation("BarycentricPolicy", CARTPOLE, policy_kwargs=dict(high=[1.0, 2 * np.pi, 3.0, 8.0]))
    assert narrow.policy.high == [1.0, 2 * np.pi, 3.0, 8.0] and narrow.policy.low == grid["low"]
    model.save(tmp_path / "model.zip")
    loaded = WeightPerturbation.load(tmp_path / "model.zip")
    assert (loaded.policy.low, loaded.policy.high, loaded.policy.periodic) == declared


@pytest.mark.parametrize(
    "make_env",
    [
        lambda: "InvertedPendulum-v5",  # unbounded, declares nothing
        lambda: make_vec_env(CARTPOLE, wrapper_class=angle_as_cos_sin),  # the declaration is for 4 dims, not 5
        lambda: VecNormalize(make_vec_env(CARTPOLE)),  # the declaration is in raw units, not normalised ones
    ],
)
def test_without_a_grid_that_fits_the_observations_low_and_high_are_required(make_env):
    with pytest.raises(ValueError, match=r"low must be finite .*declares no observation_grid"):
        WeightPerturbation("BarycentricPolicy", make_env())


def test_the_default_grid_learns_to_swing_the_pole_up():
    # WP's swing-up hyperparameters, the policy's defaults: 5 vertices per dimension (625 parameters) over the
    # declared grid. Within 8 updates (27 200 steps; every one of seeds 0-6 did) the unperturbed policy
    # swings the pole from hanging to within the env's upright tolerance. 22.5 s, niced, at a load average of 9
    # on the 2-core container.
    hyperparameters = {
        key: SWINGUP_CONFIG[key] for key in ("learning_rate", "noise_kwargs", "n_perturbations", *PAPER_UPDATE)
    }
    env = make_vec_env(CARTPOLE, n_envs=SWINGUP_CONFIG["n_envs"], seed=0)
    model = WeightPerturbation("BarycentricPolicy", env, seed=0, **hyperparameters)
    assert model.policy.n_points == [5, 5, 5, 5]
    model.learn(25_000)
    eval_env = gym.make(CARTPOLE)
    obs, _ = eval_env.reset(seed=0)
    angles_from_upright, episode_return = [], 0.0
    for _ in range(eval_env.spec.max_episode_steps):
        obs, reward, _, _, _ = eval_env.step(model.predict(obs, deterministic=True)[0])
        angles_from_upright.append(abs(obs[1] - np.pi))
        episode_return += reward
    assert min(angles_from_upright) < eval_env.unwrapped.upright_tolerance
    assert episode_return > -20.0  # hanging still scores -39.5


@pytest.mark.parametrize(
    ("low", "high", "n_points", "periodic", "output_dim"),
    [
        ([-2.0, 0.0, -4.0, -10.0], [2.0, 2 * np.pi, 4.0, 10.0], [5, 8, 5, 9], [False, True, False, False], 1),
        ([-2.0, 0.0, -4.0, -10.0], [2.0, 2 * np.pi, 4.0, 10.0], [2, 8, 2, 9], [False, True, False, False], 1),
        ([-1.0], [1.0], [4], None, 2),
        (
            [0.0, -1.0, -1.0, 0.0, -3.0, 1.0],
            [1.0, 1.0, 2.0, 1.0, 3.0, 2.0],
            [3, 4, 3, 5, 2, 3],
            [True] + [False] * 5,
            3,
        ),
    ],
)
def test_numpy_forward_equals_torch_bit_for_bit(low, high, n_points, periodic, output_dim):
    policy = make_policy(low, high, n_points, periodic, output_dim)
    low_array, high_array = np.array(low), np.array(high)
    rng = np.random.default_rng(0)
    states = rng.uniform(low_array - 1.0, high_array + 1.0, size=(2000, len(low)))
    # Vertices, faces and the seam of periodic dimensions, where the rounding cases live.
    cells = np.array(n_points) - np.where(np.array(periodic or [False] * len(low)), 0, 1)
    states[:400] = low_array + rng.integers(0, cells + 1, size=(400, len(low))) * (high_array - low_array) / cells
    states[400:500, 0] = high_array[0] + rng.choice([0.0, -1e-16, 1e-16], size=100)
    params = th.randn(len(states), policy.n_params, generator=th.Generator().manual_seed(1))
    with th.inference_mode():
        expected = policy.forward_batch(th.from_numpy(states.astype(np.float32)), params).numpy()
    outputs = policy.forward_batch_numpy(states.astype(np.float32), params.numpy())
    # Bit patterns, signed zeros included.
    np.testing.assert_array_equal(np.signbit(outputs), np.signbit(expected))
    np.testing.assert_array_equal(outputs, expected)
    with th.inference_mode():
        outputs = policy.outputs_to_actions(th.from_numpy(expected)).numpy()
    np.testing.assert_array_equal(policy.batched_actions(states, params), np.clip(outputs, -1.0, 1.0))


def test_state_dict_holds_the_vertex_values_only():
    # The grid is rebuilt from the constructor parameters: its buffers are not saved.
    policy = make_policy([-1.0, 0.0], [1.0, 2 * np.pi], [3, 4], periodic=[False, True])
    assert policy.normalize_observations is False
    assert set(policy.state_dict()) == {name for name, _ in policy.named_parameters()} == {"vertex_values"}


def test_squash_output_tanh_rescales_the_interpolated_value_into_the_bounds():
    observation_space = spaces.Box(-np.inf, np.inf, shape=(1,), dtype=np.float32)
    action_space = spaces.Box(np.array([-1.0, 0.0]), np.array([3.0, 0.5]), dtype=np.float32)
    values = np.array([[-2.0, 0.3], [0.5, 1.5], [2.0, -0.7]])  # at the vertices 0, 0.5, 1
    states = np.array([[-0.5], [0.0], [0.25], [0.8], [1.0], [1.5]], dtype=np.float32)
    params = th.as_tensor(values.reshape(1, -1)).expand(len(states), -1)
    clipped_states = np.clip(states[:, 0], 0.0, 1.0)
    outputs = np.stack([np.interp(clipped_states, [0.0, 0.5, 1.0], values[:, i]) for i in range(2)], axis=1)
    squashed = BarycentricPolicy(observation_space, action_space, low=[0.0], high=[1.0], n_points=3, squash_output=True)
    expected = action_space.low + (np.tanh(outputs) + 1.0) / 2.0 * (action_space.high - action_space.low)
    np.testing.assert_allclose(squashed.batched_actions(states, params), expected, atol=1e-6)
    clipped = BarycentricPolicy(observation_space, action_space, low=[0.0], high=[1.0], n_points=3)
    assert clipped.squash_output is False
    np.testing.assert_allclose(
        clipped.batched_actions(states, params), np.clip(outputs, action_space.low, action_space.high), atol=1e-6
    )


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (
            dict(),
            "low must be finite (the observation space's bounds are not, and the env declares no observation_grid):"
            " pass 2 finite numbers, got [-inf, -inf]",
        ),
        (
            dict(low=[0.0, 0.0], high=[1.0, np.inf]),
            "high must be finite (it is not): pass 2 finite numbers, got [1.0, inf]",
        ),
        (
            dict(low=[np.nan, 0.0], high=[1.0, 1.0]),
            "low must be finite (it is not): pass 2 finite numbers, got [nan, 0.0]",
        ),
        (dict(low=[0.0, 0.0], high=[1.0]), "high must be a list of 2 numbers, got [1.0]"),
        (
            dict(low=[0.0, 0.0], high=[1.0, 1.0], n_points=[3, 3, 3]),
            "n_points must be an integer or a list of 2 integers, got [3, 3, 3]",
        ),
    ],
)
def test_bad_grid_messages_name_the_argument_and_what_it_takes(kwargs, message):
    observation_space = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        BarycentricPolicy(observation_space, ACTION_SPACE, **kwargs)


def test_default_bounds_of_a_multidimensional_space_are_flattened_and_kept_in_float64():
    low = np.array([[0.1, -0.3], [0.7, 2.0]], dtype=np.float32)
    high = low + np.array([[0.6, 1.1], [0.2, 3.3]], dtype=np.float32)
    n_points = [3, 2, 4, 2]
    policy = BarycentricPolicy(spaces.Box(low, high, dtype=np.float32), ACTION_SPACE, n_points=n_points).double()
    low64, high64 = low.reshape(-1).astype(np.float64), high.reshape(-1).astype(np.float64)
    assert policy.low == low64.tolist() and policy.high == high64.tolist() and policy.n_points == n_points
    # An affine function sampled at the vertices is reproduced to float64 accuracy, not float32's.
    rng = np.random.default_rng(5)
    slope, intercept = rng.normal(size=4), rng.normal()
    axes = [np.linspace(lo, hi, n) for lo, hi, n in zip(low64, high64, n_points)]
    values = np.array(list(itertools.product(*axes))) @ slope + intercept
    states = rng.uniform(low64, high64, size=(64, 4))
    params = th.as_tensor(values.reshape(1, -1)).expand(64, -1)
    outputs = policy.forward_batch(th.as_tensor(states), params).numpy()[:, 0]
    np.testing.assert_allclose(outputs, states @ slope + intercept, rtol=0, atol=1e-12)


def test_explicit_bounds_are_kept_as_floats_and_a_scalar_n_points_applies_to_every_dimension():
    policy = make_policy([0, -1], [2, 1], 3)
    assert policy.low == [0.0, -1.0] and policy.high == [2.0, 1.0] and policy.n_points == [3, 3]
    assert all(type(bound) is float for bound in policy.low + policy.high)


def test_rebuilt_from_its_constructor_parameters_it_acts_identically():
    # The space is finite, unlike the grid given: a rebuild that fell back on its bounds would differ.
    observation_space = spaces.Box(-5.0, 5.0, shape=(3,), dtype=np.float32)
    action_space = spaces.Box(np.array([-2.0, 0.0]), np.array([2.0, 1.0]), dtype=np.float32)
    kwargs = dict(low=[-1.0, 0.0, -3.0], high=[2.0, 2 * np.pi, 3.0], n_points=[3, 5, 2], periodic=[False, True, False])
    policy = BarycentricPolicy(observation_space, action_space, squash_output=True, **kwargs)
    rebuilt = BarycentricPolicy(**policy._get_constructor_parameters())
    for name, value in kwargs.items():
        assert getattr(rebuilt, name) == value, name
    assert rebuilt.squash_output is True and rebuilt.n_params == 3 * 5 * 2 * 2
    rng = np.random.default_rng(6)
    params = th.as_tensor(rng.normal(size=(50, policy.n_params)), dtype=th.float32)
    states = rng.uniform(-5, 5, size=(50, 3)).astype(np.float32)
    np.testing.assert_array_equal(rebuilt.batched_actions(states, params), policy.batched_actions(states, params))
