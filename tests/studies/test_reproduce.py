import json
import subprocess
import sys

import numpy as np
import pytest
import torch as th
from hypothesis import given, settings
from hypothesis import strategies as st
from stable_baselines3.common.env_util import make_vec_env

from experiments import reproduce as reproduce_module
from experiments.bowl import BowlBatch, run_wp
from experiments.fig1 import FIG1A
from experiments.fig4 import fig4_run, local_quadratic, predicted_shell_gain
from experiments.figures import RunOptions, chunks
from experiments.plate import PLATE_CONFIG
from experiments.reproduce import FIGURES, RESUMABLE_FIGURES, main, reproduce
from sb3_wp import WeightPerturbation
from sb3_wp.algorithm import PAPER_UPDATE
from sb3_wp.cli import main as cli_main
from sb3_wp.distributions import make_distribution

#: Paper claims that our quick runs do not reproduce; docs/RESULTS.md ("Paper figures") gives the numbers
#: and the reason: gradient descent on the same 150 random matrices is itself not monotone in N.
KNOWN_FAILING = {"WP, random A: cost reduction after 100 updates decreasing in N"}


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("noise, n_perturbations", [("gaussian", 1), ("shell", 3)])
def test_batched_bowl_runs_follow_the_algorithm(seed, noise, n_perturbations):
    n_params, n_updates = 3, 20
    noise_kwargs = dict(sigma=FIG1A["sigma"])
    env = make_vec_env("sb3_wp/QuadraticBowl-v0", n_envs=1, seed=seed, env_kwargs=dict(n_params=n_params))
    model = WeightPerturbation(
        "LinearPolicy",
        env,
        learning_rate=FIG1A["learning_rate"],
        noise=noise,
        noise_kwargs=noise_kwargs,
        n_perturbations=n_perturbations,
        seed=seed,
        **PAPER_UPDATE,
    )
    model.policy.load_from_vector(np.ones(n_params))
    model.learn(n_updates * (n_perturbations + 1))
    assert model._n_updates == n_updates

    distribution = make_distribution(noise, noise_kwargs)
    distribution.setup(n_params)
    bowl = BowlBatch.from_env_matrices(n_params, "identity", [0])
    _, updates, _ = run_wp(
        bowl,
        th.ones(n_params),
        distribution,
        FIG1A["learning_rate"],
        n_updates,
        th.Generator().manual_seed(seed),
        n_perturbations=n_perturbations,
    )
    batched_weights = (th.ones(n_params, dtype=th.float64) + updates[0].sum(dim=0)).numpy()
    np.testing.assert_allclose(model.policy.parameters_to_vector(), batched_weights, rtol=1e-4)
    assert not np.allclose(batched_weights, 1.0)


def _shell_beats_gaussian_under_noise(summary):
    # Fig. 3's point: with measurement noise the best shell radius reaches a higher SNR than the best Gaussian.
    noisy = {v: best for v, best in summary["best_snr"].items() if float(v) > 0}
    assert noisy and all(best["shell"] > 1.05 * best["gaussian"] for best in noisy.values()), noisy
    # ... and the Monte Carlo peak sits where the exact shell formula puts it.
    assert all(best["shell_radius"] == best["exact_shell_radius"] for best in summary["best_snr"].values())


def _shell_map_has_a_winning_region(summary):
    assert all(best["max_ratio"] > 1.05 and best["fraction_above_1"] > 0.5 for best in summary["best"].values())


def _reshaped_cells_differ_from_the_gaussian(summary):
    # Nine updates include one reshaped one: every reshaped cell has left the Gaussian's path.
    for task in summary.values():
        means = {cell: stats["mean"] for cell, stats in task["cells"].items()}
        assert all(mean != means["gaussian"] for cell, mean in means.items() if cell != "gaussian"), means


#: The headline comparison of each figure that a quick run resolves, checked on its JSON summary.
HEADLINES = {
    "fig1b": lambda summary: summary["spearman_rho"] > 0.9,
    "fig3": _shell_beats_gaussian_under_noise,
    "shell-map": _shell_map_has_a_winning_region,
    "reshape-grid": _reshaped_cells_differ_from_the_gaussian,
    "reshape-duel": lambda summary: _reshaped_cells_differ_from_the_gaussian(
        {t: s["grid"] for t, s in summary.items()}
    ),
}


#: The grids' quick runs (2 seeds of 8 cells on 2 tasks) share the machine's two cores, as a user would run them,
#: and one run cache (``--resume`` into one folder): the grid's runs are made once, by whichever of the two
#: studies runs first, and read back by the other.
QUICK_OPTIONS = {"reshape-grid": ["--workers", "2", "--resume"], "reshape-duel": ["--workers", "2", "--resume"]}


