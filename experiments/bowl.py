r"""Weight perturbation on many quadratic bowls at once, for the Monte Carlo figures (1a, 1b, 3, shell map).

Thousands of independent runs are one batch of tensors instead of thousands of SB3 models. The update
is the one :class:`sb3_wp.WeightPerturbation` applies (reward form, value baseline ``b = R(w)``),

.. math:: \Delta w = \frac{\eta}{n} \sum_k \big(R(w + z_k) - R(w)\big)\, z_k, \qquad R = -J,

with perturbations drawn by the same :class:`~sb3_wp.distributions.PerturbationDistribution` objects; a
batch of one run seeded like the algorithm draws the same perturbations and follows the same weights
(``tests/studies/test_reproduce.py`` checks it).
"""

from __future__ import annotations

import numpy as np
import torch as th

from sb3_wp.distributions import PerturbationDistribution
from sb3_wp.envs.quadratic_bowl_v0 import QuadraticBowlEnv
from sb3_wp.snr import Sampler


class BowlBatch:
    """
    ``R`` quadratic bowls ``J_r(w) = wᵀ A_r w``, evaluated together.

    :param matrices: the matrices ``A_r``, shape ``(R, N, N)``
    """

    def __init__(self, matrices: th.Tensor) -> None:
        self.matrices = matrices.to(th.float64)

    @classmethod
    def from_env_matrices(cls, n_params: int, matrix: str, matrix_seeds: list[int]) -> BowlBatch:
        """
        Batch the matrices that ``sb3_wp/QuadraticBowl-v0`` builds, one run per seed.

        :param n_params: dimension ``N``
        :param matrix: ``"identity"`` or ``"random"`` (the env's ``BᵀB/N``)
        :param matrix_seeds: the env's ``matrix_seed`` of every run
        :return: the batch
        """
        matrices = [QuadraticBowlEnv(n_params, matrix=matrix, matrix_seed=seed).matrix for seed in matrix_seeds]
        return cls(th.as_tensor(np.stack(matrices)))

    @property
    def n_runs(self) -> int:
        return self.matrices.shape[0]

    @property
    def n_params(self) -> int:
        return self.matrices.shape[1]

    def cost(self, weights: th.Tensor) -> th.Tensor:
        """
        :param weights: one point per run ``(R, N)``, or several ``(R, K, N)``
        :return: ``wᵀ A_r w``, shape ``(R,)`` or ``(R, K)``
        """
        points = weights if weights.ndim == 3 else weights.unsqueeze(1)
        costs = (th.bmm(points, self.matrices) * points).sum(dim=-1)
        return costs if weights.ndim == 3 else costs.squeeze(1)

    def gradient(self, weights: th.Tensor) -> th.Tensor:
        """
        :param weights: one point per run, shape ``(R, N)``
        :return: ``∇J_r(w) = 2 A_r w``, shape ``(R, N)``
        """
        return 2.0 * th.bmm(self.matrices, weights.unsqueeze(-1)).squeeze(-1)


def wp_update(perturbations: th.Tensor, returns: th.Tensor, baseline: th.Tensor, learning_rate: float) -> th.Tensor:
    """
    The weight-perturbation update of every run (what ``WeightPerturbation._update`` computes for one).

    :param perturbations: ``z``, shape ``(R, n_perturbations, N)``
    :param returns: ``R(w + z)``, shape ``(R, n_perturbations)``
    :param baseline: ``b`` per run, shape ``(R,)``
    :param learning_rate: ``η``
    :return: ``Δw = η mean_k (R(w + z_k) - b) z_k``, shape ``(R, N)``
    """
    advantages = returns - baseline.unsqueeze(1)
    return learning_rate * th.einsum("rk,rkn->rn", advantages, perturbations) / perturbations.shape[1]


def wp_step(bowl: BowlBatch, weights: th.Tensor, perturbations: th.Tensor, learning_rate: float) -> th.Tensor:
    """
    One weight-perturbation update of every run, with the value baseline ``b = R(w)`` and ``R = -J``.

    :param bowl: the bowls, one per run
    :param weights: ``w`` per run, shape ``(R, N)``
    :param perturbations: ``z``, shape ``(R, n_perturbations, N)``
    :param learning_rate: ``η``
    :return: ``Δw``, shape ``(R, N)``
    """
    returns = -bowl.cost(weights.unsqueeze(1) + perturbations)
    return wp_update(perturbations, returns, baseline=-bowl.cost(weights), learning_rate=learning_rate)


