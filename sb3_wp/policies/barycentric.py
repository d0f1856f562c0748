"""Barycentric interpolation on a regular state grid (Munos & Moore), the feedback policy of the paper's Fig. 2."""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv, VecNormalize, unwrap_vec_wrapper

from sb3_wp.policies.base import PerturbablePolicy


@numba.njit(cache=True)
def barycentric_outputs(
    obs: np.ndarray,
    params: np.ndarray,
    output_dim: int,
    low: np.ndarray,
    cells_per_unit: np.ndarray,
    clip_low: np.ndarray,
    clip_high: np.ndarray,
    n_cells: np.ndarray,
    periodic: np.ndarray,
    last_vertex: np.ndarray,
    strides: np.ndarray,
    seam_step: np.ndarray,
) -> np.ndarray:
    """
    :meth:`BarycentricPolicy.forward_batch` compiled, query by query: the float operations of
    :meth:`~BarycentricPolicy.vertices_and_weights` in the same order (so the same bits), the products with the
    vertex values summed in vertex order from the first, as torch's ``einsum`` adds them on CPU.

    :param obs: float32 observations, shape ``(K, d)``
    :param params: vertex values, shape ``(K, n_vertices * output_dim)`` (vertex-major)
    :param output_dim: outputs per vertex
    :param low: the grid's lower bounds, ``(d,)``
    :param cells_per_unit: cells per unit of each dimension, ``(d,)``
    :param clip_low: where a dimension's grid coordinate is clipped below (``-inf`` for a periodic one), ``(d,)``
    :param clip_high: and above (the number of cells, ``inf`` for a periodic one), ``(d,)``
    :param n_cells: cells per dimension, float64, ``(d,)``
    :param periodic: which dimensions wrap, ``(d,)``
    :param last_vertex: the last vertex index of each dimension, ``(d,)``
    :param strides: flat-index strides, ``(d,)``
    :param seam_step: the flat step from a dimension's last vertex along it (past the seam to vertex 0 where it
        is periodic), ``(d,)``
    :return: outputs, shape ``(K, output_dim)``, in the parameters' dtype
    """
    n_queries, dims = obs.shape
    outputs = np.empty((n_queries, output_dim), dtype=params.dtype)
    grid = np.empty(dims)
    base = np.empty(dims)
    order = np.empty(dims, dtype=np.int64)
    weights = np.empty(dims + 1)
    vertices = np.empty(dims + 1, dtype=np.int64)
    for query in range(n_queries):
        vertex = 0
        for dim in range(dims):
            # float32 observations promote to float64 exactly, as .to(float64) does.
            coordinate = (np.float64(obs[query, dim]) - low[dim]) * cells_per_unit[dim]
            # np.maximum and np.minimum, NaN kept.
            if coordinate < clip_low[dim]:
                coordinate = clip_low[dim]
            if coordinate > clip_high[dim]:
                coordinate = clip_high[dim]
            if periodic[dim]:
                coordinate = coordinate % n_cells[dim]
            cell = min(np.floor(coordinate), n_cells[dim] - 1)
            grid[dim], base[dim] = coordinate, cell
            vertex += np.int64(cell) * strides[dim]
        # The fractions in decreasing order, ties in index order (a stable argsort of base - grid).
        for dim in range(dims):
            key = base[dim] - grid[dim]
            position = dim
            while position > 0 and base[order[position - 1]] - grid[order[position - 1]] > key:
                order[position] = order[position - 1]
                position -= 1
            order[position] = dim
        # The weights are the negated successive differences of 1, the sorted fractions, 0.
        previous = 1.0
        vertices[0] = vertex
        for rank in range(dims):
            dim = order[rank]
            fraction = grid[dim] - base[dim]
            weights[rank] = -(fraction - previous)
            previous = fraction
            # One step along the rank-th largest fraction, past the seam from a periodic dimension's last vertex.
            vertex += seam_step[dim] if np.int64(base[dim]) == last_vertex[dim] else strides[dim]
            vertices[rank + 1] = vertex
        weights[dims] = -(0.0 - previous)
        for output in range(output_dim):
            total = params[query, vertices[0] * output_dim + output] * params.dtype.type(weights[0])
            for rank in range(1, dims + 1):
                total += params[query, vertices[rank] * output_dim + output] * params.dtype.type(weights[rank])
            outputs[query, output] = total
    return outputs


