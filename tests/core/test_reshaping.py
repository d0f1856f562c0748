"""The SNR-optimal reshaped Gaussian: its solvers, the distribution, and the natural gradient it follows."""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

from sb3_wp import WeightPerturbation
from sb3_wp.distributions import GaussianPerturbation, ReshapedGaussianPerturbation, make_distribution
from sb3_wp.reshaping import optimal_variances, snr_objective, solve_slsqp, solve_structured
from sb3_wp.snr import anisotropic_snr

SOLVERS = {"slsqp": solve_slsqp, "structured": solve_structured}


def random_problem(seed):
    rng = np.random.default_rng(seed)
    n_params = int(rng.integers(2, 25))
    grad = rng.normal(size=n_params) * np.exp(rng.normal(0, 1.5, size=n_params))
    sigma0_sq = float(rng.uniform(0.01, 2.0))
    trace = n_params * sigma0_sq
    min_variance = float(rng.uniform(0.001, 0.5)) * sigma0_sq
    return rng, grad, trace, min_variance


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("solver", sorted(SOLVERS))
def test_solution_is_feasible_and_beats_isotropic_and_random_feasible_vectors(seed, solver):
    rng, grad, trace, min_variance = random_problem(seed)
    n_params = len(grad)
    variances = SOLVERS[solver](grad, trace, min_variance)
    assert abs(variances.sum() - trace) <= 1e-6 * trace
    assert variances.min() >= min_variance * (1 - 1e-6)
    best = anisotropic_snr(variances, grad)
    assert best >= anisotropic_snr(np.full(n_params, trace / n_params), grad) * (1 - 1e-9)
    # Random feasible vectors: the floor plus a Dirichlet share of the rest of the trace.
    shares = rng.dirichlet(np.full(n_params, 0.5), size=200)
    candidates = min_variance + (trace - n_params * min_variance) * shares
    assert best >= anisotropic_snr(candidates, grad).max() * (1 - 1e-9)


@pytest.mark.parametrize("seed", range(12))
def test_structured_solver_matches_slsqp(seed):
    _, grad, trace, min_variance = random_problem(100 + seed)
    reference = anisotropic_snr(solve_slsqp(grad, trace, min_variance), grad)
    assert anisotropic_snr(solve_structured(grad, trace, min_variance), grad) >= reference * (1 - 1e-7)


def test_structured_solver_matches_slsqp_over_a_wide_family_of_floors():
    # Floors from 1e-3 to 1 times the isotropic variance and N up to 40: optima on every kind of KKT segment,
    # including those where the active set changes (where a wrong segment bound costs 1e-7 to 10 % of the SNR).
    worst = 0.0
    for seed in range(100):
        rng = np.random.default_rng(1000 + seed)
        n_params = int(rng.integers(2, 40))
        grad = rng.normal(size=n_params) * np.exp(rng.normal(0, 1.5, size=n_params))
        isotropic = float(rng.uniform(0.01, 2.0))
        min_variance = float(10 ** rng.uniform(-3, 0)) * isotropic
        trace = n_params * isotropic
        structured = anisotropic_snr(solve_structured(grad, trace, min_variance), grad)
        worst = min(worst, structured / anisotropic_snr(solve_slsqp(grad, trace, min_variance), grad) - 1)
    assert worst >= -1e-7


@pytest.mark.parametrize("solver", sorted(SOLVERS))
def test_axis_aligned_gradient_puts_the_budget_on_that_axis(solver):
    grad = np.zeros(6)
    grad[2] = -3.0
    variances = SOLVERS[solver](grad, trace=6.0, min_variance=0.1)
    expected = np.full(6, 0.1)
    expected[2] = 6.0 - 5 * 0.1
    np.testing.assert_allclose(variances, expected, atol=1e-6)


def test_zero_gradient_and_solver_choice():
    np.testing.assert_allclose(optimal_variances(np.zeros(4), 4.0, 0.1), np.ones(4))
    for solver in SOLVERS.values():
        # No information: the isotropic split of the trace, whatever the floor.
        np.testing.assert_array_equal(solver(np.zeros(4), 6.0, 0.1), np.full(4, 1.5))
    grad = np.random.default_rng(0).normal(size=40)
    np.testing.assert_allclose(
        optimal_variances(grad, 40.0, 0.05), optimal_variances(grad, 40.0, 0.05, solver="slsqp"), rtol=1e-5, atol=1e-7
    )
    for name, solver in SOLVERS.items():
        # Dispatch to the solver named (the two agree to 1e-5, not bitwise).
        np.testing.assert_array_equal(optimal_variances(grad, 40.0, 0.05, solver=name), solver(grad, 40.0, 0.05))
    assert not np.array_equal(solve_slsqp(grad, 40.0, 0.05), solve_structured(grad, 40.0, 0.05))
    with pytest.raises(ValueError, match="solver"):
        optimal_variances(grad, 40.0, 0.05, solver="newton")
    with pytest.raises(ValueError, match="min_variance"):
        optimal_variances(grad, 40.0, 2.0)
    with pytest.raises(ValueError, match="trace"):
        optimal_variances(grad, -1.0, 0.05)


