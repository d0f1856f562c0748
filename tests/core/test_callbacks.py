"""SNRCallback on the quadratic bowl: measured SNR against the closed forms, estimator path, TensorBoard."""

import functools
import math

import numpy as np
import pytest
import torch as th
from rl_zoo3.utils import get_callback_list
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from sb3_wp import WeightPerturbation, snr
from sb3_wp.algorithm import PAPER_UPDATE
from sb3_wp.callbacks import SNRCallback
from sb3_wp.distributions import PerturbationDistribution, ReshapedGaussianPerturbation, ShellPerturbation

SIGMA = 0.01


def bowl_model(n_params, n_perturbations, noise_std=0.0, matrix="identity", antithetic=False, **kwargs):
    n_candidates = n_perturbations * (2 if antithetic else 1) + 1
    env = make_vec_env(
        "sb3_wp/QuadraticBowl-v0",
        n_envs=n_candidates,
        seed=0,
        env_kwargs=dict(n_params=n_params, noise_std=noise_std, matrix=matrix),
    )
    # The paper's update (value baseline, unshaped), the one the closed forms describe.
    kwargs = {**PAPER_UPDATE, "noise_kwargs": dict(sigma=SIGMA), "learning_rate": 1e-3, "seed": 0, **kwargs}
    kwargs["antithetic"] = antithetic
    model = WeightPerturbation("LinearPolicy", env, n_perturbations=n_perturbations, **kwargs)
    model.policy.set_flat_parameters(th.ones(n_params))
    return model, n_candidates


def train(model, callback, n_updates, steps_per_update):
    model.learn(n_updates * steps_per_update, callback=callback)
    assert callback.history, "no window was completed"
    return callback.history[-1]


@pytest.mark.parametrize("noise", [False, True])
@pytest.mark.parametrize("n_params", [2, 5, 10])
def test_exact_gradient_snr_matches_eq11_and_eq14(n_params, noise):
    n_perturbations, n_updates = 64, 400
    # Noise with φ = 2σ_v² / (σ² |g|²) = 1 at w = 1 (|g|² = 4N); the value baseline is noisy too.
    noise_std = math.sqrt(SIGMA**2 * 4 * n_params / 2) if noise else 0.0
    model, steps = bowl_model(n_params, n_perturbations, noise_std)
    callback = SNRCallback(window=n_updates)
    logged = train(model, callback, n_updates, steps)
    assert callback.exact
    phi = 2 * noise_std**2 / (SIGMA**2 * 4 * n_params)
    expected_single = snr.noisy_gaussian_snr(n_params, phi)
    assert logged["snr/measured_single"] == pytest.approx(expected_single, rel=0.05)
    # w barely moves (η = 1e-3), so the window's theory is Eq. 14 at the start.
    assert logged["snr/theory_single"] == pytest.approx(expected_single, rel=0.01)
    assert logged["snr/phi"] == pytest.approx(phi, rel=0.02, abs=1e-12)
    expected_update = snr.noisy_gaussian_snr(n_params, phi, n_perturbations)
    assert logged["snr/theory"] == pytest.approx(expected_update, rel=0.02)
    assert abs(logged["snr/measured"] - logged["snr/theory"]) < 4 * logged["snr/measured_stderr"]
    assert logged["snr/n_params"] == n_params
    assert 0 < logged["snr/cos_update_grad"] <= 1


