"""One parametrised suite over every registered distribution, plus the Gaussian and shell specifics."""

import math

import numpy as np
import pytest
import torch as th
from scipy import stats

from sb3_wp import snr
from sb3_wp.distributions import (
    NOISE_REGISTRY,
    GaussianPerturbation,
    PerturbationDistribution,
    ReshapedGaussianPerturbation,
    ShellPerturbation,
    expected_gaussian_norm,
    make_distribution,
)


@pytest.mark.parametrize("name", sorted(NOISE_REGISTRY))
def test_every_distribution_is_zero_mean_with_its_stated_second_moment(name):
    n_params, n_samples = 6, 200_000
    distribution = make_distribution(name)
    distribution.setup(n_params)
    samples = distribution.sample(n_samples, th.Generator().manual_seed(0))
    assert samples.shape == (n_samples, n_params) and samples.dtype == th.float64
    assert distribution.variances().dtype == distribution.covariance().dtype == th.float64
    scale = distribution.variances().sqrt()
    # Mean within 5 standard errors, second moment within 2 %.
    assert th.all(samples.mean(0).abs() < 5 * scale / math.sqrt(n_samples))
    np.testing.assert_allclose(
        (samples.T @ samples / n_samples).numpy(),
        distribution.covariance().numpy(),
        atol=0.02 * scale.max().item() ** 2,
    )


@pytest.mark.parametrize("name", sorted(NOISE_REGISTRY))
def test_every_distribution_state_round_trips_and_is_deterministic(name):
    first, second = make_distribution(name), make_distribution(name)
    first.setup(4)
    second.setup(4)
    first.set_progress_remaining(0.25)
    second.load_state_dict(first.state_dict())
    a = first.sample(3, th.Generator().manual_seed(5))
    b = second.sample(3, th.Generator().manual_seed(5))
    assert th.equal(a, b)
    with pytest.raises(ValueError, match="state keys"):
        second.load_state_dict({"unexpected": 1})


@pytest.mark.parametrize("name", sorted(NOISE_REGISTRY))
def test_every_distribution_needs_setup(name):
    with pytest.raises(RuntimeError, match="setup"):
        make_distribution(name).sample(1, th.Generator())
    with pytest.raises(ValueError, match="n_params"):
        make_distribution(name).setup(0)


def test_gaussian_is_normal_with_scheduled_sigma():
    distribution = GaussianPerturbation(sigma=lambda progress: 0.1 + progress)
    distribution.setup(3)
    distribution.set_progress_remaining(0.5)
    assert distribution.sigma == pytest.approx(0.6)
    samples = distribution.sample(50_000, th.Generator().manual_seed(1)).numpy().ravel()
    assert stats.kstest(samples / 0.6, "norm").pvalue > 1e-3


def test_shell_samples_have_fixed_length_and_uniform_direction():
    distribution = ShellPerturbation(radius=0.7)
    distribution.setup(3)
    samples = distribution.sample(50_000, th.Generator().manual_seed(2)).numpy()
    np.testing.assert_allclose(np.linalg.norm(samples, axis=1), 0.7, rtol=1e-12)
    # Uniform on the 2-sphere: each coordinate of the unit vector is uniform on [-1, 1] (Archimedes).
    assert stats.kstest(samples[:, 2] / 0.7, "uniform", args=(-1, 2)).pvalue > 1e-3


@pytest.mark.parametrize("n_params", [1, 2, 5, 30])
def test_default_shell_radius_is_the_gaussian_expected_length(n_params):
    sigma = 0.3
    samples = GaussianPerturbation(sigma)
    samples.setup(n_params)
    monte_carlo = samples.sample(200_000, th.Generator().manual_seed(3)).norm(dim=1).mean().item()
    assert expected_gaussian_norm(n_params, sigma) == pytest.approx(monte_carlo, rel=3e-3)
    shell = ShellPerturbation(sigma=sigma)
    shell.setup(n_params)
    assert shell.radius == pytest.approx(expected_gaussian_norm(n_params, sigma))