def fake_update(distribution, update):
    distribution.update(th.as_tensor(update, dtype=th.float64), th.zeros(1, len(update)), th.zeros(1), 0.0)


def test_isotropic_before_start_after_then_reshaped_from_the_momentum_estimate():
    distribution = ReshapedGaussianPerturbation(sigma=0.5, momentum=0.5, start_after=3, min_variance_ratio=0.1)
    distribution.setup(4)
    step = np.array([1.0, 0.2, 0.0, 0.0])
    for _ in range(3):
        np.testing.assert_array_equal(distribution.variances().numpy(), np.full(4, 0.25))
        fake_update(distribution, step)
    # Momentum from zero: (1 - 0.5) (1 + 0.5 + 0.25) step.
    np.testing.assert_allclose(distribution.momentum_estimate.numpy(), 0.875 * step)
    variances = distribution.variances().numpy()
    np.testing.assert_allclose(variances, optimal_variances(step, 4 * 0.25, 0.1 * 0.25), rtol=1e-12)
    assert variances.sum() == pytest.approx(1.0) and variances[0] > variances[1] >= variances[2] == pytest.approx(0.025)


def test_user_gradient_estimate_overrides_momentum_and_sigma_schedule_rescales():
    distribution = make_distribution(
        "reshaped", dict(sigma=lambda progress: progress, start_after=0, gradient_estimate=[0.0, 0.0, 2.0])
    )
    distribution.setup(3)
    fake_update(distribution, np.array([5.0, 0.0, 0.0]))
    relative = distribution.variances().numpy()
    assert relative.argmax() == 2
    distribution.set_progress_remaining(0.5)
    np.testing.assert_allclose(distribution.variances().numpy(), 0.25 * relative)
    samples = distribution.sample(200_000, th.Generator().manual_seed(0))
    np.testing.assert_allclose(samples.var(dim=0).numpy(), 0.25 * relative, rtol=0.02)
    distribution.set_gradient_estimate(None)
    fake_update(distribution, np.array([5.0, 0.0, 0.0]))
    assert distribution.variances().numpy().argmax() == 0
    with pytest.raises(ValueError, match="gradient_estimate"):
        distribution.set_gradient_estimate([1.0, 2.0])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(momentum=1.0), "momentum"),
        (dict(momentum=False), "momentum must be a number in \\[0, 1\\), got False"),
        (dict(min_variance_ratio=1.5), "min_variance_ratio must be a number in \\(0, 1\\], got 1.5"),
        (dict(start_after=-1), "start_after"),
        (dict(min_variance_ratio=0.0), "min_variance_ratio"),
        (dict(solver="sqp"), "solver"),
        (dict(sigma=-0.1), "sigma"),
        (dict(estimator="sgd"), "estimator must be one of \\['momentum', 'whitened'\\], got 'sgd'"),
        (dict(tempering=1.5), "tempering must be a number in \\[0, 1\\], got 1.5"),
        (dict(tempering="flat"), "tempering"),
        (dict(tempering=True), "tempering"),
    ],
)
def test_bad_arguments_are_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ReshapedGaussianPerturbation(**kwargs)