@pytest.mark.parametrize("noise", ["reshaped", "shell"])
def test_theory_follows_the_distribution(noise):
    n_params, n_perturbations, n_updates = 4, 32, 300
    matrix = np.diag([4.0, 1.0, 0.5, 0.25])
    noise_std = 0.02
    if noise == "reshaped":
        grad = 2 * matrix @ np.ones(n_params)
        distribution = ReshapedGaussianPerturbation(sigma=SIGMA, start_after=0, gradient_estimate=grad)
        antithetic = False
    else:
        distribution = ShellPerturbation(radius=2 * SIGMA)
        antithetic = True
    model, steps = bowl_model(
        n_params, n_perturbations, noise_std, matrix, antithetic, noise=distribution, noise_kwargs=None
    )
    logged = train(model, SNRCallback(window=n_updates), n_updates, steps)
    grad = 2 * matrix @ np.ones(n_params)
    if noise == "reshaped":
        variances = distribution.variances().numpy()
        expected = snr.anisotropic_snr(variances, grad, 2 * noise_std**2)
    else:
        expected = snr.shell_snr(n_params, 2 * SIGMA, float(np.linalg.norm(grad)), 2 * noise_std**2)
    assert logged["snr/theory_single"] == pytest.approx(expected, rel=0.01)
    assert logged["snr/measured_single"] == pytest.approx(expected, rel=0.05)
    assert abs(logged["snr/measured"] - logged["snr/theory"]) < 4 * logged["snr/measured_stderr"]


def test_antithetic_theory_takes_the_half_difference_noise():
    # An antithetic pair's term carries σ_v²/2 (the baseline cancels), one candidate's term 2σ_v² (value baseline).
    n_params, n_perturbations, noise_std = 3, 8, 0.05
    model, steps = bowl_model(n_params, n_perturbations, noise_std, antithetic=True)
    logged = train(model, SNRCallback(window=20), 20, steps)
    signal = SIGMA**2 * 4 * n_params  # σ²|g|² at w = 1, where w stays (η = 1e-3)
    expected = snr.noisy_gaussian_snr(n_params, noise_std**2 / 2 / signal, n_perturbations)
    assert logged["snr/theory"] == pytest.approx(expected, rel=0.01)
    assert logged["snr/theory_single"] == pytest.approx(
        snr.noisy_gaussian_snr(n_params, 2 * noise_std**2 / signal), rel=0.01
    )


class UniformPerturbation(PerturbationDistribution):
    """Uniform in a cube: zero mean, known variances, no closed-form SNR."""

    noise_scale = SIGMA

    def sample(self, n, generator):
        return SIGMA * (2 * th.rand(n, self._require_setup(), generator=generator, dtype=th.float64) - 1)

    def variances(self):
        return th.full((self._require_setup(),), SIGMA**2 / 3, dtype=th.float64)


@pytest.mark.parametrize("gradient", ["exact", "pairwise"])
def test_a_distribution_without_a_closed_form_is_measured_without_theory(gradient):
    model, steps = bowl_model(3, 8, noise_std=0.01, noise=UniformPerturbation(), noise_kwargs=None)
    logged = train(model, SNRCallback(window=10, gradient=gradient), 20, steps)
    assert math.isfinite(logged["snr/measured_single"]) and logged["snr/window"] == 10
    assert not {"snr/theory", "snr/theory_single", "snr/phi"} & set(logged)


@functools.cache
def estimator_run(gradient, n_params, noise, n_updates):
    """
    One window of an estimator path on the bowl, noise with φ = 1 when on.

    :return: relative errors of ``snr/measured_single`` and ``snr/measured`` against Eq. 14, the logged
        values, the callback's probe steps and the model's step count
    """
    n_perturbations = 32 if gradient == "probe" else 16
    noise_std = math.sqrt(SIGMA**2 * 4 * n_params / 2) if noise else 0.0
    model, steps = bowl_model(n_params, n_perturbations, noise_std)
    if gradient == "probe":
        callback = SNRCallback(window=n_updates, gradient="probe", eval_freq=1)
        probe_waves = math.ceil((4 * n_params + 8) / steps)
        # A few probes are too ill-conditioned to resolve |g|² and score nothing: run some spare updates.
        logged = train(model, callback, n_updates + 20, steps * (1 + probe_waves))
    else:
        callback = SNRCallback(window=n_updates, gradient="pairwise")
        logged = train(model, callback, n_updates, steps)
    assert callback.source == gradient
    phi = 2 * noise_std**2 / (SIGMA**2 * 4 * n_params)
    single = logged["snr/measured_single"] / snr.noisy_gaussian_snr(n_params, phi) - 1
    update = logged["snr/measured"] / snr.noisy_gaussian_snr(n_params, phi, n_perturbations) - 1
    return single, update, logged, callback.probe_steps, (model.num_timesteps, n_updates * steps)