def test_defaults_are_the_documented_scale():
    # sigma = 0.05 for every distribution (ARS's delta_std); the shell's radius is then the Gaussian's E|z|.
    gaussian, shell = GaussianPerturbation(), ShellPerturbation()
    for distribution in (gaussian, shell):
        distribution.setup(5)
    assert gaussian.sigma == gaussian.noise_scale == 0.05
    assert shell.radius == pytest.approx(0.05 * stats.chi(5).mean(), rel=1e-12)


def test_a_state_without_progress_loads_at_the_start_of_training():
    distribution = GaussianPerturbation(sigma=lambda progress: progress)
    distribution.setup(2)
    distribution.set_progress_remaining(0.3)
    distribution.load_state_dict({}, strict=False)
    assert distribution.progress_remaining == 1.0 and distribution.sigma == 1.0


def test_make_distribution_passes_instances_through():
    instance = GaussianPerturbation(0.2)
    assert make_distribution(instance) is instance
    with pytest.raises(ValueError, match="noise_kwargs must be empty"):
        make_distribution(instance, dict(sigma=0.1))
    assert all(issubclass(cls, PerturbationDistribution) for cls in NOISE_REGISTRY.values())


def _scheduled_sigma_at_zero():
    distribution = GaussianPerturbation(sigma=lambda progress: progress)
    distribution.setup(2)
    distribution.set_progress_remaining(0.0)
    return distribution.sigma


@pytest.mark.parametrize(
    ("call", "error", "message"),
    [
        (lambda: GaussianPerturbation(0.0), ValueError, "sigma must be a positive finite number, got 0.0"),
        (lambda: GaussianPerturbation(True), ValueError, "sigma must be a positive finite number, got True"),
        (lambda: GaussianPerturbation("0.1"), ValueError, "sigma must be a positive finite number"),
        (lambda: GaussianPerturbation(math.inf), ValueError, "sigma must be a positive finite number"),
        (lambda: ShellPerturbation(radius=-1.0), ValueError, "radius must be a positive finite number"),
        (lambda: ShellPerturbation(sigma=0.0), ValueError, "sigma must be a positive finite number"),
        (lambda: GaussianPerturbation(lambda p: -1.0), ValueError, r"sigma\(1.000\) must be a positive finite number"),
        (_scheduled_sigma_at_zero, ValueError, r"sigma\(0.000\) must be a positive finite number, got 0.0"),
        (lambda: GaussianPerturbation().setup(0), ValueError, "n_params must be a positive integer, got 0"),
        (lambda: GaussianPerturbation().setup(True), ValueError, "n_params must be a positive integer"),
        (lambda: GaussianPerturbation().setup(2.0), ValueError, "n_params must be a positive integer"),
        (lambda: GaussianPerturbation().variances(), RuntimeError, r"GaussianPerturbation.setup\(n_params\) must be"),
        (lambda: make_distribution("uniform"), ValueError, r"noise must be one of \['gaussian', 'reshaped', 'shell'\]"),
        (lambda: make_distribution(3), ValueError, "noise must be one of"),
        (
            lambda: make_distribution("gaussian", dict(radius=1.0)),
            ValueError,
            r"noise_kwargs \['radius'\] not accepted by noise='gaussian'; accepted: \['sigma'\]",
        ),
        (
            lambda: make_distribution(GaussianPerturbation(), dict(sigma=1.0)),
            ValueError,
            "noise_kwargs must be empty when noise is a PerturbationDistribution instance",
        ),
        (
            lambda: GaussianPerturbation().load_state_dict({"unexpected": 1}),
            ValueError,
            r"GaussianPerturbation state keys \['unexpected'\] != expected \['progress_remaining'\]",
        ),
    ],
)
def test_bad_input_names_the_parameter_first(call, error, message):
    with pytest.raises(error, match=f"^{message}"):
        call()


