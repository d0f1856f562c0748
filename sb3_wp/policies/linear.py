"""Linear policy: ``a = W s (+ b)``, the classic policy of weight-perturbation and random-search methods."""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
import torch as th
from gymnasium import spaces

from sb3_wp.policies.base import PerturbablePolicy


@numba.njit(cache=True)
def linear_outputs(obs: np.ndarray, params: np.ndarray, output_dim: int, bias: bool) -> np.ndarray:
    """
    :meth:`LinearPolicy.forward_batch` compiled: each output a sum of products in index order, starting from the
    first product, as torch's ``bmm`` adds them on CPU (so the same bits), plus the bias after it.

    :param obs: float32 observations, shape ``(K, obs_dim)``
    :param params: parameter vectors, shape ``(K, n_params)``: ``W`` row-major, then the bias if ``bias``
    :param output_dim: outputs per policy
    :param bias: whether the parameters end in a bias
    :return: outputs, shape ``(K, output_dim)``, in the parameters' dtype
    """
    n_policies, obs_dim = obs.shape
    outputs = np.empty((n_policies, output_dim), dtype=params.dtype)
    for policy in range(n_policies):
        for output in range(output_dim):
            row = output * obs_dim
            total = params[policy, row] * obs[policy, 0]
            for index in range(1, obs_dim):
                total += params[policy, row + index] * obs[policy, index]
            if bias:
                total = total + params[policy, output_dim * obs_dim + output]
            outputs[policy, output] = total
    return outputs


class LinearPolicy(PerturbablePolicy):
    """
    Linear map from the flattened observation to the outputs, every weight initialised to ``initial_weight``
    (zero by default, the usual start of random-search methods) and the bias to zero.

    Without a bias the parameter vector is exactly the weight matrix ``W`` (row-major, shape
    ``(output_dim, obs_dim)``): on :class:`~sb3_wp.envs.QuadraticBowlEnv`, whose observation is the
    constant ``[1.0]``, the policy's parameter vector is the bowl's ``w``.

    :param observation_space: observation space (``Box``)
    :param action_space: action space (``Box`` or ``Discrete``)
    :param bias: add a bias ``b`` (after ``W`` in the parameter vector)
    :param squash_output: squash ``Box`` actions with tanh and rescale them to the bounds
    :param initial_weight: initial value of every entry of ``W`` (on the bowl, ``1.0`` is the paper's ``w₀ = 1``)
    :param normalize_observations: act on normalised observations (see :class:`PerturbablePolicy`)
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        bias: bool = False,
        squash_output: bool = False,
        initial_weight: float = 0.0,
        normalize_observations: bool = False,
    ) -> None:
        super().__init__(
            observation_space, action_space, squash_output=squash_output, normalize_observations=normalize_observations
        )
        if (
            isinstance(initial_weight, bool)
            or not isinstance(initial_weight, (int, float))
            or not np.isfinite(initial_weight)
        ):
            raise ValueError(f"initial_weight must be a finite number, got {initial_weight!r}")
        self.bias = bias
        self.initial_weight = float(initial_weight)
        self.linear = th.nn.Linear(self.obs_dim, self.output_dim, bias=bias)
        with th.no_grad():
            self.linear.weight.fill_(self.initial_weight)
            if bias:
                self.linear.bias.zero_()

    def forward_batch(self, obs: th.Tensor, params: th.Tensor) -> th.Tensor:
        weight, *bias = self.unflatten(params)
        outputs = th.bmm(weight, obs.unsqueeze(-1)).squeeze(-1)
        return outputs + bias[0] if bias else outputs

    def forward_batch_numpy(self, obs: np.ndarray, params: np.ndarray) -> np.ndarray:
        return linear_outputs(obs, params, self.output_dim, self.bias)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            bias=self.bias, initial_weight=self.initial_weight, normalize_observations=self.normalize_observations
        )
        return data
