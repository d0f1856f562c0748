"""The closed-form SNRs against a Monte Carlo written here from the definition (paper Eqs. 4–5)."""

import math
import re
import warnings

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sb3_wp import snr

N_SAMPLES = 200_000
SAMPLER = snr.gaussian_sampler(0.1)


def naive_moments(perturbations, advantages, grad, n_perturbations=1):
    """Means of |Δw_∥|² and |Δw_⊥|² for Δw = mean_k advantage_k z_k, straight from Eqs. 4-5."""
    terms = advantages[:, None] * perturbations
    updates = terms.reshape(-1, n_perturbations, terms.shape[1]).mean(axis=1)
    unit = grad / np.linalg.norm(grad)
    parallel = (updates @ unit)[:, None] * unit
    perpendicular = updates - parallel
    return (parallel**2).sum(axis=1).mean(), (perpendicular**2).sum(axis=1).mean()


def naive_snr(perturbations, advantages, grad, n_perturbations=1):
    """Ratio of means of |Δw_∥|² and |Δw_⊥|² (Eqs. 4-5)."""
    parallel, perpendicular = naive_moments(perturbations, advantages, grad, n_perturbations)
    return parallel / perpendicular


def random_case(seed):
    rng = np.random.default_rng(seed)
    n_params = int(rng.integers(2, 12))
    sigma = float(rng.uniform(0.05, 2.0))
    grad = rng.normal(size=n_params) * rng.uniform(0.2, 5.0)
    noise_std = float(rng.uniform(0.0, 2.0) * sigma * np.linalg.norm(grad))
    value_error = float(rng.normal() * sigma * np.linalg.norm(grad))
    return rng, n_params, sigma, grad, noise_std, value_error


CASES = range(4)
# Averaging cases: fewer seeds, since each of their updates costs several perturbations.
AVERAGED_CASES = [(seed, 1) for seed in CASES] + [(seed, 3) for seed in range(2)]


@pytest.mark.parametrize(("seed", "n_perturbations"), AVERAGED_CASES)
def test_gaussian_snr_matches_monte_carlo(seed, n_perturbations):
    rng, n_params, sigma, grad, _, _ = random_case(seed)
    z = sigma * rng.standard_normal((N_SAMPLES * n_perturbations, n_params))
    measured = naive_snr(z, z @ grad, grad, n_perturbations)
    assert snr.gaussian_snr(n_params, n_perturbations) == pytest.approx(measured, rel=0.03)
    assert snr.gaussian_snr(n_params) == pytest.approx(3 / (n_params - 1))


@pytest.mark.parametrize(("seed", "n_perturbations"), AVERAGED_CASES)
def test_noisy_gaussian_snr_matches_monte_carlo(seed, n_perturbations):
    rng, n_params, sigma, grad, noise_std, value_error = random_case(seed)
    z = sigma * rng.standard_normal((N_SAMPLES * n_perturbations, n_params))
    advantages = z @ grad + value_error + noise_std * rng.standard_normal(len(z))
    phi = snr.noise_ratio(value_error, noise_std**2, sigma, float(np.linalg.norm(grad)))
    assert phi == pytest.approx((value_error**2 + noise_std**2) / (sigma**2 * grad @ grad))
    measured = naive_snr(z, advantages, grad, n_perturbations)
    assert snr.noisy_gaussian_snr(n_params, phi, n_perturbations) == pytest.approx(measured, rel=0.03)


@pytest.mark.parametrize("seed", CASES)
def test_random_walk_snr_matches_monte_carlo(seed):
    rng, n_params, sigma, grad, _, _ = random_case(seed)
    z = sigma * rng.standard_normal((N_SAMPLES, n_params))
    # A step size independent of J: the update direction carries no information about g.
    measured = naive_snr(z, rng.standard_normal(N_SAMPLES), grad)
    assert snr.random_walk_snr(n_params) == pytest.approx(measured, rel=0.03)
    assert snr.noisy_gaussian_snr(n_params, math.inf) == snr.random_walk_snr(n_params)