def test_estimator_path_is_within_15_percent_of_the_truth_on_average():
    errors = []
    for n_params in (2, 5, 10):
        for noise in (False, True):
            single, _, logged, probe_steps, _ = estimator_run("probe", n_params, noise, 200)
            assert 0 < logged["snr/probe_steps"] <= probe_steps
            errors.append(abs(single))
    assert np.mean(errors) < 0.15, errors


def test_pairwise_estimator_is_within_15_percent_of_the_truth_on_average():
    errors = []
    for n_params in (10, 30):
        for noise in (False, True):
            single, update, logged, _, (timesteps, expected_timesteps) = estimator_run("pairwise", n_params, noise, 300)
            assert "snr/probe_steps" not in logged
            assert timesteps == expected_timesteps
            errors += [abs(single), abs(update)]
    assert np.mean(errors) < 0.15, errors


#: Per configuration (gradient, N, noise, scored updates): the largest relative error of one window, single
#: perturbation and update level, sized as |mean| + 4 standard deviations of the errors over 6 seeds
#: (``python -m benchmarks.snr_estimators --seeds 6``, docs/BENCHMARKS.md "SNR estimators").
#: None where the estimator does not resolve the quantity: the probe's update-level SNR at N = 2 with noise,
#: whose one perpendicular direction is smaller than the probe's covariance correction (error +130 % ± 290 %).
ESTIMATOR_TOLERANCES = {
    ("probe", 2, False, 200): (0.25, 0.40),
    ("probe", 2, True, 200): (0.57, None),
    ("probe", 5, False, 200): (0.13, 0.17),
    ("probe", 5, True, 200): (0.21, 0.56),
    ("probe", 10, False, 200): (0.09, 0.15),
    ("probe", 10, True, 200): (0.15, 0.43),
    ("probe", 5, True, 800): (0.10, 0.43),
    ("probe", 10, True, 800): (0.07, 0.18),
    ("pairwise", 10, False, 300): (0.51, 0.26),
    ("pairwise", 10, True, 300): (0.47, 0.26),
    ("pairwise", 30, False, 300): (0.45, 0.26),
    ("pairwise", 30, True, 300): (0.63, 0.32),
}


@pytest.mark.parametrize("config", list(ESTIMATOR_TOLERANCES), ids=lambda config: "-".join(map(str, config)))
def test_each_estimator_configuration_is_within_its_measured_spread(config):
    single, update, _, _, _ = estimator_run(*config)
    single_tolerance, update_tolerance = ESTIMATOR_TOLERANCES[config]
    assert abs(single) <= single_tolerance
    if update_tolerance is not None:
        assert abs(update) <= update_tolerance


def test_callback_does_not_change_training():
    plain, steps = bowl_model(5, 8, noise_std=0.05)
    plain.learn(60 * steps)
    watched, _ = bowl_model(5, 8, noise_std=0.05)
    watched.learn(60 * steps, callback=SNRCallback(window=10))
    np.testing.assert_array_equal(plain.policy.parameters_to_vector(), watched.policy.parameters_to_vector())

    # Probes add env steps but no draws from the training generator: compare after as many updates.
    probed, _ = bowl_model(5, 8, noise_std=0.05)
    callback = SNRCallback(window=10, gradient="probe", eval_freq=3)
    probed.learn(60 * steps, callback=callback)
    assert callback.probe_steps > 0 and probed._n_updates < 60
    reference, _ = bowl_model(5, 8, noise_std=0.05)
    reference.learn(probed._n_updates * steps)
    np.testing.assert_array_equal(reference.policy.parameters_to_vector(), probed.policy.parameters_to_vector())


