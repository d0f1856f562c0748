"""The policy interface weight perturbation needs: one flat parameter vector, and a forward pass under many."""

from __future__ import annotations

from abc import abstractmethod
from functools import cached_property
from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecEnv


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
    :param normalize_observations: act on ``(o - μ) / sqrt(v + 1e-8)`` with per-coordinate statistics
        ``μ, v`` held as buffers (saved with the policy, not perturbed; the identity until
        :meth:`set_observation_statistics` sets them), as random search's V2 does
    """

    #: True when the action depends on time only, not on the state (enables open-loop fast paths).
    open_loop: ClassVar[bool] = False

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        squash_output: bool = False,
        normalize_observations: bool = False,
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
        if not isinstance(normalize_observations, bool):
            raise ValueError(f"normalize_observations must be a bool, got {normalize_observations!r}")
        super().__init__(observation_space, action_space, squash_output=squash_output)
        self.normalize_observations = normalize_observations
        if normalize_observations:
            # float64, and never cast with the parameters: the statistics accumulate over a whole run.
            # The count starts where SB3's RunningMeanStd starts, at a tiny weight on the identity.
            self.register_buffer("observation_mean", th.zeros(self.obs_dim, dtype=th.float64))
            self.register_buffer("observation_var", th.ones(self.obs_dim, dtype=th.float64))
            self.register_buffer("observation_count", th.tensor(1e-4, dtype=th.float64))

    def observation_statistics(self) -> RunningMeanStd:
        """:return: a copy of the normalisation statistics (mean, variance and the count behind them)"""
        if not self.normalize_observations:
            raise ValueError(f"this {type(self).__name__} was built with normalize_observations=False")
        statistics = RunningMeanStd(shape=(self.obs_dim,))
        statistics.mean = self.observation_mean.cpu().numpy().copy()
        statistics.var = self.observation_var.cpu().numpy().copy()
        statistics.count = float(self.observation_count)
        return statistics

    def set_observation_statistics(self, statistics: RunningMeanStd) -> None:
        """:param statistics: per-coordinate mean, variance and count of the observations to normalise by"""
        if not self.normalize_observations:
            raise ValueError(f"this {type(self).__name__} was built with normalize_observations=False")
        with th.no_grad():
            self.observation_mean.copy_(th.as_tensor(np.reshape(statistics.mean, -1)))
            self.observation_var.copy_(th.as_tensor(np.reshape(statistics.var, -1)))
            self.observation_count.fill_(float(statistics.count))

    def _normalize(self, obs: th.Tensor) -> th.Tensor:
        if not self.normalize_observations:
            return obs
        return (obs - self.observation_mean.to(obs.dtype)) / th.sqrt(self.observation_var.to(obs.dtype) + 1e-8)

    def _normalize_array(self, obs: np.ndarray) -> np.ndarray:
        """:meth:`_normalize` in numpy, with the same float32 operations in the same order (the same bits)."""
        if not self.normalize_observations:
            return obs
        mean, scale = self._normalization_arrays(obs.dtype)
        return (obs - mean) / scale

    def _normalization_arrays(self, dtype: np.dtype) -> tuple[np.ndarray, np.ndarray]:
        """
        :return: the mean and ``sqrt(var + 1e-8)`` in ``dtype``, computed again only when the statistics change
            (in place, as ``load_state_dict`` and :meth:`set_observation_statistics` change them, or by a new
            tensor): a candidate evaluation reads them at every step
        """
        mean, var = self.observation_mean, self.observation_var
        versions = (dtype, mean._version, var._version)
        cached = getattr(self, "_normalization_cache", None)
        # The tensors themselves are kept and compared by identity, so that a new tensor is never mistaken for an
        # old one at the same address.
        if cached is None or cached[0] is not mean or cached[1] is not var or cached[2] != versions:
            arrays = (mean.cpu().numpy().astype(dtype), np.sqrt(var.cpu().numpy().astype(dtype) + dtype.type(1e-8)))
            self._normalization_cache = (mean, var, versions, arrays)
        return self._normalization_cache[3]

    @classmethod
    def kwargs_from_env(cls, env: VecEnv) -> dict[str, Any]:
        """
        Defaults for this policy's arguments that the environment declares, beyond its spaces.

        The policy is built from the spaces alone (SB3's ``policy_class(observation_space, action_space,
        **policy_kwargs)``), so it can be loaded without an env; the algorithm calls this once, before
        building it, and the user's ``policy_kwargs`` take precedence.

        :param env: the training env
        :return: keyword arguments (none by default)
        """
        return {}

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
        obs = self._normalize(obs.reshape(obs.shape[0], -1).to(self.dtype))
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

    def batched_actions(self, obs: np.ndarray, params: th.Tensor | np.ndarray) -> np.ndarray:
        """
        Environment actions of K policies at once: one call per vector-env step.

        :param obs: observations from a VecEnv, shape ``(K, *obs_shape)``
        :param params: parameter vectors, shape ``(K, n_params)``: a tensor on the policy's device, or a numpy
            array (e.g. a view of a CPU tensor, which spares the conversion at every step)
        :return: actions ready for ``VecEnv.step``, exactly what :meth:`predict` would return per policy
        """
        obs_array = self._normalize_array(np.asarray(obs, dtype=np.float32).reshape(len(obs), -1))
        outputs = None
        # numpy's tanh need not match torch's bit for bit: squashed actions take the torch path.
        if not self.squash_output and (isinstance(params, np.ndarray) or params.device.type == "cpu"):
            params_array = params if isinstance(params, np.ndarray) else params.detach().numpy()
            outputs = self.forward_batch_numpy(obs_array, params_array)
        if outputs is None:
            with th.inference_mode():
                params_tensor = th.from_numpy(params).to(self.device) if isinstance(params, np.ndarray) else params
                obs_tensor = th.from_numpy(obs_array).to(params_tensor.device, params_tensor.dtype)
                actions = self.outputs_to_actions(self.forward_batch(obs_tensor, params_tensor)).cpu().numpy()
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