@pytest.fixture(scope="module")
def reshape_out(tmp_path_factory):
    """:return: the output folder that the reshaping studies share with their run cache"""
    return tmp_path_factory.mktemp("reshape")


@pytest.mark.parametrize("name", sorted(FIGURES))
def test_quick_figure_writes_outputs_and_passes_its_checks(name, tmp_path, monkeypatch, reshape_out):
    out = reshape_out if name in RESUMABLE_FIGURES else tmp_path
    results = []

    def recorded(*args):
        results.append(reproduce(*args))
        return results[-1]

    monkeypatch.setattr(reproduce_module, "reproduce", recorded)
    code = main([name, "--quick", "--out", str(out), *QUICK_OPTIONS.get(name, [])])
    (result,) = results
    for suffix in ("png", "csv", "json"):
        assert (out / f"{name}.{suffix}").stat().st_size > 0
    report = json.loads((out / f"{name}.json").read_text())
    assert report["options"]["quick"] is True
    assert report["wall_time_s"] > 0
    assert len(report["checks"]) == len(result.checks) >= 2
    # Claims a quick run is too small to resolve are reported, not required (Check.required).
    failing = [str(c) for c in result.checks if c.required and not c.passed and c.claim not in KNOWN_FAILING]
    assert not failing
    assert result.passed == all(c.passed for c in result.checks if c.required)
    assert [check["passed"] for check in report["checks"]] == [check.passed for check in result.checks]
    if result.passed:
        assert code == 0
    if name in HEADLINES:
        assert HEADLINES[name](report["summary"]) is not False


def test_same_seed_same_numbers_whatever_the_workers(tmp_path):
    main(["fig1b", "--quick", "--seeds", "2000", "--out", str(tmp_path / "one")])
    main(["fig1b", "--quick", "--seeds", "2000", "--workers", "2", "--out", str(tmp_path / "two")])
    assert (tmp_path / "one" / "fig1b.csv").read_text() == (tmp_path / "two" / "fig1b.csv").read_text()