def test_probe_budget_bounds_the_probe_steps():
    model, _ = bowl_model(3, 8)
    callback = SNRCallback(window=5, gradient="probe", probe_budget=0.1)
    model.learn(3000, callback=callback)
    training_steps = model.num_timesteps - callback.probe_steps
    # Before the first value the probes may spend the planned run's budget early (3000 steps planned).
    assert 0 < callback.probe_steps <= 0.1 * max(training_steps, 3000)
    assert callback.history, "the probes gave no value within the run"


def scalars(log_dir):
    (run,) = [path for path in log_dir.iterdir() if path.is_dir()]
    accumulator = EventAccumulator(str(run))
    accumulator.Reload()
    return {tag: [event.value for event in accumulator.Scalars(tag)] for tag in accumulator.Tags()["scalars"]}


def test_tensorboard_event_files_hold_the_snr_scalars(tmp_path):
    model, steps = bowl_model(3, 16, noise_std=0.03, tensorboard_log=str(tmp_path / "exact"))
    model.learn(60 * steps, callback=SNRCallback(window=20, log_freq=20))
    logged = scalars(tmp_path / "exact")
    for tag in ("measured", "theory", "measured_single", "theory_single", "phi", "cos_update_grad"):
        values = logged[f"snr/{tag}"]
        assert len(values) == 3 and all(math.isfinite(value) for value in values)
    assert logged["snr/n_params"] == [3.0] * 3
    assert all(0 < value < 10 for value in logged["snr/measured_single"])
    assert all(-1 <= value <= 1 for value in logged["snr/cos_update_grad"])
    assert "snr/probe_steps" not in logged

    # An MlpPolicy hides the bowl's gradient: the callback falls back to its estimator.
    env = make_vec_env("sb3_wp/QuadraticBowl-v0", n_envs=9, seed=0, env_kwargs=dict(n_params=2))
    mlp = WeightPerturbation(
        "MlpPolicy", env, policy_kwargs=dict(net_arch=[2]), seed=0, tensorboard_log=str(tmp_path / "mlp")
    )
    callback = SNRCallback(window=4, eval_freq=1)
    mlp.learn(9 * 80, callback=callback)
    assert not callback.exact
    logged = scalars(tmp_path / "mlp")
    assert logged["snr/n_params"][0] == mlp.policy.n_params
    assert logged["snr/probe_steps"] == sorted(logged["snr/probe_steps"]) and logged["snr/probe_steps"][0] > 0


def test_zoo_yaml_entry_builds_the_callback():
    (callback,) = get_callback_list({"callback": "sb3_wp.callbacks.SNRCallback"})
    assert isinstance(callback, SNRCallback)
    (callback,) = get_callback_list({"callback": [{"sb3_wp.callbacks.SNRCallback": dict(window=7)}]})
    assert callback.window == 7


def test_gradient_source_requested_where_it_is_unavailable():
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=0)
    model = WeightPerturbation("LinearPolicy", env, seed=0)
    with pytest.raises(ValueError, match="gradient='exact'"):
        model.learn(400, callback=SNRCallback(gradient="exact"))
    few = WeightPerturbation("LinearPolicy", env, n_perturbations=2, seed=0)
    with pytest.raises(ValueError, match="gradient='pairwise'"):
        few.learn(400, callback=SNRCallback(gradient="pairwise"))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(window=0), "window"),
        (dict(log_freq=0), "log_freq"),
        (dict(gradient="true"), "gradient"),
        (dict(eval_freq=0), "eval_freq"),
        (dict(n_probe=7), "n_probe"),
        (dict(probe_budget=0.0), "probe_budget"),
        (dict(seed=-1), "seed"),
    ],
)
def test_bad_arguments_are_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SNRCallback(**kwargs)