@pytest.mark.parametrize(("seed", "n_perturbations"), AVERAGED_CASES)
def test_anisotropic_snr_matches_monte_carlo(seed, n_perturbations):
    rng, n_params, sigma, grad, noise_std, _ = random_case(seed)
    variances = sigma**2 * rng.uniform(0.05, 3.0, size=n_params)
    z = np.sqrt(variances) * rng.standard_normal((N_SAMPLES * n_perturbations, n_params))
    advantages = z @ grad + noise_std * rng.standard_normal(len(z))
    measured = naive_snr(z, advantages, grad, n_perturbations)
    expected = snr.anisotropic_snr(variances, grad, noise_std**2, n_perturbations)
    assert expected == pytest.approx(measured, rel=0.03)
    # The second moments themselves, not only their ratio: a scale error common to both shows here.
    moments = snr.anisotropic_moments(variances, grad, noise_std**2, n_perturbations)
    assert moments == pytest.approx(naive_moments(z, advantages, grad, n_perturbations), rel=0.03)


@pytest.mark.parametrize("seed", CASES)
def test_anisotropic_snr_without_noise_is_the_corrected_eq16(seed):
    rng, n_params, sigma, grad, _, _ = random_case(seed)
    x = sigma**2 * rng.uniform(0.05, 3.0, size=n_params)
    a = grad**2
    # Eq. 16 with the factor 2 restored, written out independently of the moments.
    inverse_plus_one = (a.sum()) * ((a @ x) * x.sum() + 2 * (a @ x**2)) / (3 * (a @ x) ** 2)
    assert snr.anisotropic_snr(x, grad) == pytest.approx(1 / (inverse_plus_one - 1), rel=1e-12)


@pytest.mark.parametrize("seed", CASES)
def test_anisotropic_snr_with_equal_variances_is_gaussian_snr_and_batches(seed):
    rng, n_params, sigma, grad, _, _ = random_case(seed)
    batch = sigma**2 * np.outer(rng.uniform(0.1, 10, size=7), np.ones(n_params))
    np.testing.assert_allclose(snr.anisotropic_snr(batch, grad), snr.gaussian_snr(n_params), rtol=1e-12)
    assert snr.anisotropic_snr(batch[0], grad) == pytest.approx(3 / (n_params - 1), rel=1e-12)
    mixed = np.vstack([batch[0], sigma**2 * rng.uniform(0.1, 2.0, size=n_params)])
    np.testing.assert_allclose(snr.anisotropic_snr(mixed, grad), [snr.anisotropic_snr(row, grad) for row in mixed])


@pytest.mark.parametrize(("seed", "n_perturbations"), AVERAGED_CASES)
def test_shell_snr_matches_monte_carlo(seed, n_perturbations):
    rng, n_params, sigma, grad, noise_std, value_error = random_case(seed)
    radius = sigma * rng.uniform(0.3, 3.0)
    directions = rng.standard_normal((N_SAMPLES * n_perturbations, n_params))
    z = radius * directions / np.linalg.norm(directions, axis=1, keepdims=True)
    advantages = z @ grad + value_error + noise_std * rng.standard_normal(len(z))
    measured = naive_snr(z, advantages, grad, n_perturbations)
    noise_var = value_error**2 + noise_std**2
    expected = snr.shell_snr(n_params, radius, float(np.linalg.norm(grad)), noise_var, n_perturbations)
    assert expected == pytest.approx(measured, rel=0.03)
    moments = snr.shell_moments(n_params, radius, float(np.linalg.norm(grad)), noise_var, n_perturbations)
    assert moments == pytest.approx(naive_moments(z, advantages, grad, n_perturbations), rel=0.03)
    assert snr.shell_snr(n_params, radius, 1.0) == pytest.approx(snr.gaussian_snr(n_params))