def test_mean_update_on_a_linear_cost_is_the_natural_gradient():
    # E[Δw] = η Σ ∇R for WeightPerturbation sampling the reshaped Gaussian, with Σ = σ² diag(x) from the
    # solver at the fixed estimate. Antithetic pairs make the bowl's differences R(w+z) - R(w-z) = -2 ∇Jᵀz
    # linear in z, and η is small enough that w stays put: every update is a draw of the same mean.
    matrix = np.diag([4.0, 1.0, 0.5, 0.25])
    start = np.ones(4)
    estimate = np.array([3.0, -1.0, 0.5, 0.2])
    sigma, learning_rate, n_perturbations, n_updates = 0.3, 1e-6, 100, 200
    env = make_vec_env("sb3_wp/QuadraticBowl-v0", n_envs=67, seed=0, env_kwargs=dict(n_params=4, matrix=matrix))
    noise_kwargs = dict(sigma=sigma, start_after=0, gradient_estimate=estimate)
    model = WeightPerturbation(
        "LinearPolicy",
        env,
        learning_rate,
        "reshaped",
        noise_kwargs,
        n_perturbations,
        baseline="value",
        antithetic=True,
        fitness_shaping="none",
        seed=3,
    )
    model.policy.set_flat_parameters(th.as_tensor(start))
    updates = []

    class Record(BaseCallback):
        def _on_step(self):
            return True

        def _on_rollout_end(self):
            updates.append(self.locals["update"].numpy())

    model.learn(n_updates * (2 * n_perturbations + 1), callback=Record())
    assert len(updates) == n_updates
    covariance = sigma**2 * np.diag(optimal_variances(estimate, 4.0, 0.05))
    assert not np.allclose(covariance, covariance[0, 0] * np.eye(4))
    expected = learning_rate * covariance @ (-2 * matrix @ start)
    assert np.linalg.norm(np.mean(updates, axis=0) - expected) <= 0.03 * np.linalg.norm(expected)
    plain = -2 * matrix @ start
    assert np.dot(expected, plain) / np.linalg.norm(expected) / np.linalg.norm(plain) < 0.99


def assert_same_state(first, second):
    assert first.keys() == second.keys()
    for key, value in first.items():
        if isinstance(value, th.Tensor):
            assert th.equal(second[key], value), key
        else:
            assert type(second[key]) is type(value) and second[key] == value, key


@pytest.mark.parametrize(
    "knobs",
    [
        {},
        dict(estimator="whitened"),
        dict(tempering=0.5),
        dict(min_variance_ratio=0.3, momentum=0.5),
        dict(estimator="whitened", tempering=0.25, momentum=0.0),
    ],
)
def test_reshaped_model_resumes_bitwise_after_save_and_load(tmp_path, knobs):
    def bowl():
        matrix = np.diag([9.0, 4.0, 1.0, 1.0, 0.25])
        return make_vec_env("sb3_wp/QuadraticBowl-v0", n_envs=3, seed=0, env_kwargs=dict(n_params=5, matrix=matrix))

    noise_kwargs = dict(sigma=0.2, start_after=4, **knobs)
    kwargs = dict(noise="reshaped", noise_kwargs=noise_kwargs, n_perturbations=5, seed=2, learning_rate=0.05)
    # 6 candidates on 3 envs: 6 env steps per update; 60 and 120 are update boundaries.
    straight = WeightPerturbation("LinearPolicy", bowl(), **kwargs)
    straight.policy.set_flat_parameters(th.ones(5))
    straight.learn(120)

    first = WeightPerturbation("LinearPolicy", bowl(), **kwargs)
    first.policy.set_flat_parameters(th.ones(5))
    first.learn(60)
    assert first.distribution.reshaping
    first.save(tmp_path / "half.zip")
    resumed = WeightPerturbation.load(tmp_path / "half.zip", env=bowl())
    assert_same_state(first.distribution.state_dict(), resumed.distribution.state_dict())
    resumed.learn(60, reset_num_timesteps=False)

    assert resumed.num_timesteps == straight.num_timesteps == 120
    np.testing.assert_array_equal(resumed.policy.parameters_to_vector(), straight.policy.parameters_to_vector())
    assert_same_state(straight.distribution.state_dict(), resumed.distribution.state_dict())
    variances = straight.distribution.variances().numpy()
    # Reshaping took place: the paper's setting spreads the variances at least 2:1; tempering spreads them less.
    assert variances.max() > (2.0 if not knobs else 1.2) * variances.min()


def test_state_dict_carries_the_settings():
    source = ReshapedGaussianPerturbation(estimator="whitened", tempering=0.3, momentum=0.2, min_variance_ratio=0.4)
    source.setup(3)
    target = ReshapedGaussianPerturbation()
    target.setup(3)
    target.load_state_dict(source.state_dict())
    settings = (target.estimator, target.tempering, target.momentum, target.min_variance_ratio)
    assert settings == ("whitened", 0.3, 0.2, 0.4)
    with pytest.raises(ValueError, match="estimator"):
        target.load_state_dict({**source.state_dict(), "estimator": "adam"})


def test_a_fresh_distributions_state_is_empty_and_round_trips():
    # Before setup there is nothing to carry: empty float64 tensors and no updates, loadable as they are.
    state = ReshapedGaussianPerturbation().state_dict()
    for key in ("momentum_estimate", "relative_variances", "gradient_estimate"):
        assert state[key].shape == (0,) and state[key].dtype == th.float64
    assert state["n_updates"] == 0
    target = ReshapedGaussianPerturbation()
    target.load_state_dict(state)
    assert target.n_updates == 0 and target.momentum_estimate.shape == (0,)


