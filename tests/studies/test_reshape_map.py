"""The reshaping study's pieces: estimates of a given cosine, the closed-form gains, break-even, estimators."""

import math

import numpy as np
import pytest

from experiments.reshape_cartpole import noise_corrected_cosines, participation_ratio
from experiments.reshape_map import (
    ESTIMATORS,
    break_even,
    draw_gradient,
    estimates_with_cosines,
    estimator_run,
    gains,
    monte_carlo_point,
)
from sb3_wp import snr
from sb3_wp.reshaping import optimal_variances


@pytest.mark.parametrize("family", ["gaussian", "cauchy"])
@pytest.mark.parametrize("n_params", [2, 7, 300])
def test_estimates_have_the_requested_cosine(family, n_params):
    rng = np.random.default_rng(n_params)
    grad = draw_gradient(family, n_params, rng)
    assert np.linalg.norm(grad) == pytest.approx(1.0)
    cosines = np.linspace(0, 1, 11)
    estimates = estimates_with_cosines(grad, cosines, rng.standard_normal(n_params))
    np.testing.assert_allclose(np.linalg.norm(estimates, axis=1), 1.0, rtol=1e-12)
    np.testing.assert_allclose(estimates @ grad, cosines, atol=1e-12)


def test_unknown_family_is_rejected():
    with pytest.raises(ValueError, match="family must be one of"):
        draw_gradient("uniform", 3, np.random.default_rng(0))


@pytest.mark.parametrize("n_perturbations, noise_ratio", [(1, 0.0), (3, 0.0), (4, 2.5)])
def test_gains_against_direct_formulas(n_perturbations, noise_ratio):
    rng = np.random.default_rng(1)
    grad = draw_gradient("gaussian", 12, rng)
    variances = optimal_variances(grad + 0.5 * rng.standard_normal(12), 12.0, 0.05)
    measured = gains(np.stack([np.ones(12), variances]), grad, n_perturbations, noise_ratio)
    np.testing.assert_allclose([measured[name][0] for name in measured], 1.0, rtol=1e-12)
    iso = snr.noisy_gaussian_snr(12, noise_ratio, n_perturbations)
    reshaped = snr.anisotropic_snr(variances, grad, noise_ratio, n_perturbations)
    assert measured["snr_gain"][1] == pytest.approx(reshaped / iso, rel=1e-10)

    # First-update cost reduction on J = wᵀw at w = g/2 in the linear regime, by brute force over the
    # step: E[J(w) - J(w + Δw)] = η gᵀΣg - η² E|Δw/η|², with E|Δw/η|² from the sample moments of z.
    z = rng.standard_normal((100_000, n_perturbations, 12))

    def mean_reduction(scale, step):
        perturbations = np.sqrt(scale) * z
        advantages = perturbations @ grad + math.sqrt(noise_ratio) * rng.standard_normal(z.shape[:2])
        update = -step * (advantages[..., None] * perturbations).mean(axis=1)
        return float((-update @ grad - (update**2).sum(axis=1)).mean())

    iso_parallel, iso_perpendicular = snr.anisotropic_moments(np.ones(12), grad, noise_ratio, n_perturbations)
    best_step = 1.0 / (2 * (iso_parallel + iso_perpendicular))
    for name, fraction in (("step_gain", 1.0), ("small_step_gain", 0.1)):
        ratio = mean_reduction(variances, fraction * best_step) / mean_reduction(np.ones(12), fraction * best_step)
        assert ratio == pytest.approx(measured[name][1], rel=0.05)


def test_best_step_reduction_is_an_increasing_function_of_the_snr():
    # max_η (η S - η² T) = |g|² SNR_n / (4 (1 + 2/n) (1 + SNR_n)) on the bowl (module doc), checked on an η grid.
    rng = np.random.default_rng(3)
    grad = rng.standard_normal(9)
    for n_perturbations in (1, 5):
        variances = rng.uniform(0.1, 3.0, size=9)
        parallel, perpendicular = snr.anisotropic_moments(variances, grad, 0.0, n_perturbations)
        weighted, spread = variances @ grad**2, parallel + perpendicular
        steps = np.linspace(0, 2 * weighted / spread, 200_001)
        best = (steps * weighted - steps**2 * spread).max()
        ratio = parallel / perpendicular
        expected = (grad @ grad) * ratio / (4 * (1 + 2 / n_perturbations) * (1 + ratio))
        assert best == pytest.approx(expected, rel=1e-8)