class BarycentricPolicy(PerturbablePolicy):
    r"""
    Action values stored at the vertices of a regular grid over the observation, interpolated
    barycentrically inside the simplices of the Kuhn (Freudenthal) split of each grid cell.

    A query touches ``d + 1`` vertices (not the ``2^d`` of multilinear interpolation). With ``u`` the
    query in grid units, ``b = ⌊u⌋`` its cell and ``f = u - b`` the fractional coordinates sorted in
    decreasing order ``f_{π(1)} ≥ … ≥ f_{π(d)}``, the simplex's vertices are ``v_0 = b`` and
    ``v_k = v_{k-1} + e_{π(k)}``, with weights

    .. math:: \lambda_0 = 1 - f_{\pi(1)}, \quad \lambda_k = f_{\pi(k)} - f_{\pi(k+1)}, \quad \lambda_d = f_{\pi(d)}

    which are non-negative, sum to 1, and reproduce every affine function of the state exactly.
    Queries outside the grid are projected onto it (clipped per dimension); periodic dimensions
    (angles) wrap, so ``high`` and ``low`` are the same point and the grid has ``n_points`` distinct
    vertices spaced ``(high - low) / n_points`` apart. A bounded dimension has ``n_points`` vertices
    from ``low`` to ``high`` inclusive.

    The parameters are the raw outputs at the vertices, ``n_vertices × output_dim`` values (vertex
    index row-major over the dimensions, output last), initialised to zero. Since the output is
    linear in them, its gradient with respect to the parameters is the interpolation weights.

    Grid for ``sb3_wp/CartPoleSwingUp-v0`` (observation ``x, θ, ẋ, θ̇``), the first one studied (the packaged
    ``wp.yml`` entry keeps its angle and ``θ̇`` vertices, with two on ``x`` and ``ẋ``): ``low = (-2, 0, -4, -10)``,
    ``high = (2, 2π, 4, 10)``, ``n_points = (5, 8, 5, 9)``, ``periodic = (False, True, False, False)``:
    the track in 1 m steps, the angle in 45° steps with upright (``π``) and hanging (``0``) on
    vertices, and ``θ̇`` up to the ≈ 8.9 rad/s the pole has at the bottom when it swings through
    upright; 1 800 parameters.

    Paper: R. Munos and A. Moore, "Barycentric Interpolators for Continuous Space & Time Reinforcement
    Learning", NIPS 1998.

    :param observation_space: observation space (``Box``), flattened to ``d`` dimensions
    :param action_space: action space (``Box`` or ``Discrete``)
    :param low: lower grid bound per dimension (default: the observation space's, which must be finite;
        ``WeightPerturbation`` passes the env's ``observation_grid`` where it declares one, see
        :meth:`kwargs_from_env`)
    :param high: upper grid bound per dimension (default: as for ``low``)
    :param n_points: vertices per dimension, one number for all or one per dimension; at least 2
        for a bounded dimension, at least 3 for a periodic one
    :param periodic: which dimensions wrap around (default: none, or the env's ``observation_grid``)
    :param squash_output: squash ``Box`` actions with tanh and rescale them to the bounds
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        low: list[float] | None = None,
        high: list[float] | None = None,
        n_points: int | list[int] = 5,
        periodic: list[bool] | None = None,
        squash_output: bool = False,
    ) -> None:
        super().__init__(observation_space, action_space, squash_output=squash_output)
        dims = self.obs_dim
        low_array = self._bound(low, observation_space.low, "low", dims)
        high_array = self._bound(high, observation_space.high, "high", dims)
        if not np.all(high_array > low_array):
            raise ValueError(f"high must exceed low in every dimension, got low={low_array}, high={high_array}")
        points = np.full(dims, n_points) if np.ndim(n_points) == 0 else np.asarray(n_points)
        periodic_array = np.zeros(dims, dtype=bool) if periodic is None else np.asarray(periodic)
        if points.shape != (dims,) or not all(isinstance(n, (int, np.integer)) for n in points.tolist()):
            raise ValueError(f"n_points must be an integer or a list of {dims} integers, got {n_points!r}")
        if periodic_array.shape != (dims,) or periodic_array.dtype != bool:
            raise ValueError(f"periodic must be None or a list of {dims} bools, got {periodic!r}")
        smallest = np.where(periodic_array, 3, 2)
        if np.any(points < smallest):
            raise ValueError(f"n_points must be >= 2 per bounded dimension and >= 3 per periodic one, got {n_points!r}")
        self.low = low_array.tolist()
        self.high = high_array.tolist()
        self.n_points = [int(n) for n in points]
        self.periodic = [bool(p) for p in periodic_array]
        self.n_vertices = int(np.prod(self.n_points))
        # Cells per dimension: a periodic dimension's last cell closes the loop back to vertex 0.
        cells = points - np.where(periodic_array, 0, 1)
        self.register_buffer("_low", th.as_tensor(low_array), persistent=False)
        self.register_buffer("_cells_per_unit", th.as_tensor(cells / (high_array - low_array)), persistent=False)
        self.register_buffer("_n_cells", th.as_tensor(cells, dtype=th.float64), persistent=False)
        self.register_buffer("_n_points", th.as_tensor(points, dtype=th.int64), persistent=False)
        self.register_buffer("_periodic", th.as_tensor(periodic_array), persistent=False)
        strides = np.cumprod([1, *self.n_points[:0:-1]])[::-1].copy()
        self.register_buffer("_strides", th.as_tensor(strides, dtype=th.int64), persistent=False)
        self.vertex_values = th.nn.Parameter(th.zeros(self.n_vertices, self.output_dim))
        # The same grid as numpy arrays, for forward_batch_numpy. A periodic dimension is not clipped (its bounds
        # are infinite) but wrapped; a bounded one is clipped to [0, n].
        self._numpy_grid = {
            "low": low_array,
            "cells_per_unit": cells / (high_array - low_array),
            "clip_low": np.where(periodic_array, -np.inf, 0.0),
            "clip_high": np.where(periodic_array, np.inf, cells.astype(np.float64)),
            "n_cells": cells.astype(np.float64),
            "periodic": periodic_array,
            "last_vertex": points.astype(np.int64) - 1,
            "strides": strides.astype(np.int64),
            # Stepping past a periodic dimension's last vertex lands on vertex 0: one stride minus the loop.
            "seam_step": (strides - np.where(periodic_array, points * strides, 0)).astype(np.int64),
        }

    @classmethod
    def kwargs_from_env(cls, env: VecEnv) -> dict[str, Any]:
        """
        The grid the env declares in its ``observation_grid`` attribute (``low``, ``high``, ``periodic``).

        An observation space is unbounded where the physics does not bound it (velocities), yet a grid
        must stop somewhere; an env that knows the region its task visits declares it there. The
        declaration describes the env's own observations, so it is not used when a wrapper changed their
        shape or a ``VecNormalize`` rescales them: then ``low`` and ``high`` must be given.

        :param env: the training env
        :return: ``low``, ``high`` and ``periodic`` as declared, or nothing
        """
        if not env.has_attr("observation_grid"):
            return {}
        normalize = unwrap_vec_wrapper(env, VecNormalize)
        if normalize is not None and normalize.norm_obs:
            return {}
        grid = env.get_attr("observation_grid", indices=[0])[0]
        if any(len(grid[key]) != int(np.prod(env.observation_space.shape)) for key in ("low", "high", "periodic")):
            return {}
        return {key: list(grid[key]) for key in ("low", "high", "periodic")}

    @staticmethod
    def _bound(value: list[float] | None, space_bound: np.ndarray, name: str, dims: int) -> np.ndarray:
        array = np.asarray(space_bound, dtype=np.float64).reshape(-1) if value is None else np.asarray(value, float)
        if array.shape != (dims,):
            raise ValueError(f"{name} must be a list of {dims} numbers, got {value!r}")
        if not np.all(np.isfinite(array)):
            source = (
                "the observation space's bounds are not, and the env declares no observation_grid"
                if value is None
                else "it is not"
            )
            raise ValueError(f"{name} must be finite ({source}): pass {dims} finite numbers, got {array.tolist()}")
        return array

    def vertices_and_weights(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        The simplex of each query: flat vertex indices and barycentric weights.

        :param obs: states, shape ``(B, d)``
        :return: vertex indices ``(B, d + 1)`` (int64) and weights ``(B, d + 1)`` (non-negative, summing to 1)
        """
        grid = (obs.to(th.float64) - self._low) * self._cells_per_unit
        # Periodic dimensions wrap into [0, n); bounded ones are projected onto [0, n - 1].
        grid = th.where(self._periodic, th.remainder(grid, self._n_cells), grid.clamp(min=0.0).minimum(self._n_cells))
        # The top face of a bounded dimension belongs to its last cell (f = 1), and a wrapped
        # coordinate that rounds up to n exactly lands on vertex n - 1 with f = 1, i.e. on vertex 0.
        base = th.floor(grid).minimum(self._n_cells - 1)
        sorted_fraction, order = th.sort(grid - base, dim=1, descending=True, stable=True)
        weights = -th.diff(sorted_fraction, dim=1, prepend=th.ones_like(grid[:, :1]), append=th.zeros_like(grid[:, :1]))
        # Vertex k adds one grid step along each of the k largest fractional coordinates.
        steps = th.nn.functional.one_hot(order, obs.shape[1]).cumsum(dim=1)
        coordinates = base.to(th.int64).unsqueeze(1) + th.cat([th.zeros_like(steps[:, :1]), steps], dim=1)
        # Only a periodic dimension can step to n, its vertex 0; the others stay below n.
        return th.remainder(coordinates, self._n_points) @ self._strides, weights

    def forward_batch(self, obs: th.Tensor, params: th.Tensor) -> th.Tensor:
        vertices, weights = self.vertices_and_weights(obs)
        (values,) = self.unflatten(params)
        touched = th.gather(values, 1, vertices.unsqueeze(2).expand(-1, -1, self.output_dim))
        return th.einsum("kv,kvo->ko", weights.to(values.dtype), touched)

    def forward_batch_numpy(self, obs: np.ndarray, params: np.ndarray) -> np.ndarray:
        grid = self._numpy_grid
        return barycentric_outputs(
            obs,
            params,
            self.output_dim,
            grid["low"],
            grid["cells_per_unit"],
            grid["clip_low"],
            grid["clip_high"],
            grid["n_cells"],
            grid["periodic"],
            grid["last_vertex"],
            grid["strides"],
            grid["seam_step"],
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(low=self.low, high=self.high, n_points=self.n_points, periodic=self.periodic)
        return data