class SNRHistoryWatcher(BaseCallback):
    """Records, after every update, the update and its weights and how many values the SNR callback has logged."""

    def __init__(self, snr_callback):
        super().__init__()
        self.snr_callback = snr_callback
        self.updates, self.weights, self.logged_values = [], [], []

    def _on_step(self):
        return True

    def _on_rollout_end(self):
        self.updates.append(self.locals["update"].numpy().copy())
        self.weights.append(self.locals["weights"].numpy().copy())
        self.logged_values.append(len(self.snr_callback.history))


def test_a_short_run_logs_online_and_flushes_its_last_partial_window(tmp_path):
    # Pendulum with 16 updates: far fewer than the default window of 50 scored updates.
    env = make_vec_env("Pendulum-v1", n_envs=9, seed=0)
    model = WeightPerturbation("LinearPolicy", env, seed=0, tensorboard_log=str(tmp_path), **PAPER_UPDATE)
    callback = SNRCallback()
    model.learn(16 * 9 * 200, callback=callback)
    assert model._n_updates == 16
    # Probes of 4N + 8 rollouts do not fit 5% of a 16-update run: the rollout-free estimator is used.
    assert callback.source == "pairwise"
    assert [values["snr/window"] for values in callback.history] == [5, 10, 15, 16]
    logged = scalars(tmp_path)
    assert len(logged["snr/measured"]) == 4 and logged["snr/window"] == [5.0, 10.0, 15.0, 16.0]
    assert all(math.isfinite(value) and value > 0 for value in logged["snr/measured_stderr"])
    (run,) = [path for path in tmp_path.iterdir() if path.is_dir()]
    accumulator = EventAccumulator(str(run))
    accumulator.Reload()
    assert accumulator.Scalars("snr/measured")[-1].step == model.num_timesteps


def test_the_running_window_holds_the_last_window_scored_updates():
    n_params, n_perturbations, window, log_freq, n_updates = 4, 8, 10, 5, 30
    model, steps = bowl_model(n_params, n_perturbations, noise_std=0.01, matrix="random")
    callback = SNRCallback(window=window, log_freq=log_freq)
    watcher = SNRHistoryWatcher(callback)
    model.learn(n_updates * steps, callback=[callback, watcher])
    matrix = model.env.get_attr("matrix", indices=[0])[0]
    # The reward is −wᵀAw: its gradient, computed here, not read from the env.
    grads = -2 * np.stack(watcher.weights) @ matrix
    updates = np.stack(watcher.updates)
    assert [values["snr/window"] for values in callback.history] == [5, 10, 10, 10, 10, 10]
    for k, values in enumerate(callback.history):
        end = (k + 1) * log_freq
        start = max(0, end - window)
        reference = snr.update_snr(updates[start:end], grads[start:end])
        assert values["snr/measured"] == pytest.approx(float(reference), rel=1e-9)
        assert values["snr/measured_stderr"] == pytest.approx(reference.stderr, rel=1e-9)


def test_the_probe_path_logs_its_first_value_within_a_few_updates():
    # An MlpPolicy hides the bowl's gradient; with few parameters and a long planned run, "auto" probes.
    env = make_vec_env("sb3_wp/QuadraticBowl-v0", n_envs=9, seed=0, env_kwargs=dict(n_params=2))
    model = WeightPerturbation("MlpPolicy", env, policy_kwargs=dict(net_arch=[2]), seed=0)
    steps = 9
    callback = SNRCallback()
    watcher = SNRHistoryWatcher(callback)
    model.learn(1000 * steps, callback=[callback, watcher])
    assert callback.source == "probe"
    # A probe, then the update it scores, five times over: the first value after update 6.
    first = watcher.logged_values.index(1) + 1
    assert first <= 6, first
    training_steps = model.num_timesteps - callback.probe_steps
    assert callback.probe_steps <= 0.05 * max(training_steps, 1000 * steps)
