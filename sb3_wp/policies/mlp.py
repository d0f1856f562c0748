"""Deterministic multi-layer perceptron policy for weight perturbation."""

from __future__ import annotations

import itertools
from typing import Any

import torch as th
from gymnasium import spaces

from sb3_wp.policies.base import PerturbablePolicy


class MlpPolicy(PerturbablePolicy):
    """
    Fully connected network ``obs -> hidden layers -> outputs``, deterministic (no action noise: the
    exploration is in the weights).

    :param observation_space: observation space (``Box``)
    :param action_space: action space (``Box`` or ``Discrete``)
    :param net_arch: sizes of the hidden layers
    :param activation_fn: activation after each hidden layer
    :param squash_output: squash ``Box`` actions with tanh and rescale them to the bounds
    :param normalize_observations: act on normalised observations (see :class:`PerturbablePolicy`)
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        net_arch: list[int] | None = None,
        activation_fn: type[th.nn.Module] = th.nn.Tanh,
        squash_output: bool = False,
        normalize_observations: bool = False,
    ) -> None:
        super().__init__(
            observation_space, action_space, squash_output=squash_output, normalize_observations=normalize_observations
        )
        self.net_arch = [64, 64] if net_arch is None else list(net_arch)
        if not all(isinstance(size, int) and size > 0 for size in self.net_arch):
            raise ValueError(f"net_arch must be a list of positive integers, got {net_arch!r}")
        self.activation_fn = activation_fn
        self.activation = activation_fn()
        sizes = [self.obs_dim, *self.net_arch, self.output_dim]
        self.layers = th.nn.ModuleList(th.nn.Linear(n_in, n_out) for n_in, n_out in itertools.pairwise(sizes))

    def forward_batch(self, obs: th.Tensor, params: th.Tensor) -> th.Tensor:
        views = self.unflatten(params)
        hidden = obs.unsqueeze(1)
        for depth, (weight, bias) in enumerate(zip(views[0::2], views[1::2])):
            hidden = th.baddbmm(bias.unsqueeze(1), hidden, weight.transpose(1, 2))
            if depth < len(self.layers) - 1:
                hidden = self.activation(hidden)
        return hidden.squeeze(1)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            normalize_observations=self.normalize_observations,
        )
        return data