def test_shell_snr_tends_to_random_walk_at_small_radius_with_noise():
    assert snr.shell_snr(4, 1e-6, 1.0, 0.5) == pytest.approx(snr.random_walk_snr(4), rel=1e-9)


def test_update_snr_is_a_ratio_of_means_with_a_per_update_gradient():
    rng = np.random.default_rng(0)
    updates = rng.normal(size=(1000, 3))
    grads = rng.normal(size=(1000, 3))
    unit = grads / np.linalg.norm(grads, axis=1, keepdims=True)
    parallel = ((updates * unit).sum(axis=1)) ** 2
    perpendicular = (updates**2).sum(axis=1) - parallel
    estimate = snr.update_snr(updates, grads)
    assert estimate == pytest.approx(parallel.sum() / perpendicular.sum(), rel=1e-12)
    assert estimate != pytest.approx(np.mean(parallel / perpendicular), rel=1e-3)
    assert snr.update_snr(-3 * updates, grads) == pytest.approx(estimate, rel=1e-12)


def test_update_snr_standard_error_matches_the_spread_of_repeats():
    rng = np.random.default_rng(1)
    grad = np.array([1.0, -2.0, 0.5, 0.0])
    estimates, stderrs = [], []
    for _ in range(200):
        z = rng.standard_normal((2000, 4))
        estimate = snr.update_snr((z @ grad)[:, None] * z, grad)
        estimates.append(float(estimate))
        stderrs.append(estimate.stderr)
    assert np.mean(stderrs) == pytest.approx(np.std(estimates), rel=0.15)


@pytest.mark.parametrize("seed", range(3))
def test_monte_carlo_snr_matches_the_closed_forms_in_the_linear_regime(seed):
    rng, n_params, sigma, grad, noise_std, value_error = random_case(seed)
    cost = lambda w: w @ grad  # noqa: E731
    weights = rng.normal(size=n_params)
    baseline = float(weights @ grad) - value_error
    phi = snr.noise_ratio(value_error, noise_std**2, sigma, float(np.linalg.norm(grad)))
    estimate = snr.monte_carlo_snr(
        cost, weights, grad, snr.gaussian_sampler(sigma), baseline=baseline, noise_std=noise_std, seed=seed
    )
    assert estimate == pytest.approx(snr.noisy_gaussian_snr(n_params, phi), rel=0.03)
    assert 3 * estimate.stderr < 0.03 * estimate and estimate.n_samples == N_SAMPLES
    variances = sigma**2 * rng.uniform(0.1, 2, size=n_params)
    averaged = snr.monte_carlo_snr(
        cost, weights, grad, snr.anisotropic_gaussian_sampler(variances), n_perturbations=3, seed=seed
    )
    assert averaged == pytest.approx(snr.anisotropic_snr(variances, grad, n_perturbations=3), rel=0.03)
    radius = 2 * sigma
    antithetic = snr.monte_carlo_snr(
        cost, weights, grad, snr.shell_sampler(radius), noise_std=noise_std, antithetic=True, seed=seed
    )
    # Antithetic pairs: the baseline cancels and the noise of (v⁺ - v⁻)/2 has variance σ_v²/2.
    expected = snr.shell_snr(n_params, radius, float(np.linalg.norm(grad)), noise_std**2 / 2)
    assert antithetic == pytest.approx(expected, rel=0.03)