def test_the_state_is_float64_whatever_the_inputs_dtype():
    distribution = ReshapedGaussianPerturbation(momentum=0.9)
    distribution.setup(3)
    assert distribution.momentum_estimate.dtype == th.float64
    distribution.set_gradient_estimate(np.array([1.0, 0.5, 0.25], dtype=np.float32))
    assert distribution.gradient_estimate.dtype == th.float64
    distribution.set_gradient_estimate(None)
    assert distribution.gradient_estimate.dtype == th.float64 and distribution.gradient_estimate.shape == (0,)
    # A float32 update is averaged in float64: from zero, one update leaves exactly (1 - β) × the update.
    update = th.tensor([0.1, 0.2, 0.3], dtype=th.float32)
    distribution.update(update, th.zeros(1, 3), th.zeros(1), 0.0)
    assert th.equal(distribution.momentum_estimate, (1 - 0.9) * update.to(th.float64))
    state = {key: value.float() if th.is_tensor(value) else value for key, value in distribution.state_dict().items()}
    distribution.load_state_dict(state)
    for key in ("momentum_estimate", "relative_variances", "gradient_estimate"):
        assert getattr(distribution, key).dtype == th.float64


def test_reshaping_starts_after_eight_updates_by_default():
    distribution = ReshapedGaussianPerturbation()
    distribution.setup(3)
    step = th.tensor([1.0, 0.1, 0.01], dtype=th.float64)
    for _ in range(7):
        distribution.update(step, th.zeros(1, 3), th.zeros(1), 0.0)
    assert th.equal(distribution.relative_variances, th.ones(3, dtype=th.float64))
    distribution.update(step, th.zeros(1, 3), th.zeros(1), 0.0)
    assert distribution.relative_variances[0] > 2 * distribution.relative_variances[2]


def test_the_chosen_solver_computes_the_variances():
    estimate = np.array([3.0, 1.0, 0.5, 0.1])
    distribution = ReshapedGaussianPerturbation(start_after=0, gradient_estimate=estimate, solver="slsqp")
    distribution.setup(4)
    by_slsqp = optimal_variances(estimate, 4.0, distribution.min_variance_ratio, solver="slsqp")
    by_structured = optimal_variances(estimate, 4.0, distribution.min_variance_ratio, solver="structured")
    # The two solvers agree to their tolerance, not bitwise: the distribution's bits are SLSQP's.
    assert not np.array_equal(by_slsqp, by_structured)
    np.testing.assert_array_equal(distribution.relative_variances.numpy(), by_slsqp)


def test_tempering_zero_is_the_isotropic_gaussian_bitwise():
    gaussian = GaussianPerturbation(sigma=0.3)
    tempered = ReshapedGaussianPerturbation(sigma=0.3, start_after=0, gradient_estimate=[4.0, 1.0, 0.1], tempering=0)
    gaussian.setup(3)
    tempered.setup(3)
    fake_update(tempered, np.ones(3))
    assert th.equal(tempered.variances(), gaussian.variances())
    draws = [distribution.sample(7, th.Generator().manual_seed(3)) for distribution in (gaussian, tempered)]
    assert th.equal(*draws)


@pytest.mark.parametrize("tempering", [0.25, 0.5, 1.0])
def test_tempering_raises_the_optimum_to_a_power_at_the_same_trace(tempering):
    grad = np.array([4.0, 1.0, 0.5, 0.1, 0.0])
    distribution = ReshapedGaussianPerturbation(
        sigma=0.5, start_after=0, gradient_estimate=grad, tempering=tempering, min_variance_ratio=0.1
    )
    distribution.setup(5)
    optimum = solve_structured(grad, 5 * 0.25, 0.1 * 0.25)
    expected = optimum**tempering * (optimum.sum() / (optimum**tempering).sum())
    variances = distribution.variances().numpy()
    np.testing.assert_allclose(variances, expected, rtol=1e-12)
    assert variances.min() >= 0.1 * 0.25 * (1 - 1e-12)
    if tempering == 1.0:
        # The default: exactly the solver's variances, not a rescaled copy.
        np.testing.assert_array_equal(variances / 0.25, solve_structured(grad, 5.0, 0.1))