def test_break_even_interpolates_the_last_crossing():
    cosines = np.linspace(0, 1, 5)
    assert break_even(cosines, np.array([0.5, 0.8, 0.9, 1.1, 2.0])) == pytest.approx(0.5 + 0.25 * 0.1 / 0.2)
    # A dip below 1 after a first crossing counts: c* is where the gain stays above 1.
    assert break_even(cosines, np.array([1.2, 0.9, 1.5, 1.6, 2.0])) == pytest.approx(0.25 + 0.25 * 0.1 / 0.6)
    assert break_even(cosines, np.full(5, 1.5)) == 0.0
    assert math.isnan(break_even(cosines, np.array([0.1, 0.2, 0.3, 0.4, 0.9])))


def test_monte_carlo_point_agrees_with_its_closed_forms():
    point = monte_carlo_point("gaussian", 6, 0.7, 2, n_samples=20_000)
    for name in ("isotropic", "reshaped"):
        for measure in ("snr", "step"):
            error = point[f"{name}_{measure}_measured"] - point[f"{name}_{measure}_theory"]
            assert abs(error) <= 4 * point[f"{name}_{measure}_stderr"]
    assert point["isotropic_snr_theory"] == pytest.approx(snr.gaussian_snr(6, 2))


def test_probe_recovers_the_gradient_without_noise_and_reshaping_waits_for_start_after():
    run = estimator_run("gaussian", "probe", 0.0, seed=0, n_params=8, n_perturbations=4, n_updates=12)
    np.testing.assert_allclose(run["cosine"][1:], 1.0, rtol=1e-9)
    np.testing.assert_array_equal(run["snr_gain"][:8], 1.0)
    assert np.all(run["snr_gain"][9:] > 1.0)


@pytest.mark.parametrize("estimator", sorted(ESTIMATORS))
def test_estimator_runs_are_reproducible(estimator):
    first, second = (
        estimator_run("cauchy", estimator, 4.0, seed=5, n_params=10, n_perturbations=3, n_updates=15) for _ in range(2)
    )
    for key in ("cosine", "snr_gain"):
        np.testing.assert_array_equal(first[key], second[key])
    assert np.all(np.isfinite(first["snr_gain"])) and np.all(np.abs(first["cosine"]) <= 1 + 1e-12)


@pytest.mark.parametrize("error_ratio", [0.1, 0.4, 1.5])
def test_noise_corrected_cosines_recover_the_cosines_to_the_truth(error_ratio):
    # Two noisy copies of a gradient and their mean: the agreement predicts both cosines to the truth.
    rng = np.random.default_rng(7)
    n_params = 2000
    grad = rng.standard_normal(n_params)
    errors = rng.standard_normal((2, n_params)) * math.sqrt(error_ratio) * np.linalg.norm(grad) / math.sqrt(n_params)
    first, second = grad + errors

    def cosine(a, b):
        return a @ b / (np.linalg.norm(a) * np.linalg.norm(b))

    probe, reference = noise_corrected_cosines(cosine(first, second))
    assert probe == pytest.approx(cosine(first, grad), abs=0.02)
    assert reference == pytest.approx(cosine((first + second) / 2, grad), abs=0.02)
    assert all(math.isnan(value) for value in noise_corrected_cosines(-0.1))


def test_participation_ratio_of_the_gradient_families():
    rng = np.random.default_rng(2)
    assert participation_ratio(np.ones(50)) == pytest.approx(1.0)
    assert participation_ratio(np.eye(50)[3]) == pytest.approx(1 / 50)
    gaussian = np.mean([participation_ratio(draw_gradient("gaussian", 2000, rng)) for _ in range(20)])
    cauchy = np.mean([participation_ratio(draw_gradient("cauchy", 2000, rng)) for _ in range(20)])
    assert gaussian == pytest.approx(1 / 3, rel=0.05)
    assert cauchy < 0.01