def test_monte_carlo_snr_beyond_the_linear_regime_matches_a_naive_monte_carlo():
    # J = wᵀw at w = (1, 1), shell of radius 0.8, noise variance 0.3: second-order terms matter.
    weights, radius, noise_std = np.array([1.0, 1.0]), 0.8, math.sqrt(0.3)
    rng = np.random.default_rng(123)
    angles = rng.uniform(0, 2 * np.pi, size=N_SAMPLES)
    z = radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    advantages = ((weights + z) ** 2).sum(axis=1) + noise_std * rng.standard_normal(N_SAMPLES) - 2.0
    naive = naive_snr(z, advantages, 2 * weights)
    estimate = snr.monte_carlo_snr(
        lambda w: (w**2).sum(axis=1), weights, 2 * weights, snr.shell_sampler(radius), noise_std=noise_std, seed=7
    )
    assert estimate == pytest.approx(naive, rel=0.03)
    linear = snr.shell_snr(2, radius, float(np.linalg.norm(2 * weights)), 0.3)
    assert abs(estimate - linear) > 5 * estimate.stderr


def test_monte_carlo_snr_is_vectorised_and_deterministic():
    batch_sizes = []

    def cost(w):
        batch_sizes.append(len(w))
        return (w**2).sum(axis=1)

    arguments = (cost, np.ones(2), np.full(2, 2.0), snr.gaussian_sampler(0.3))
    first = snr.monte_carlo_snr(*arguments, n_samples=100_000, noise_std=0.3, seed=4)
    # The value baseline, then whole batches of perturbations (batch_size 65 536), never one sample at a time.
    assert batch_sizes == [1, 65_536, 100_000 - 65_536]
    assert float(snr.monte_carlo_snr(*arguments, n_samples=100_000, noise_std=0.3, seed=4)) == float(first)


BAD_CALLS = [
    (lambda: snr.gaussian_snr(1), "n_params must be an integer >= 2"),
    (lambda: snr.gaussian_snr(True), "n_params must be an integer >= 2"),
    (lambda: snr.gaussian_snr(3, 0), "n_perturbations must be an integer >= 1"),
    (lambda: snr.gaussian_snr(3, True), "n_perturbations must be an integer >= 1"),
    (lambda: snr.noisy_gaussian_snr(3, -1.0), "phi must be"),
    (lambda: snr.noisy_gaussian_snr(3, True), "phi must be"),
    (lambda: snr.noisy_gaussian_snr(3, "1"), "phi must be"),
    (lambda: snr.noise_ratio(math.nan, 1.0, 0.1, 1.0), "value_error must be finite"),
    (lambda: snr.noise_ratio(0.0, -1.0, 0.1, 1.0), "noise_var must be finite and >= 0"),
    (lambda: snr.noise_ratio(0.0, 1.0, 0.0, 1.0), "sigma must be finite and > 0"),
    (lambda: snr.noise_ratio(0.0, 1.0, 0.1, -1.0), "grad_norm must be finite and >= 0"),
    (lambda: snr.anisotropic_snr([1.0, -1.0], [1.0, 1.0]), "variances must be finite and >= 0"),
    (lambda: snr.anisotropic_snr([1.0], [1.0]), "variances must have a last axis of length N >= 2"),
    (lambda: snr.anisotropic_snr([1.0, 1.0], [1.0, math.inf]), "grad must be finite"),
    (lambda: snr.anisotropic_snr([1.0, 1.0], [1.0, 1.0], -1.0), "noise_var must be finite and >= 0"),
    (lambda: snr.shell_snr(3, 0.0, 1.0), "radius must be finite and > 0"),
    (lambda: snr.shell_snr(3, 1.0, -1.0), "grad_norm must be finite and >= 0"),
    (lambda: snr.shell_snr(3, 1.0, 1.0, -1.0), "noise_var must be finite and >= 0"),
    (lambda: snr.update_snr(np.ones((4, 3)), np.zeros(3)), "grad must be finite and nonzero"),
    (lambda: snr.update_snr(np.ones((4, 3)), np.ones(2)), re.escape("grad must have shape (3,) or (4, 3), got (2,)")),
    (lambda: snr.update_snr(np.ones(3), np.ones(3)), re.escape("updates must have shape (M, N) with N >= 2")),
    (lambda: snr.monte_carlo_snr(np.sum, np.ones(3), np.ones(2), SAMPLER), "weights and grad must have the same shape"),
    (lambda: snr.monte_carlo_snr(np.sum, np.ones(1), np.ones(1), SAMPLER), "weights and grad must have the same shape"),
    (lambda: snr.monte_carlo_snr(np.sum, np.ones(2), np.ones(2), "gaussian"), "sampler must be a callable"),
    (lambda: snr.monte_carlo_snr(np.sum, np.ones(2), np.ones(2), SAMPLER, 1), "n_samples must be an integer >= 2"),
    (lambda: snr.monte_carlo_snr(np.sum, np.ones(2), np.ones(2), SAMPLER, True), "n_samples must be an integer >= 2"),
    (lambda: snr.monte_carlo_snr(np.sum, np.ones(2), np.ones(2), SAMPLER, noise_std=-1), "noise_std must be finite"),
    (lambda: snr.monte_carlo_snr(np.sum, np.ones(2), np.ones(2), SAMPLER, batch_size=0), "batch_size must be an"),
    (lambda: snr.monte_carlo_snr(np.sum, np.ones(2), np.ones(2), SAMPLER, batch_size=True), "batch_size must be an"),
    (
        lambda: snr.pairwise_statistics(np.ones((2, 3)), np.ones(3)),
        re.escape("terms must have shape (n, N) with n >= 3"),
    ),
    (lambda: snr.pairwise_statistics(np.ones((4, 3)), np.zeros(3)), "variances must be finite and > 0"),
    (lambda: snr.pairwise_snr(np.ones((2, 4)), 0), "n_perturbations must be an integer >= 1"),
    (lambda: snr.gaussian_sampler(-1.0), "sigma must be finite and > 0"),
    (lambda: snr.shell_sampler(0.0), "radius must be finite and > 0"),
    (lambda: snr.anisotropic_gaussian_sampler([1.0, -1.0]), "variances must be finite and >= 0"),
    (
        lambda: snr.anisotropic_gaussian_sampler([1.0, 1.0])(np.random.default_rng(0), 4, 3),
        "sampler has 2 variances, the cost has 3 parameters",
    ),
]