def test_whitened_estimator_averages_the_updates_divided_by_their_variances():
    momentum, sigma = 0.7, 0.4
    distribution = ReshapedGaussianPerturbation(sigma=sigma, momentum=momentum, start_after=2, estimator="whitened")
    distribution.setup(4)
    rng = np.random.default_rng(0)
    expected = np.zeros(4)
    for _ in range(6):
        variances = distribution.variances().numpy().copy()
        update = rng.normal(size=4) * np.array([3.0, 1.0, 0.3, 0.1])
        expected = momentum * expected + (1 - momentum) * update / variances
        fake_update(distribution, update)
    assert not np.allclose(distribution.variances().numpy(), sigma**2)
    np.testing.assert_allclose(distribution.momentum_estimate.numpy(), expected, rtol=1e-12)
    np.testing.assert_allclose(
        distribution.variances().numpy(), optimal_variances(expected, 4 * sigma**2, 0.05 * sigma**2), rtol=1e-10
    )


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: optimal_variances(np.ones(3), 3.0, 0.1, solver="newton"), "solver must be one of"),
        (lambda: optimal_variances(np.ones((2, 2)), 3.0, 0.1), r"grad_estimate must be a finite vector"),
        (lambda: optimal_variances(np.ones(0), 3.0, 0.1), r"grad_estimate must be a finite vector"),
        (lambda: optimal_variances(np.array([1.0, np.nan]), 3.0, 0.1), r"grad_estimate must be a finite vector"),
        (lambda: optimal_variances(np.ones(3), -1.0, 0.1), "trace must be a positive finite number"),
        (lambda: optimal_variances(np.ones(3), np.inf, 0.1), "trace must be a positive finite number"),
        (lambda: optimal_variances(np.ones(3), 0.0, 0.1), "trace must be a positive finite number"),
        (lambda: optimal_variances(np.ones(3), 3.0, 0.0), r"min_variance must be > 0 and at most trace / N = 1,"),
        (lambda: optimal_variances(np.ones(3), 3.0, 1.5), r"min_variance must be > 0 and at most trace / N = 1,"),
        (lambda: solve_slsqp(np.ones(3), 3.0, 1.5), r"min_variance must be > 0"),
        (lambda: ReshapedGaussianPerturbation(momentum=1.0), r"momentum must be a number in \[0, 1\)"),
        (lambda: ReshapedGaussianPerturbation(momentum=True), r"momentum must be a number in \[0, 1\)"),
        (lambda: ReshapedGaussianPerturbation(start_after=-1), "start_after must be an integer >= 0"),
        (lambda: ReshapedGaussianPerturbation(start_after=True), "start_after must be an integer >= 0"),
        (
            lambda: ReshapedGaussianPerturbation(min_variance_ratio=0.0),
            r"min_variance_ratio must be a number in \(0, 1\]",
        ),
        (lambda: ReshapedGaussianPerturbation(min_variance_ratio=True), r"min_variance_ratio must be a number in"),
        (lambda: ReshapedGaussianPerturbation(solver="sqp"), "solver must be one of"),
    ],
)
def test_bad_input_names_the_parameter_first(call, message):
    with pytest.raises(ValueError, match=f"^{message}"):
        call()


def test_boundary_values_are_accepted():
    # The floor may take the whole budget (every variance at the floor), and one parameter is a problem too.
    np.testing.assert_allclose(optimal_variances(np.array([1.0, 2.0]), 2.0, 1.0), [1.0, 1.0])
    np.testing.assert_allclose(optimal_variances(np.array([3.0]), 2.0, 0.5), [2.0])
    for solver in SOLVERS:
        np.testing.assert_allclose(optimal_variances(np.array([1.0, 2.0]), 2.0, 1.0, solver=solver), [1.0, 1.0])
    distribution = ReshapedGaussianPerturbation(sigma=0.1, momentum=0.0, start_after=0, min_variance_ratio=1.0)
    distribution.setup(3)
    fake_update(distribution, np.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(distribution.variances().numpy(), np.full(3, 0.01))


@pytest.mark.parametrize("seed", range(3))
def test_snr_objective_gradient_matches_central_differences(seed):
    # SLSQP is handed this Jacobian: a wrong one can still converge, near but not at the optimum.
    rng = np.random.default_rng(seed)
    squared_grad = rng.uniform(0.1, 3.0, size=5) ** 2
    variances = 3.0 * rng.dirichlet(np.ones(5))  # any trace, not only the solver's 1
    value, gradient = snr_objective(variances, squared_grad)
    step = 1e-6
    numeric = [
        (snr_objective(variances + step * e, squared_grad)[0] - snr_objective(variances - step * e, squared_grad)[0])
        / (2 * step)
        for e in np.eye(5)
    ]
    np.testing.assert_allclose(gradient, numeric, rtol=1e-5, atol=1e-8 * abs(value))
