"""Seeds, not vectors: the Ray workers' candidates are the naive per-candidate vectors, the update their sum."""

import numpy as np
import pytest
import ray
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_wp import WeightPerturbation
from sb3_wp.distributions import NOISE_REGISTRY, PerturbationDistribution
from sb3_wp.evaluation.base import DenseCandidates, SeededCandidates, sample_candidates
from sb3_wp.evaluation.ray_workers import RayEvaluator
from sb3_wp.rng import NoiseTable, TorchRNG

N_PARAMS = 37
N_PERTURBATIONS = 5
TABLE_SIZE = 4096


def distribution(name: str) -> PerturbationDistribution:
    """A set-up distribution with a scale schedule; the reshaped one already reshaped, towards unequal entries."""
    result = NOISE_REGISTRY[name](sigma=lambda progress_remaining: 0.2 + 0.1 * progress_remaining)
    result.setup(N_PARAMS)
    if name == "reshaped":
        result.set_gradient_estimate(np.linspace(-1.0, 2.0, N_PARAMS))
        for _ in range(result.start_after):
            result.update(th.zeros(N_PARAMS), th.zeros(1, N_PARAMS), th.zeros(1), 0.0)
        assert result.reshaping and result.variances().std() > 0
    return result


def naive_perturbation(name: str, reference: PerturbationDistribution, window: np.ndarray) -> np.ndarray:
    """One perturbation from its table window, by the distribution's definition."""
    row = window.astype(np.float64)
    if name == "gaussian":
        return reference.sigma * row
    if name == "shell":
        return reference.radius * row / np.linalg.norm(row)
    return np.sqrt(reference.variances().numpy()) * row


def naive_perturbations(name: str, reference: PerturbationDistribution, table: NoiseTable, seed: int) -> np.ndarray:
    """Perturbation by perturbation: ``z_i``, then ``-z_i``, row ``i`` at the ``i``-th Philox draw of the seed."""
    offsets = np.random.Generator(np.random.Philox(key=seed)).integers(0, TABLE_SIZE - N_PARAMS + 1, N_PERTURBATIONS)
    rows = []
    for sign in (1.0, -1.0):
        for offset in offsets:
            rows.append(sign * naive_perturbation(name, reference, table.noise[offset : offset + N_PARAMS]))
    return np.stack(rows)


def naive_candidates(name: str, reference: PerturbationDistribution, table: NoiseTable, weights: np.ndarray, seed: int):
    """``w``, then ``w + z_i``, then ``w - z_i``."""
    return np.concatenate([weights[None], weights + naive_perturbations(name, reference, table, seed)])


def seeded(name: str, table: NoiseTable) -> tuple[SeededCandidates, PerturbationDistribution]:
    noise = distribution(name)
    weights = th.linspace(-0.5, 0.5, N_PARAMS, dtype=th.float64)
    candidates = sample_candidates(noise, weights, N_PERTURBATIONS, True, True, TorchRNG(0), table)
    assert isinstance(candidates, SeededCandidates) and len(candidates) == 2 * N_PERTURBATIONS + 1
    return candidates, noise


def assert_candidates_equal(name: str, actual: np.ndarray, expected: np.ndarray) -> None:
    if name == "gaussian":
        np.testing.assert_array_equal(actual, expected)
    else:  # a length or a standard deviation the reference takes in another order of operations
        np.testing.assert_allclose(actual, expected, rtol=1e-14, atol=1e-15)


@pytest.mark.parametrize("name", sorted(NOISE_REGISTRY))
def test_the_update_is_the_weighted_sum_of_the_naive_perturbations(name):
    table = NoiseTable(TABLE_SIZE)
    candidates, noise = seeded(name, table)
    reference = distribution(name)
    expected_vectors = naive_candidates(name, reference, table, candidates.weights.numpy(), candidates.seed)
    # The candidates are those of the distribution as it was sampled, whatever it learns afterwards.
    noise.set_progress_remaining(0.5)
    if name == "reshaped":
        noise.set_gradient_estimate(None)
    noise.update(th.linspace(1.0, 3.0, N_PARAMS), th.zeros(1, N_PARAMS), th.zeros(1), 0.0)
    assert_candidates_equal(name, candidates.vectors().numpy(), expected_vectors)

    kept = np.array([0, 2, 3, N_PERTURBATIONS, N_PERTURBATIONS + 3, 2 * N_PERTURBATIONS - 1])
    coefficients = th.tensor([0.5, -1.0, 2.0, 0.25, -3.0, 1.5], dtype=th.float64)
    perturbations = naive_perturbations(name, reference, table, candidates.seed)
    expected = coefficients.numpy() @ perturbations[kept]
    np.testing.assert_allclose(candidates.weighted_sum(coefficients, kept).numpy(), expected, rtol=1e-12, atol=1e-14)
    assert_candidates_equal(name, candidates.perturbations(kept).numpy(), perturbations[kept])


def test_without_a_noise_table_the_candidates_are_the_distributions_draws():
    noise = distribution("gaussian")
    weights = th.zeros(N_PARAMS, dtype=th.float64)
    candidates = sample_candidates(noise, weights, N_PERTURBATIONS, True, False, TorchRNG(3), None)
    drawn = noise.sample(N_PERTURBATIONS, TorchRNG(3).generator)
    assert isinstance(candidates, DenseCandidates)
    assert th.equal(candidates.vectors(), th.cat([drawn, -drawn]))


def test_a_noise_table_too_small_for_the_policy_is_refused():
    with pytest.raises(ValueError, match="no rows of 38"):
        NoiseTable(37).offsets(0, 1, 38)
    with pytest.raises(ValueError, match="size must be an integer >= 1"):
        NoiseTable(0)


@pytest.fixture(scope="module")
def bowl_evaluator():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    env = make_vec_env("sb3_wp/QuadraticBowl-v0", n_envs=1, seed=0, env_kwargs={"n_params": N_PARAMS})
    model = WeightPerturbation("LinearPolicy", env, seed=0)
    assert model.policy.n_params == N_PARAMS
    evaluator = RayEvaluator(model.env, model.policy, num_workers=1, noise_table_size=TABLE_SIZE)
    yield evaluator
    evaluator.close()
    ray.shutdown()


@pytest.mark.parametrize("name", sorted(NOISE_REGISTRY))
def test_a_worker_rebuilds_the_naive_candidates_from_the_seed(bowl_evaluator, name):
    candidates, _ = seeded(name, bowl_evaluator.noise_table)
    expected = naive_candidates(
        name, distribution(name), bowl_evaluator.noise_table, candidates.weights.numpy(), candidates.seed
    )
    indices = np.array([7, 0, 2, 10, 5])
    batch = ray.put(candidates.with_table(None))

    def rebuild(worker, batch, indices):
        return batch.with_table(worker.noise_table).vectors(indices).numpy()

    (worker,) = bowl_evaluator.workers
    assert_candidates_equal(name, ray.get(worker.__ray_call__.remote(rebuild, batch, indices)), expected[indices])


def test_ray_refuses_a_noise_table_smaller_than_the_policy(bowl_evaluator):
    model = WeightPerturbation("LinearPolicy", bowl_evaluator.env, seed=0)
    with pytest.raises(ValueError) as error:
        RayEvaluator(model.env, model.policy, num_workers=1, noise_table_size=N_PARAMS - 1)
    assert str(error.value) == "noise_table_size must be at least the policy's 37 parameters, got 36"
    with pytest.raises(ValueError, match="noise_table_size must be an integer >= 1"):
        RayEvaluator.check_arguments(noise_table_size=0)