@pytest.mark.parametrize(("call", "message"), BAD_CALLS)
def test_bad_input_is_rejected_with_the_parameter_named(call, message):
    # Anchored: the message starts with the parameter's name, exactly as the caller spelled it.
    with pytest.raises(ValueError, match=f"^{message}"):
        call()


@given(st.lists(st.floats(-1e3, 1e3), min_size=2, max_size=40))
def test_the_jackknife_of_a_mean_is_its_textbook_standard_error(values):
    samples = np.asarray(values)
    expected = samples.std(ddof=1) / math.sqrt(len(samples))
    assert snr.jackknife_stderr(samples, np.mean) == pytest.approx(expected, rel=1e-9, abs=1e-9)


def test_the_jackknife_of_a_ratio_of_means_agrees_with_the_delta_method():
    rng = np.random.default_rng(0)
    rows = np.column_stack([rng.gamma(2.0, size=4000), rng.gamma(5.0, size=4000)])
    delta = snr.ratio_of_means(rows[:, 0], rows[:, 1])
    jackknife = snr.jackknife_stderr(rows, lambda kept: kept[:, 0].sum() / kept[:, 1].sum())
    assert jackknife == pytest.approx(delta.stderr, rel=0.02)
    assert math.isnan(snr.jackknife_stderr(rows[:1], np.mean))


def test_accepted_limits_of_the_arguments():
    assert snr.noisy_gaussian_snr(3, 0) == snr.gaussian_snr(3)
    assert snr.noise_ratio(1.0, 0.0, 0.1, 0.0) == math.inf
    assert snr.noise_ratio(0.5, 0.75, 1.0, 1.0) == pytest.approx(1.0)
    cost = lambda w: (w**2).sum(axis=1)  # noqa: E731
    assert math.isfinite(snr.monte_carlo_snr(cost, np.ones(2), 2 * np.ones(2), SAMPLER, n_samples=2))
    assert math.isfinite(snr.monte_carlo_snr(cost, np.ones(2), 2 * np.ones(2), SAMPLER, n_samples=4, batch_size=1))