def sample_batch(
    distribution: PerturbationDistribution, n_runs: int, n_perturbations: int, generator: th.Generator
) -> th.Tensor:
    """
    Perturbations for every run from one generator; for one run, the draw the algorithm makes.

    :param distribution: a set-up distribution
    :param n_runs: runs ``R``
    :param n_perturbations: perturbations per update
    :param generator: the random source
    :return: shape ``(R, n_perturbations, N)``
    """
    samples = distribution.sample(n_runs * n_perturbations, generator)
    return samples.reshape(n_runs, n_perturbations, -1)


def run_wp(
    bowl: BowlBatch,
    initial_weights: th.Tensor,
    distribution: PerturbationDistribution,
    learning_rate: float,
    n_updates: int,
    generator: th.Generator,
    n_perturbations: int = 1,
) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """
    Weight perturbation with the value baseline on every bowl of the batch.

    :param bowl: the bowls, one per run
    :param initial_weights: ``w₀``, shape ``(N,)`` or ``(R, N)``
    :param distribution: the perturbation distribution, set up for ``N`` parameters
    :param learning_rate: ``η``
    :param n_updates: updates per run
    :param generator: the random source
    :param n_perturbations: perturbations per update
    :return: costs ``J(w_t)`` for ``t = 0..n_updates``, shape ``(R, n_updates + 1)``; the updates and the
        true gradients ``∇J(w_t)`` they were taken at, each of shape ``(R, n_updates, N)``
    """
    weights = initial_weights.to(th.float64).expand(bowl.n_runs, bowl.n_params).clone()
    costs, updates, gradients = [bowl.cost(weights)], [], []
    for _ in range(n_updates):
        perturbations = sample_batch(distribution, bowl.n_runs, n_perturbations, generator)
        update = wp_step(bowl, weights, perturbations, learning_rate)
        gradients.append(bowl.gradient(weights))
        updates.append(update)
        weights = weights + update
        costs.append(bowl.cost(weights))
    return th.stack(costs, dim=1), th.stack(updates, dim=1), th.stack(gradients, dim=1)


def run_gradient_descent(bowl: BowlBatch, initial_weights: th.Tensor, step_size: float, n_updates: int) -> th.Tensor:
    """
    True gradient descent ``w ← w - α ∇J(w)``, the benchmark of Fig. 1a.

    :param bowl: the bowls
    :param initial_weights: ``w₀``, shape ``(N,)`` or ``(R, N)``
    :param step_size: ``α`` (``η σ²`` matches the expected WP step)
    :param n_updates: updates per run
    :return: costs ``J(w_t)`` for ``t = 0..n_updates``, shape ``(R, n_updates + 1)``
    """
    weights = initial_weights.to(th.float64).expand(bowl.n_runs, bowl.n_params).clone()
    costs = [bowl.cost(weights)]
    for _ in range(n_updates):
        weights = weights - step_size * bowl.gradient(weights)
        costs.append(bowl.cost(weights))
    return th.stack(costs, dim=1)


def distribution_sampler(distribution: PerturbationDistribution) -> Sampler:
    """
    Let :func:`sb3_wp.snr.monte_carlo_snr` draw from a perturbation distribution of the algorithm.

    The torch generator is seeded from the numpy one, so equal ``monte_carlo_snr`` seeds give equal
    underlying normal draws across distributions and radii (common random numbers: their SNR curves
    can be compared without the Monte Carlo noise of two independent estimates).

    :param distribution: a set-up distribution
    :return: a sampler ``(rng, n, n_params) -> (n, n_params)`` array
    """

    def sample(rng: np.random.Generator, n: int, n_params: int) -> np.ndarray:
        if n_params != distribution.n_params:
            raise ValueError(f"distribution has {distribution.n_params} parameters, the cost has {n_params}")
        generator = th.Generator().manual_seed(int(rng.integers(2**62)))
        return distribution.sample(n, generator).numpy()

    return sample


def identity_bowl_cost(points: np.ndarray) -> np.ndarray:
    """:return: ``J(w) = wᵀw`` of each row of ``points`` (the bowl with ``A = I``, vectorised for numpy)"""
    return (points**2).sum(axis=1)