def test_loading_a_state_non_strictly_ignores_nothing_it_knows():
    source = GaussianPerturbation(sigma=lambda p: p)
    source.setup(2)
    source.set_progress_remaining(0.3)
    target = GaussianPerturbation(sigma=lambda p: p)
    target.setup(2)
    target.load_state_dict({**source.state_dict(), "extra": 1}, strict=False)
    assert target.progress_remaining == 0.3 and target.sigma == pytest.approx(0.3)
    assert repr(target) == "GaussianPerturbation(noise_scale=0.3, n_params=2)"
    # The covariance is diagonal with the variances on it, every entry off the diagonal exactly zero.
    covariance = target.covariance().numpy()
    np.testing.assert_array_equal(covariance, np.diag(np.full(2, 0.09)))


THEORY_GRAD = np.array([2.0, -1.0, 0.5, 0.25])

#: One distribution of each kind on 4 parameters, the reshaped one anisotropic from its first sample.
THEORY_DISTRIBUTIONS = {
    "gaussian": lambda: GaussianPerturbation(sigma=0.05),
    "shell": lambda: ShellPerturbation(radius=0.1),
    "reshaped": lambda: ReshapedGaussianPerturbation(sigma=0.05, start_after=0, gradient_estimate=THEORY_GRAD),
}


def test_theory_distributions_cover_the_registry():
    assert set(THEORY_DISTRIBUTIONS) == set(NOISE_REGISTRY)


@pytest.mark.parametrize("name", sorted(THEORY_DISTRIBUTIONS))
@pytest.mark.parametrize("n_perturbations", [1, 4])
def test_theoretical_snr_is_the_snr_of_the_distributions_own_samples(name, n_perturbations):
    # A linear cost is the linear regime exactly: the closed form must match a Monte Carlo of the samples.
    distribution = THEORY_DISTRIBUTIONS[name]()
    distribution.setup(len(THEORY_GRAD))
    generator = th.Generator().manual_seed(0)

    def sample(rng, n, n_params):
        return distribution.sample(n, generator).numpy()

    noise_std = 0.05
    states = distribution.theory_state()[None, :]
    parallel, perpendicular = distribution.theoretical_snr_moments(
        states, THEORY_GRAD[None, :], np.array([noise_std**2]), n_perturbations
    )
    estimate = snr.monte_carlo_snr(
        lambda w: w @ THEORY_GRAD, np.zeros(4), THEORY_GRAD, sample, 100_000, 0.0, noise_std, n_perturbations
    )
    assert abs(float(parallel[0] / perpendicular[0]) - estimate) < 4 * estimate.stderr


@pytest.mark.parametrize("name", sorted(THEORY_DISTRIBUTIONS))
def test_theory_state_gives_the_variances_and_the_closed_forms_of_sb3_wp_snr(name):
    distribution = THEORY_DISTRIBUTIONS[name]()
    distribution.setup(len(THEORY_GRAD))
    states = np.stack([distribution.theory_state()] * 2)
    variances = distribution.variances().numpy()
    np.testing.assert_allclose(np.broadcast_to(distribution.state_variances(states), (2, 4)), [variances] * 2)
    parallel, perpendicular = distribution.theoretical_snr_moments(states, np.stack([THEORY_GRAD] * 2), np.zeros(2))
    if name == "shell":
        expected = snr.shell_snr(4, 0.1, float(np.linalg.norm(THEORY_GRAD)))
    else:
        expected = snr.anisotropic_snr(variances, THEORY_GRAD)
    np.testing.assert_allclose(parallel / perpendicular, [expected] * 2, rtol=1e-12)


def test_a_distribution_without_a_closed_form_has_no_theory():
    class Uniform(PerturbationDistribution):
        noise_scale = 1.0

        def sample(self, n, generator):
            return 2 * th.rand(n, self._require_setup(), generator=generator, dtype=th.float64) - 1

        def variances(self):
            return th.full((self._require_setup(),), 1 / 3, dtype=th.float64)

    distribution = Uniform()
    distribution.setup(3)
    states = distribution.theory_state()[None, :]
    np.testing.assert_array_equal(distribution.state_variances(states), [[1 / 3] * 3])
    assert distribution.theoretical_snr_moments(states, np.ones((1, 3)), np.zeros(1)) is None
