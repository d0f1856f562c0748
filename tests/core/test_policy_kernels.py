"""The policies' compiled forward passes against naive loops that follow the float operations the docstrings state."""

import numpy as np
import pytest
from gymnasium import spaces

from sb3_wp.policies import BarycentricPolicy, LinearPolicy
from sb3_wp.policies.barycentric import barycentric_outputs
from sb3_wp.policies.linear import linear_outputs


def naive_linear_outputs(obs, params, output_dim, bias):
    """Each output the sum of its products in index order from the first, in the parameters' dtype, then the bias."""
    dtype = params.dtype.type
    outputs = np.empty((len(obs), output_dim), dtype=params.dtype)
    obs_dim = obs.shape[1]
    for k in range(len(obs)):
        for j in range(output_dim):
            products = [dtype(params[k, j * obs_dim + i]) * dtype(obs[k, i]) for i in range(obs_dim)]
            total = products[0]
            for product in products[1:]:
                total = dtype(total + product)
            outputs[k, j] = dtype(total + params[k, output_dim * obs_dim + j]) if bias else total
    return outputs


def naive_barycentric_outputs(policy, obs, params):
    """
    Query by query in Python floats: the grid coordinate, clipped or wrapped, the cell, the fractions sorted in
    decreasing order (ties in index order), the Kuhn simplex's vertices from their grid coordinates (wrapped modulo
    the vertices of a periodic dimension) and the weights ``1 - f_1, f_1 - f_2, ..., f_d``, each negated difference.
    """
    low, high = np.array(policy.low), np.array(policy.high)
    n_points, periodic = np.array(policy.n_points), np.array(policy.periodic)
    cells = n_points - np.where(periodic, 0, 1)
    strides = [int(np.prod(n_points[i + 1 :])) for i in range(len(n_points))]
    dtype = params.dtype.type
    outputs = np.empty((len(obs), policy.output_dim), dtype=params.dtype)
    for k, state in enumerate(obs):
        coordinates, bases = [], []
        for i, value in enumerate(state.tolist()):
            u = (value - float(low[i])) * float(cells[i] / (high[i] - low[i]))
            u = u % float(cells[i]) if periodic[i] else min(max(u, 0.0), float(cells[i]))
            coordinates.append(u)
            bases.append(min(float(np.floor(u)), float(cells[i] - 1)))
        fractions = [u - b for u, b in zip(coordinates, bases, strict=True)]
        order = sorted(range(len(state)), key=lambda i: -fractions[i])
        padded = [1.0] + [fractions[i] for i in order] + [0.0]
        weights = [-(padded[r + 1] - padded[r]) for r in range(len(state) + 1)]
        point = [int(b) for b in bases]
        vertices = [sum(p * s for p, s in zip(point, strides, strict=True))]
        for i in order:
            point[i] += 1
            vertices.append(sum((p % n) * s for p, n, s in zip(point, n_points, strides, strict=True)))
        for j in range(policy.output_dim):
            products = [dtype(params[k, v * policy.output_dim + j]) * dtype(w) for v, w in zip(vertices, weights)]
            total = products[0]
            for product in products[1:]:
                total = dtype(total + product)
            outputs[k, j] = total
    return outputs


def assert_same_bits(actual, expected):
    assert actual.dtype == expected.dtype
    np.testing.assert_array_equal(actual.view(np.uint8), expected.view(np.uint8))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize(("obs_dim", "output_dim", "bias"), [(1, 1, False), (3, 2, True), (17, 6, True)])
def test_linear_kernel_equals_the_naive_loop_bit_for_bit(obs_dim, output_dim, bias, dtype):
    rng = np.random.default_rng(obs_dim)
    obs = rng.normal(scale=4.0, size=(64, obs_dim)).astype(np.float32)
    obs[:8] = 0.0  # signed zeros of the products
    params = (3 * rng.normal(size=(64, output_dim * (obs_dim + bias)))).astype(dtype)
    params[8:16] = -0.0
    assert_same_bits(linear_outputs(obs, params, output_dim, bias), naive_linear_outputs(obs, params, output_dim, bias))
    observation_space = spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float32)
    action_space = spaces.Box(-np.inf, np.inf, shape=(output_dim,), dtype=np.float32)
    policy = LinearPolicy(observation_space, action_space, bias=bias)
    assert_same_bits(policy.forward_batch_numpy(obs, params), naive_linear_outputs(obs, params, output_dim, bias))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize(
    ("low", "high", "n_points", "periodic", "output_dim"),
    [
        ([-2.0, 0.0, -4.0, -10.0], [2.0, 2 * np.pi, 4.0, 10.0], [5, 8, 5, 9], [False, True, False, False], 1),
        ([-1.0], [1.0], [4], [False], 2),
        ([0.0, -1.0, 0.0], [1.0, 2.0, 3.0], [3, 4, 5], [True, False, True], 3),
    ],
)
def test_barycentric_kernel_equals_the_naive_loop_bit_for_bit(low, high, n_points, periodic, output_dim, dtype):
    observation_space = spaces.Box(-np.inf, np.inf, shape=(len(low),), dtype=np.float32)
    action_space = spaces.Box(-1.0, 1.0, shape=(output_dim,), dtype=np.float32)
    policy = BarycentricPolicy(observation_space, action_space, low, high, n_points, periodic)
    low_array, high_array = np.array(low), np.array(high)
    rng = np.random.default_rng(len(low))
    states = rng.uniform(low_array - 1.0, high_array + 1.0, size=(600, len(low)))
    # Vertices, faces, ties between fractions and the seam of periodic dimensions, where the rounding cases live.
    cells = np.array(n_points) - np.where(periodic, 0, 1)
    states[:200] = low_array + rng.integers(0, cells + 1, size=(200, len(low))) * (high_array - low_array) / cells
    states[200:300, 0] = high_array[0] + rng.choice([0.0, -1e-7, 1e-7], size=100)
    states[300:350] = states[300:350, :1]
    obs = states.astype(np.float32)
    params = rng.normal(size=(len(obs), policy.n_params)).astype(dtype)
    expected = naive_barycentric_outputs(policy, obs, params)
    assert_same_bits(policy.forward_batch_numpy(obs, params), expected)
    grid = policy._numpy_grid
    arrays = [grid[key] for key in ("low", "cells_per_unit", "clip_low", "clip_high", "n_cells", "periodic")]
    arrays += [grid[key] for key in ("last_vertex", "strides", "seam_step")]
    assert_same_bits(barycentric_outputs(obs, params, output_dim, *arrays), expected)