def test_degenerate_cases_give_nan_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert math.isnan(snr.anisotropic_snr([1.0, 2.0], [0.0, 0.0]))
        assert np.all(np.isnan(snr.anisotropic_moments([1.0, 2.0], [0.0, 0.0])[0]))
        assert math.isnan(snr.shell_snr(3, 1.0, 0.0))
    assert type(snr.anisotropic_snr([1.0, 2.0], [1.0, 0.5])) is float
    assert type(snr.shell_snr(3, 1.0, 1.0)) is float


def test_defaults_are_noise_free_single_perturbation():
    variances, grad = np.array([0.5, 1.0, 2.0]), np.array([1.0, -2.0, 0.5])
    np.testing.assert_array_equal(
        snr.anisotropic_moments(variances, grad), snr.anisotropic_moments(variances, grad, 0.0, 1)
    )
    np.testing.assert_array_equal(snr.shell_moments(3, 0.7, 2.0), snr.shell_moments(3, 0.7, 2.0, 0.0, 1))
    cost = lambda w: (w**2).sum(axis=1)  # noqa: E731
    arguments = (cost, np.ones(3), 2 * np.ones(3), SAMPLER)
    default = snr.monte_carlo_snr(*arguments, n_samples=70_000)
    explicit = snr.monte_carlo_snr(*arguments, 70_000, None, 0.0, 1, False, 0, 65_536)
    assert float(default) == float(explicit)


@pytest.mark.parametrize("n_perturbations", [1, 3])
def test_moments_of_a_batch_are_the_moments_of_each_row(n_perturbations):
    rng = np.random.default_rng(5)
    variances, grads = rng.uniform(0.1, 2.0, size=(3, 4)), rng.normal(size=(3, 4))
    batched = snr.anisotropic_moments(variances, grads, 0.3, n_perturbations)
    for row in range(3):
        single = snr.anisotropic_moments(variances[row], grads[row], 0.3, n_perturbations)
        np.testing.assert_allclose([batched[0][row], batched[1][row]], single, rtol=1e-12)
    radii, norms = np.array([0.5, 1.0, 2.0]), np.array([1.0, 3.0, 0.5])
    batched = snr.shell_moments(4, radii, norms, 0.3, n_perturbations)
    for row in range(3):
        np.testing.assert_allclose(
            [batched[0][row], batched[1][row]], snr.shell_moments(4, radii[row], norms[row], 0.3, n_perturbations)
        )


def test_ratio_of_means_standard_error_and_degenerate_windows():
    p, q = np.array([1.0, 3.0, 2.0]), np.array([2.0, 1.0, 4.0])
    estimate = snr.ratio_of_means(p, q)
    ratio = 6.0 / 7.0
    residual = p - ratio * q
    # The delta-method formula written out: sample variance (n - 1) of the residuals over M q̄².
    expected_stderr = math.sqrt(((residual - residual.mean()) ** 2).sum() / 2 / 3) / q.mean()
    assert float(estimate) == pytest.approx(ratio) and estimate.stderr == pytest.approx(expected_stderr)
    assert estimate.n_samples == 3
    assert math.isfinite(snr.ratio_of_means([1.0, 2.0], [0.5, 0.5]))
    for parallel, perpendicular in (([1.0], [1.0]), ([1.0, 2.0], [0.0, 0.0])):
        degenerate = snr.ratio_of_means(parallel, perpendicular)
        assert math.isnan(degenerate) and math.isnan(degenerate.stderr)
        assert degenerate.n_samples == len(parallel)


def test_estimate_repr_shows_value_error_and_count():
    assert repr(snr.SNREstimate(1.5, 0.25, 10)) == "SNREstimate(1.5 ± 0.25, n_samples=10)"


