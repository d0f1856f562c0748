r"""The quadratic bowl of the paper's §4.1: a one-step environment whose action is the parameter vector."""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class QuadraticBowlEnv(gym.Env):
    r"""
    ## Description

    The paper's test problem (Roberts & Tedrake 2008, §4.1, Fig. 1): a cost ``J(w) = wᵀ A w`` over
    ``w ∈ R^N``. Each episode is a single step: the agent's action is ``w`` and the reward is
    ``-J(w)`` plus optional evaluation noise. With :class:`sb3_wp.policies.LinearPolicy` (no bias) the
    policy's parameter vector *is* ``w``, so weight perturbation on this env is exactly the paper's
    experiment, and :meth:`gradient` gives the true gradient that SNR measurements need.

    ## Action Space

    | Num | Action | Min | Max |
    |-----|--------|-----|-----|
    | i (0 … N-1) | coordinate ``w_i`` | ``-action_bound`` | ``action_bound`` |

    ## Observation Space

    ``Box(0.0, 1.0, (1,), float32)``, always the constant ``[1.0]``, so that a linear policy's weights are ``w``.

    ## Rewards

    .. math:: r = -w^\top A w + \epsilon, \qquad \epsilon \sim N(0, \texttt{noise\_std}^2)

    ``info`` holds ``cost`` (the noise-free ``wᵀ A w``) and ``noise``.

    ## Starting State

    There is no state: every episode starts from the same constant observation.

    ## Episode End

    Every episode terminates after its single step.

    ## Arguments

    | Parameter | Type | Default | Description |
    |-----------|------|---------|-------------|
    | `n_params` | int | 2 | dimension ``N`` |
    | `matrix` | str or array | `"identity"` | ``"identity"``, ``"random"`` or a symmetric PSD ``(N, N)`` array |
    | `noise_std` | float | 0.0 | standard deviation of additive Gaussian reward noise |
    | `action_bound` | float | 10.0 | actions are clipped to ``[-action_bound, action_bound]`` per coordinate |
    | `matrix_seed` | int | 0 | seed of the random matrix |
    | `render_mode` | str | None | ``"rgb_array"``: the cost over the first two coordinates, last action in red |

    ``"random"`` is ``BᵀB/N`` with ``B_ij ~ N(0, 1)`` drawn from `matrix_seed` (the paper's random bowls).

    ## Version History

    * v0: initial version.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"]}

    def __init__(
        self,
        n_params: int = 2,
        matrix: str | np.ndarray = "identity",
        noise_std: float = 0.0,
        action_bound: float = 10.0,
        matrix_seed: int = 0,
        render_mode: str | None = None,
    ) -> None:
        if isinstance(n_params, bool) or not isinstance(n_params, (int, np.integer)) or n_params < 1:
            raise ValueError(f"n_params must be an integer >= 1, got {n_params!r}")
        if not np.isfinite(noise_std) or noise_std < 0:
            raise ValueError(f"noise_std must be a finite number >= 0, got {noise_std!r}")
        if not np.isfinite(action_bound) or action_bound <= 0:
            raise ValueError(f"action_bound must be a positive finite number, got {action_bound!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.n_params = int(n_params)
        self.matrix = self._make_matrix(matrix, self.n_params, matrix_seed)
        self.noise_std = float(noise_std)
        self.action_bound = float(action_bound)
        self.observation_space = spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32)
        self.action_space = spaces.Box(-self.action_bound, self.action_bound, shape=(self.n_params,), dtype=np.float32)

    @staticmethod
    def _make_matrix(matrix: str | np.ndarray, n_params: int, matrix_seed: int) -> np.ndarray:
        if isinstance(matrix, str):
            if matrix == "identity":
                return np.eye(n_params)
            if matrix == "random":
                factor = np.random.default_rng(matrix_seed).standard_normal((n_params, n_params))
                return factor.T @ factor / n_params
            raise ValueError(f"matrix must be 'identity', 'random' or a symmetric PSD array, got {matrix!r}")
        array = np.asarray(matrix, dtype=np.float64)
        if array.shape != (n_params, n_params):
            raise ValueError(f"matrix must be square with shape ({n_params}, {n_params}), got {array.shape}")
        if not np.all(np.isfinite(array)):
            raise ValueError("matrix must be finite")
        if not np.allclose(array, array.T, rtol=1e-10, atol=1e-12):
            raise ValueError("matrix must be symmetric")
        eigenvalues = np.linalg.eigvalsh(array)
        if eigenvalues.min() < -1e-10 * max(1.0, np.abs(eigenvalues).max()):
            raise ValueError(
                f"matrix must be positive semi-definite, its smallest eigenvalue is {eigenvalues.min():.3g}"
            )
        return array

    def cost(self, w: np.ndarray) -> float:
        """:return: the noise-free cost ``wᵀ A w``"""
        w = np.asarray(w, dtype=np.float64)
        return float(w @ self.matrix @ w)

    def gradient(self, w: np.ndarray) -> np.ndarray:
        """:return: the exact gradient of the cost, ``2 A w``"""
        return 2.0 * self.matrix @ np.asarray(w, dtype=np.float64)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        return np.ones(1, dtype=np.float32), {}

    def step(self, action: np.ndarray):
        w = np.clip(np.asarray(action, dtype=np.float64).reshape(self.n_params), -self.action_bound, self.action_bound)
        cost = self.cost(w)
        noise = float(self.noise_std * self.np_random.standard_normal()) if self.noise_std > 0 else 0.0
        self._last_w = w
        observation = np.ones(1, dtype=np.float32)
        return observation, -cost + noise, True, False, {"cost": cost, "noise": noise}

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        size = 96
        w = getattr(self, "_last_w", np.zeros(self.n_params))
        grid = np.linspace(-self.action_bound, self.action_bound, size)
        points = np.repeat(w[None, None, :], size, axis=0).repeat(size, axis=1)
        points[:, :, 0] = grid[None, :]
        if self.n_params > 1:
            points[:, :, 1] = grid[::-1, None]
        costs = np.einsum("hwi,ij,hwj->hw", points, self.matrix, points)
        shade = (255 * (1 - np.sqrt(costs / max(costs.max(), 1e-12)))).astype(np.uint8)
        image = np.stack([shade] * 3, axis=-1)
        column = int(np.clip(np.searchsorted(grid, w[0]), 0, size - 1))
        row = int(np.clip(size - 1 - np.searchsorted(grid, w[1] if self.n_params > 1 else 0.0), 0, size - 1))
        image[max(row - 1, 0) : row + 2, max(column - 1, 0) : column + 2] = (220, 30, 30)
        return image