@pytest.mark.parametrize(
    "argv, message",
    [
        (["fig9"], "invalid choice: 'fig9'"),
        (["fig3", "--seeds", "0"], "expected an integer >= 2, got '0'"),
        (["fig3", "--seeds", "many"], "expected an integer >= 2, got 'many'"),
        (["fig3", "--workers", "0"], "expected an integer >= 1, got '0'"),
        (["fig4", "--noise-std", "-0.1"], "expected a finite number >= 0, got -0.1"),
        (["fig4", "--noise-std", "loud"], "expected a finite number >= 0, got 'loud'"),
        (["fig3", "--noise-std", "0.2"], "--noise-std applies to fig4 only, not 'fig3'"),
        (["fig2", "--resume"], "--resume applies to reshape-grid, reshape-duel only, not 'fig2'"),
        (["fig4", "--updates", "0"], "expected an integer >= 1, got '0'"),
        (["fig3", "--updates", "2"], "--updates applies to fig2, fig4, reshape-grid, reshape-duel only, not 'fig3'"),
    ],
)
def test_bad_arguments_give_a_one_line_error(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli_main(["reproduce", *argv])
    assert exit_info.value.code == 2
    error = capsys.readouterr().err
    assert message in error
    assert error.count("\n") == 1


def test_chunks_cover_the_range():
    assert chunks(7, 3) == [(0, 3), (3, 6), (6, 7)]
    assert RunOptions(quick=True).count(full=10, quick=2) == 2
    assert RunOptions(seeds=5).count(full=10, quick=2) == 5
    assert RunOptions(quick=True).update_count(full=None, quick=9) == 9
    assert RunOptions().update_count(full=None, quick=9) is None
    assert RunOptions(quick=True, updates=3).update_count(full=20, quick=5) == 3


def run_cli(*argv: str) -> subprocess.CompletedProcess:
    script = "import sys; from sb3_wp.cli import main; raise SystemExit(main(sys.argv[1:]))"
    return subprocess.run([sys.executable, "-c", script, *argv], capture_output=True, text=True)


@pytest.mark.slow
def test_a_produced_figure_exits_zero_and_reports_claims_that_do_not_hold_and_strict_exits_one(tmp_path):
    # fig1a's quick run has a paper claim that does not hold on random matrices (KNOWN_FAILING).
    produced = run_cli("reproduce", "fig1a", "--quick", "--out", str(tmp_path / "plain"))
    assert produced.returncode == 0, produced.stderr
    lines = produced.stdout.splitlines()
    assert any(line.strip().startswith("[holds]") for line in lines)
    (claim,) = KNOWN_FAILING
    assert any(line.strip().startswith(f"[does not hold] {claim}:") for line in lines)
    assert (tmp_path / "plain" / "fig1a.png").stat().st_size > 0
    strict = run_cli("reproduce", "fig1a", "--quick", "--strict", "--out", str(tmp_path / "strict"))
    assert strict.returncode == 1
    assert "--strict: checks do not hold for: fig1a" in strict.stderr
    # The figure is still written under --strict: only the exit code differs.
    assert (tmp_path / "strict" / "fig1a.csv").read_text() == (tmp_path / "plain" / "fig1a.csv").read_text()


def test_an_error_while_making_a_figure_exits_non_zero(tmp_path):
    not_a_folder = tmp_path / "file"
    not_a_folder.write_text("")
    failed = run_cli("reproduce", "fig1b", "--quick", "--seeds", "2", "--out", str(not_a_folder))
    assert failed.returncode != 0
    assert "Error" in failed.stderr


def test_updates_sets_the_updates_of_every_run(monkeypatch, tmp_path):
    calls = []

    def curve(seed, n_updates, **kwargs):
        calls.append(n_updates)
        return np.ones(n_updates + 1)

    monkeypatch.setattr("experiments.fig4.learning_curve", curve)
    assert main(["fig4", "--quick", "--updates", "3", "--out", str(tmp_path)]) == 0
    assert calls == [3] * 4  # 2 seeds of each distribution
    assert json.loads((tmp_path / "fig4.json").read_text())["options"]["updates"] == 3


def test_fig4_noise_std_reaches_the_plate(monkeypatch, tmp_path):
    # The noise level is the env's: equal at equal noise, different at another, and the run records it.
    same = [fig4_run(0, "gaussian", 1, noise_std=0.0) for _ in range(2)]
    np.testing.assert_array_equal(*same)
    assert not np.allclose(fig4_run(0, "gaussian", 1, noise_std=0.5), same[0])
    calls = []
    monkeypatch.setattr("experiments.fig4.learning_curve", lambda *args, **kwargs: calls.append(kwargs) or np.ones(6))
    assert main(["fig4", "--quick", "--noise-std", "0.2", "--out", str(tmp_path)]) == 0
    assert calls and all(call["env_kwargs"] == {"noise_std": 0.2} for call in calls)
    assert json.loads((tmp_path / "fig4.json").read_text())["summary"]["protocol"]["noise_std"] == 0.2


@settings(max_examples=30, deadline=None)
@given(
    n_params=st.integers(1, 6),
    seed=st.integers(0, 2**31 - 1),
    step=st.floats(1e-3, 1.0),
)
def test_local_quadratic_is_exact_on_a_quadratic(n_params, seed, step):
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((n_params, n_params))
    hessian, gradient, point = a + a.T, rng.standard_normal(n_params), rng.standard_normal(n_params)

    def quadratic(points):
        return 0.5 * np.einsum("ki,ij,kj->k", points, hessian, points) + points @ gradient + 3.0

    value, grad, hess = local_quadratic(quadratic, point, step)
    assert value == pytest.approx(quadratic(point[None])[0])
    np.testing.assert_allclose(grad, hessian @ point + gradient, atol=1e-8 * (1 + np.abs(hessian).sum()) / step)
    np.testing.assert_allclose(hess, hessian, atol=1e-7 * (1 + np.abs(point).max()) ** 2 / step**2)


def test_fig4_predicts_the_shell_gain_from_the_plates_local_quadratic():
    quiet, noisy = predicted_shell_gain(0.0, n_samples=20_000), predicted_shell_gain(0.5, n_samples=20_000)
    # The same local model whatever the noise; the noise only enters the Monte Carlo.
    assert quiet["hessian_eigenvalues"] == noisy["hessian_eigenvalues"] and quiet["noise_ratio"] == 0
    # phi = (noise_std R)^2 / (sigma |grad|)^2, R = 1.92 at the smoothed square wave (the env's docstring).
    sigma = PLATE_CONFIG["noise_kwargs"]["sigma"]
    assert noisy["noise_ratio"] == pytest.approx((0.5 * 1.92 / (sigma * noisy["gradient_norm"])) ** 2, rel=0.01)
    # Noise lowers both SNRs.
    for name in ("gaussian", "shell"):
        assert noisy["snr"][name]["value"] < quiet["snr"][name]["value"] - 5 * quiet["snr"][name]["stderr"]
    assert quiet["ratio"] == pytest.approx(quiet["snr"]["shell"]["value"] / quiet["snr"]["gaussian"]["value"])


def test_bad_arguments_of_the_shell_prediction_are_refused_before_any_work():
    with pytest.raises(ValueError, match="step must be a positive number, got 0"):
        local_quadratic(lambda points: points.sum(axis=1), np.zeros(2), 0.0)
    with pytest.raises(ValueError, match=r"noise_std must be a number >= 0, got -0\.1"):
        predicted_shell_gain(-0.1)