def naive_pairwise_statistics(terms, variances):
    """The four U-statistics as plain loops over distinct indices (whitened terms u_i = t_i / x)."""
    whitened = terms / variances
    n_terms = len(terms)
    indices = range(n_terms)
    triples = [
        (whitened[i] @ terms[k]) * (whitened[j] @ terms[k])
        for i in indices
        for j in indices
        for k in indices
        if len({i, j, k}) == 3
    ]
    pairs = [(i, j) for i in indices for j in indices if i != j]
    return np.array(
        [
            np.mean(triples),
            np.mean([whitened[i] @ whitened[j] for i, j in pairs]),
            np.mean([terms[i] @ terms[j] for i, j in pairs]),
            np.mean([terms[i] @ terms[i] for i in indices]),
        ]
    )


@pytest.mark.parametrize("seed", range(4))
def test_pairwise_statistics_are_the_u_statistics_over_distinct_indices(seed):
    rng = np.random.default_rng(seed)
    n_terms, n_params = int(rng.integers(3, 8)), int(rng.integers(2, 6))
    terms = rng.normal(size=(n_terms, n_params))
    variances = rng.uniform(0.1, 2.0, size=n_params)
    np.testing.assert_allclose(
        snr.pairwise_statistics(terms, variances), naive_pairwise_statistics(terms, variances), rtol=1e-10
    )
    # An isotropic Σ may be given by its one variance.
    np.testing.assert_allclose(
        snr.pairwise_statistics(terms, variances[:1]),
        naive_pairwise_statistics(terms, np.full(n_params, variances[0])),
        rtol=1e-10,
    )


def test_pairwise_statistics_are_unbiased_for_the_moments_of_one_term():
    # t = (gᵀz + ξ) z with z ~ N(0, diag(x)): E[(gᵀt)²] = |g|² E|t_∥|², E|t|² = E|t_∥|² + E|t_⊥|², m = x ∘ g.
    rng = np.random.default_rng(0)
    n_updates, n_terms = 20_000, 4
    variances, grad, noise_var = np.array([0.5, 1.0, 2.0]), np.array([1.0, -0.5, 0.25]), 0.3
    z = np.sqrt(variances) * rng.standard_normal((n_updates, n_terms, 3))
    terms = (z @ grad + math.sqrt(noise_var) * rng.standard_normal((n_updates, n_terms)))[..., None] * z
    statistics = np.stack([snr.pairwise_statistics(update_terms, variances) for update_terms in terms])
    parallel, perpendicular = snr.anisotropic_moments(variances, grad, noise_var)
    expected = np.array(
        [grad @ grad * parallel, grad @ grad, ((variances * grad) ** 2).sum(), parallel + perpendicular]
    )
    standard_errors = statistics.std(axis=0) / math.sqrt(n_updates)
    assert np.all(np.abs(statistics.mean(axis=0) - expected) < 5 * standard_errors), (statistics.mean(axis=0), expected)


@pytest.mark.parametrize("n_perturbations", [1, 8])
def test_pairwise_snr_of_exact_statistics_is_the_closed_form(n_perturbations):
    # Isotropic Gaussian without noise: the statistics' expectations give Eq. 11 and (n + 2)/(N - 1).
    n_params, sigma = 5, 0.3
    grad = np.arange(1.0, n_params + 1)
    variances = np.full(n_params, sigma**2)
    parallel, perpendicular = snr.anisotropic_moments(variances, grad)
    grad_sq = grad @ grad
    row = [grad_sq * parallel, grad_sq, sigma**4 * grad_sq, parallel + perpendicular]
    update_level, single = snr.pairwise_snr(np.array([row, row]), n_perturbations)
    assert single == pytest.approx(snr.gaussian_snr(n_params), rel=1e-12)
    assert update_level == pytest.approx(snr.gaussian_snr(n_params, n_perturbations), rel=1e-12)
