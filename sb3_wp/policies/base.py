"""The policy interface weight perturbation needs: one flat parameter vector, and a forward pass under many."""

from __future__ import annotations

from abc import abstractmethod
from functools import cached_property
from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy


class PerturbablePolicy(BasePolicy):
    """
    Deterministic policy whose parameters form one flat vector ``w`` (the order of ``self.parameters()``,
    as in SB3's ``parameters_to_vector``), and that can act under K parameter vectors in one call.

    Subclasses implement :meth:`forward_batch`. Observations must come from a ``Box`` space; actions
    may be ``Box`` (clipped to the bounds, or squashed with tanh and rescaled) or ``Discrete``
    (argmax over one output per action).

    :param observation_space: observation space of the environment
    :param action_space: action space of the environment
    :param squash_output: for ``Box`` actions, squash the output with tanh and rescale it to the bounds
        instead of clipping it
    """

    #: True when the action depends on time only, not on the state (enables open-loop fast paths).
    open_loop: ClassVar[bool] = False

    def __init__(
        self, observation_space: spaces.Space, action_space: spaces.Space, squash_output: bool = False
    ) -> None:
        if not isinstance(observation_space, spaces.Box):
            raise ValueError(
                f"{type(self).__name__} needs a gymnasium.spaces.Box observation_space, got {observation_space}"
            )
        if not isinstance(action_space, (spaces.Box, spaces.Discrete)):
            raise ValueError(
                f"{type(self).__name__} serves gymnasium.spaces.Box or Discrete action spaces, got {action_space}"
            )
        if squash_output and not isinstance(action_space, spaces.Box):
            raise ValueError("squash_output=True needs a Box action_space")
        if squash_output and not np.all(np.isfinite(action_space.low) & np.isfinite(action_space.high)):
            raise ValueError("squash_output=True needs finite action bounds")
        super().__init__(observation_space, action_space, squash_output=squash_output)

    # Cached: the spaces never change, and the forward passes read these at every call.
    @cached_property
    def obs_dim(self) -> int:
        return int(np.prod(self.observation_space.shape))

    @cached_property
    def output_dim(self) -> int:
        """One output per action dimension (Box) or per action (Discrete)."""
        if isinstance(self.action_space, spaces.Discrete):
            return int(self.action_space.n)
        return int(np.prod(self.action_space.shape))

    @property
    def n_params(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def flat_parameters(self) -> th.Tensor:
        """:return: a detached copy of the parameter vector ``w``, shape ``(n_params,)``"""
        return th.nn.utils.parameters_to_vector(self.parameters()).detach().clone()

    def set_flat_parameters(self, vector: th.Tensor) -> None:
        """:param vector: the new parameter vector ``w``, shape ``(n_params,)``"""
        if vector.shape != (self.n_params,):
            raise ValueError(f"parameter vector must have shape ({self.n_params},), got {tuple(vector.shape)}")
        with th.no_grad():
            th.nn.utils.vector_to_parameters(vector.to(device=self.device, dtype=self.dtype), self.parameters())

    @property
    def dtype(self) -> th.dtype:
        return next(self.parameters()).dtype

    def unflatten(self, params: th.Tensor) -> list[th.Tensor]:
        """
        Split a batch of parameter vectors into per-tensor views, batch dimension first.

        :param params: shape ``(K, n_params)``
        :return: one tensor of shape ``(K, *p.shape)`` for each parameter ``p``, in order
        """
        # Walking self.parameters() costs more than the forward itself on small policies: cache the layout.
        if "_parameter_layout" not in self.__dict__:
            self._parameter_layout = [(p.numel(), tuple(p.shape)) for p in self.parameters()]
        views, offset = [], 0
        for numel, shape in self._parameter_layout:
            views.append(params[:, offset : offset + numel].view(-1, *shape))
            offset += numel
        return views

    @abstractmethod
    def forward_batch(self, obs: th.Tensor, params: th.Tensor) -> th.Tensor:
        """
        The raw outputs of K policies, each acting on its own observation.

        :param obs: float observations, shape ``(K, obs_dim)``
        :param params: parameter vectors, shape ``(K, n_params)``
        :return: outputs, shape ``(K, output_dim)``, differentiable w.r.t. ``params``
        """

    def forward(self, obs: th.Tensor, deterministic: bool = True) -> th.Tensor:
        """:return: raw outputs of the policy with its own weights, shape ``(batch, output_dim)``"""
        obs = obs.reshape(obs.shape[0], -1).to(self.dtype)
        params = th.nn.utils.parameters_to_vector(self.parameters())
        return self.forward_batch(obs, params.expand(obs.shape[0], -1))

    def outputs_to_actions(self, outputs: th.Tensor) -> th.Tensor:
        """
        Map raw outputs to what :meth:`BasePolicy.predict` post-processes: actions in [-1, 1] when
        squashing (``predict`` rescales them), raw actions otherwise (``predict`` clips them), or the
        argmax for ``Discrete``.
        """
        if isinstance(self.action_space, spaces.Discrete):
            return outputs.argmax(dim=1)
        if self.squash_output:
            outputs = th.tanh(outputs)
        return outputs.reshape(-1, *self.action_space.shape)

    def _predict(self, observation: th.Tensor, deterministic: bool = True) -> th.Tensor:
        return self.outputs_to_actions(self.forward(observation))

    def forward_batch_numpy(self, obs: np.ndarray, params: np.ndarray) -> np.ndarray | None:
        """
        :meth:`forward_batch` in numpy, bit for bit, for policies so small that torch's per-call overhead
        would cost more than the arithmetic (benchmarks/barycentric.py measures both). Products are summed in
        index order, as torch's CPU kernels sum them, so that both paths agree exactly (tests check it).

        :param obs: float32 observations, shape ``(K, obs_dim)``
        :param params: parameter vectors, shape ``(K, n_params)``
        :return: outputs, shape ``(K, output_dim)``, or None where the policy has no numpy forward (the default)
        """
        return None

    def batched_actions(self, obs: np.ndarray, params: th.Tensor) -> np.ndarray:
        """
        Environment actions of K policies at once: one call per vector-env step.

        :param obs: observations from a VecEnv, shape ``(K, *obs_shape)``
        :param params: parameter vectors, shape ``(K, n_params)``, on the policy's device
        :return: actions ready for ``VecEnv.step``, exactly what :meth:`predict` would return per policy
        """
        obs_array = np.asarray(obs, dtype=np.float32).reshape(len(obs), -1)
        outputs = None
        # numpy's tanh need not match torch's bit for bit: squashed actions take the torch path.
        if params.device.type == "cpu" and not self.squash_output:
            outputs = self.forward_batch_numpy(obs_array, params.detach().numpy())
        if outputs is None:
            with th.inference_mode():
                obs_tensor = th.from_numpy(obs_array).to(params.device, params.dtype)
                actions = self.outputs_to_actions(self.forward_batch(obs_tensor, params)).cpu().numpy()
        elif isinstance(self.action_space, spaces.Discrete):
            actions = outputs.argmax(axis=1)
        else:
            actions = outputs.reshape(-1, *self.action_space.shape)
        if isinstance(self.action_space, spaces.Discrete):
            return actions
        if self.squash_output:
            return self.unscale_action(actions)
        # np.clip's own definition, without its Python wrapper's cost.
        return np.minimum(np.maximum(actions, self.action_space.low), self.action_space.high)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(squash_output=self.squash_output)
        # BaseModel adds normalize_images, which these policies neither take nor need.
        data.pop("normalize_images", None)
        return data
