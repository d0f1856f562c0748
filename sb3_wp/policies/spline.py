r"""Open-loop periodic spline policy: the heave waveform of the paper's flapping-plate experiment (Fig. 4)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces

from sb3_wp.policies.base import PerturbablePolicy


def knot_map(n_knots: int, antisymmetric: bool) -> tuple[np.ndarray, np.ndarray]:
    """
    How the free parameters fill the knot values of one period.

    The ``n_knots`` knots ``p_1 .. p_n`` are equally spaced over one period, ``p_n`` at the end of the
    period, so ``p_n = p_1`` and ``n_knots - 1`` values are distinct. With ``antisymmetric`` (the
    paper's mapping) ``p_1 = p_m = 0`` with ``m = (n_knots + 1) / 2`` and ``p_{k+m-1} = -p_k``: the free
    parameters are ``p_2 .. p_{m-1}``. Otherwise every distinct knot is free.

    :param n_knots: knots per period, counting both ends (13 in the paper)
    :param antisymmetric: impose ``h(t + T/2) = -h(t)``
    :return: for each distinct knot, the index of its free parameter (-1: the knot is 0) and its sign
    """
    if isinstance(n_knots, bool) or not isinstance(n_knots, (int, np.integer)):
        raise ValueError(f"n_knots must be an integer, got {n_knots!r}")
    n_intervals = int(n_knots) - 1
    if antisymmetric:
        if n_knots < 5 or n_intervals % 2:
            raise ValueError(f"n_knots must be odd and >= 5 with antisymmetric=True, got {n_knots}")
        half = n_intervals // 2
        first_half = np.concatenate([[-1], np.arange(half - 1)])
        index = np.concatenate([first_half, first_half])
        sign = np.concatenate([np.ones(half), -np.ones(half)])
        return index, sign
    if n_knots < 3:
        raise ValueError(f"n_knots must be >= 3, got {n_knots}")
    return np.arange(n_intervals), np.ones(n_intervals)


def smoothed_square_wave(n_knots: int = 13, antisymmetric: bool = True, level: float = 0.9) -> list[float]:
    """
    The paper's starting policy: a square wave sampled at the knots, which the spline smooths.

    Knot ``k`` (phase ``k / (n_knots - 1)``) takes ``level · sign(sin(2π phase))``: ``+level`` on the
    first half period, ``-level`` on the second, 0 at the two switches. The Hermite tangents at the
    switches overshoot the flat parts by about 7 %, so the default ``level`` keeps the waveform inside
    ``[-1, 1]``.

    :param n_knots: knots per period of the :class:`SplinePolicy` it is for
    :param antisymmetric: the policy's mapping
    :param level: height of the flat parts
    :return: the free parameters, ready for ``policy_kwargs=dict(initial_parameters=...)``
    """
    index, sign = knot_map(n_knots, antisymmetric)
    n_intervals = n_knots - 1
    # Integer arithmetic decides the sign, so that the switches at phases 0 and 1/2 are exactly 0.
    knots = np.arange(n_intervals)
    values = level * np.sign(n_intervals - 2 * knots) * (knots != 0)
    free = np.zeros(int(index.max()) + 1)
    for knot, parameter in enumerate(index):
        if parameter >= 0:
            free[parameter] = values[knot] * sign[knot]
    return free.tolist()


class SplinePolicy(PerturbablePolicy):
    r"""
    Periodic cubic Hermite spline of the phase of a cycle: an open-loop policy.

    The action at phase ``φ ∈ [0, 1)`` interpolates knot values ``v_0 .. v_{M-1}`` (``M = n_knots - 1``,
    knot ``i`` at phase ``i / M``, indices wrapping around the period). On interval ``i`` with local
    coordinate ``s ∈ [0, 1)``:

    .. math:: h = (2s^3 - 3s^2 + 1) v_i + (s^3 - 2s^2 + s) m_i + (-2s^3 + 3s^2) v_{i+1} + (s^3 - s^2) m_{i+1}

    with Catmull–Rom tangents ``m_i = (v_{i+1} - v_{i-1}) / 2`` from the neighbouring knots. The curve
    passes through its knots, is C¹ and periodic. The default is the paper's mapping (Roberts &
    Tedrake 2008, Fig. 4): 13 knots, ``p_1 = p_7 = p_13 = 0``, ``p_{k+6} = -p_k``, five free parameters
    ``p_2 .. p_6``. See :func:`knot_map` and, for the paper's start, :func:`smoothed_square_wave`.

    The phase is read from the observation, whose entries ``phase_indices`` must be
    ``(sin 2πφ, cos 2πφ)`` (as in :class:`~sb3_wp.envs.FlappingPlateEnv`); nothing else of the state is
    used, hence ``open_loop = True``.

    :param observation_space: observation space (``Box``) holding the phase features
    :param action_space: action space (``Box`` with one dimension)
    :param n_knots: knots per period, counting both ends
    :param antisymmetric: impose ``h(φ + 1/2) = -h(φ)`` (the paper's mapping)
    :param phase_indices: positions of ``sin 2πφ`` and ``cos 2πφ`` in the observation
    :param initial_parameters: starting free parameters (default: zeros)
    :param squash_output: squash the output with tanh and rescale it to the action bounds
    """

    open_loop: ClassVar[bool] = True

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        n_knots: int = 13,
        antisymmetric: bool = True,
        phase_indices: Sequence[int] = (0, 1),
        initial_parameters: Sequence[float] | None = None,
        squash_output: bool = False,
    ) -> None:
        super().__init__(observation_space, action_space, squash_output=squash_output)
        if self.output_dim != 1 or not isinstance(action_space, spaces.Box):
            raise ValueError(f"SplinePolicy needs a one-dimensional Box action_space, got {action_space}")
        index, sign = knot_map(n_knots, antisymmetric)
        phase_indices = tuple(int(i) for i in phase_indices)
        if len(phase_indices) != 2 or not all(0 <= i < self.obs_dim for i in phase_indices):
            raise ValueError(
                f"phase_indices must be two observation indices in [0, {self.obs_dim}), got {phase_indices!r}"
            )
        n_free = int(index.max()) + 1
        if initial_parameters is None:
            initial = th.zeros(n_free)
        else:
            initial = th.as_tensor(np.asarray(initial_parameters, dtype=np.float32).reshape(-1))
            if initial.shape != (n_free,) or not th.isfinite(initial).all():
                raise ValueError(f"initial_parameters must be {n_free} finite numbers, got {initial_parameters!r}")
        self.n_knots = int(n_knots)
        self.antisymmetric = bool(antisymmetric)
        self.phase_indices = phase_indices
        self.knots = th.nn.Parameter(initial.clone())
        # Knot values = [0, free...][index + 1] * sign: a gather, so each candidate is computed alone.
        self.register_buffer("_knot_index", th.as_tensor(index + 1, dtype=th.long), persistent=False)
        self.register_buffer("_knot_sign", th.as_tensor(sign, dtype=th.float32), persistent=False)

    @property
    def n_intervals(self) -> int:
        return self.n_knots - 1

    def knot_values(self, params: th.Tensor) -> th.Tensor:
        """
        :param params: free parameters, shape ``(K, n_params)``
        :return: the values of the distinct knots, shape ``(K, n_knots - 1)``
        """
        padded = th.cat([params.new_zeros(len(params), 1), params], dim=1)
        return padded[:, self._knot_index] * self._knot_sign.to(params.dtype)

    def phase(self, obs: th.Tensor) -> th.Tensor:
        """:return: the phase ``φ ∈ [0, 1)`` encoded in the observations, shape ``(K,)``"""
        sin, cos = obs[:, self.phase_indices[0]], obs[:, self.phase_indices[1]]
        return th.remainder(th.atan2(sin, cos) / (2 * math.pi), 1.0)

    def waveform(self, phase: th.Tensor, params: th.Tensor) -> th.Tensor:
        """
        The spline of each candidate at its phase.

        :param phase: phases in [0, 1), shape ``(K,)``
        :param params: free parameters, shape ``(K, n_params)``
        :return: values, shape ``(K,)``
        """
        values = self.knot_values(params)
        position = phase * self.n_intervals
        interval = th.clamp(th.floor(position).long(), 0, self.n_intervals - 1)
        s = position - interval.to(position.dtype)

        def knot(offset: int) -> th.Tensor:
            return values.gather(1, th.remainder(interval + offset, self.n_intervals).unsqueeze(1)).squeeze(1)

        previous, start, end, following = knot(-1), knot(0), knot(1), knot(2)
        tangent_start, tangent_end = (end - previous) / 2, (following - start) / 2
        s2, s3 = s * s, s * s * s
        return (
            (2 * s3 - 3 * s2 + 1) * start
            + (s3 - 2 * s2 + s) * tangent_start
            + (-2 * s3 + 3 * s2) * end
            + (s3 - s2) * tangent_end
        )

    def forward_batch(self, obs: th.Tensor, params: th.Tensor) -> th.Tensor:
        return self.waveform(self.phase(obs.to(params.dtype)), params).unsqueeze(1)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            n_knots=self.n_knots,
            antisymmetric=self.antisymmetric,
            phase_indices=self.phase_indices,
            initial_parameters=None,
        )
        return data
