"""The reshaping grid on the tasks: each cell changes only the distribution, runs resume from their cache."""

import json

import numpy as np
import pytest

from experiments import reshape_grid
from experiments.fig2 import EPISODE_STEPS
from experiments.figures import run_tasks
from experiments.plate import PLATE_CONFIG, learning_curve
from experiments.reproduce import main
from experiments.reshape_grid import CELLS, cartpole_run, plate_run
from experiments.swingup import SWINGUP_CONFIG, LearningCurveCallback, make_model

N_UPDATES = 10  # past the eighth, the first reshaped update


@pytest.mark.parametrize("cell", ["gaussian", "whitened-tempered"])
def test_a_plate_cell_is_the_plate_config_with_that_distribution(cell):
    # Reference: the plate's own learning curve with the distribution spelled out by hand.
    noise_kwargs = {"sigma": PLATE_CONFIG["noise_kwargs"]["sigma"]}
    if cell == "whitened-tempered":
        noise_kwargs.update(estimator="whitened", tempering=0.25)
    expected = learning_curve(3, N_UPDATES, noise=CELLS[cell].noise, noise_kwargs=noise_kwargs)
    run = plate_run(cell, 3, N_UPDATES)
    np.testing.assert_array_equal(run["curve"], expected)
    assert np.isfinite(run["score"]) and run["score"] > 0


def test_a_cartpole_cell_is_the_swingup_config_with_that_distribution():
    config = {
        **SWINGUP_CONFIG,
        "n_threads": 1,
        "noise": "reshaped",
        "noise_kwargs": {"sigma": SWINGUP_CONFIG["noise_kwargs"]["sigma"], "tempering": 0.25},
    }
    model = make_model(5, config)
    steps_per_update = (model.n_candidates + 1) * EPISODE_STEPS
    recorder = LearningCurveCallback(eval_freq=steps_per_update)
    model.learn(N_UPDATES * steps_per_update, callback=recorder)
    assert model.distribution.tempering == 0.25 and model._n_updates == N_UPDATES

    run = cartpole_run("reshaped-tempered", 5, N_UPDATES)
    np.testing.assert_array_equal(run["curve"], -np.asarray(recorder.returns))
    assert len(run["curve"]) == N_UPDATES + 1
    assert run["score"] == run["curve"][-1]
    # The cells differ once reshaping has started.
    assert cartpole_run("reshaped", 5, N_UPDATES)["curve"][-1] != run["score"]


def _count_calls(calls, result):
    def function(**task):
        calls.append(task)
        return result(**task)

    return function


def test_run_tasks_cache_reads_finished_tasks_back_instead_of_running_them(tmp_path):
    calls = []
    square = _count_calls(calls, lambda seed, scale: dict(value=scale * seed**2, seeds=(seed,)))
    tasks = [dict(seed=seed, scale=0.5) for seed in range(3)]
    first = run_tasks(square, tasks, workers=1, desc="test", cache=tmp_path)
    # Results come back as JSON data (the tuple as a list), the same whether run or read.
    assert first == [dict(value=0.5 * seed**2, seeds=[seed]) for seed in range(3)]
    assert run_tasks(square, tasks[::-1], workers=1, desc="test", cache=tmp_path) == first[::-1]
    assert len(calls) == 3
    # Other arguments are other tasks; without a cache every task runs.
    run_tasks(square, [dict(seed=1, scale=2.0)], workers=1, desc="test", cache=tmp_path)
    run_tasks(square, tasks[:1], workers=1, desc="test")
    assert calls[3:] == [dict(seed=1, scale=2.0), dict(seed=0, scale=0.5)]
    assert len(list(tmp_path.glob("*.json"))) == 4 and not list(tmp_path.glob("*.partial"))


def test_a_task_that_fails_leaves_nothing_in_the_cache(tmp_path):
    def broken(seed):
        raise FloatingPointError(f"diverged at seed {seed}")

    with pytest.raises(FloatingPointError):
        run_tasks(broken, [dict(seed=0)], workers=1, desc="test", cache=tmp_path)
    assert not list(tmp_path.iterdir())


def test_the_duel_picks_the_best_reshaped_cell_gives_it_fresh_seeds_and_reads_the_grid_back(tmp_path, monkeypatch):
    # Scores made up per cell: the study must find the best reshaped one on each task, whichever way
    # the task's score points, and the CI must be that of the head-to-head's scores.
    quality = {"gaussian": 0.0, "reshaped": 1.0, "reshaped-tempered": 3.0, "whitened": 2.0, "whitened-tempered": -1.0}
    quality.update({cell: -2.0 for cell in reshape_grid.CELLS if cell not in quality})
    seen = []

    def fake(sign):
        def run(cell, seed, n_updates=None):
            seen.append((sign, cell, seed))
            score = sign * (quality[cell] + 0.01 * seed)
            return dict(curve=[0.0, score], score=score, balanced=False, touched_stop=False)

        return run

    monkeypatch.setitem(reshape_grid.RUNS, "plate", fake(1.0))
    monkeypatch.setitem(reshape_grid.RUNS, "cartpole", fake(-1.0))
    out = str(tmp_path)
    assert main(["reshape-grid", "--seeds", "3", "--resume", "--out", out]) == 0
    grid = json.loads((tmp_path / "reshape-grid.json").read_text())["summary"]
    n_grid_runs = 2 * len(reshape_grid.CELLS) * 3
    assert len(seen) == n_grid_runs
    assert main(["reshape-duel", "--seeds", "3", "--resume", "--out", out]) == 0
    summary = json.loads((tmp_path / "reshape-duel.json").read_text())["summary"]
    # The duel ran only the winner's fresh seeds: the grid, the Gaussian's seeds 0-2 included, was read back.
    assert sorted(seen[n_grid_runs:]) == sorted(
        (sign, "reshaped-tempered", seed) for sign in (1.0, -1.0) for seed in (3, 4, 5)
    )
    for task, sign in (("plate", 1.0), ("cartpole", -1.0)):
        assert grid[task]["winner"] == summary[task]["head_to_head"]["winner"] == "reshaped-tempered"
        assert summary[task]["grid"] == grid[task]
        head = summary[task]["head_to_head"]
        assert head["seeds"] == {"gaussian": [0, 2], "reshaped-tempered": [3, 5]}
        # reshaped-tempered on seeds 3..5 against the Gaussian on 0..2: 3 + 0.04 - 0.01 better.
        assert head["reshaped_minus_gaussian"]["estimate"] == pytest.approx(3.03)
        assert grid[task]["cells"]["whitened"]["mean"] == pytest.approx(sign * 2.01)
        # The grid's check: the paper's setting against the Gaussian, better by 1 on the same seeds.
        assert grid[task]["paper_reshaped_minus_gaussian"]["estimate"] == pytest.approx(1.0)
    assert (tmp_path / "reshape-runs").is_dir()
    # Without --resume nothing is kept or read back.
    count = len(seen)
    assert main(["reshape-grid", "--seeds", "3", "--out", str(tmp_path / "fresh")]) == 0
    assert len(seen) == count + n_grid_runs and not (tmp_path / "fresh" / "reshape-runs").exists()


@pytest.mark.parametrize("run", [cartpole_run, plate_run])
def test_an_unknown_cell_is_refused_before_any_work(run):
    with pytest.raises(ValueError, match=r"cell must be one of \['gaussian', 'reshaped'"):
        run("anisotropic", 0, 1)


def test_the_plate_grid_and_compare_train_the_same_weights_and_score_different_episodes(tmp_path):
    # The grid's Gaussian cell and compare's wp-gaussian state the same config and seeds: their final weights
    # agree bit for bit; their scores differ because each scores them on other episodes (other initial spins).
    from experiments import compare, plate
    from sb3_wp import WeightPerturbation

    model = plate.make_model(2, reshape_grid._with_cell(PLATE_CONFIG, "gaussian"))
    plate.learn_with_curve(model, 3)
    # Three updates of the candidates and the value rollout (learn_with_curve's final trial is not training).
    steps = 3 * (model.n_candidates + 1) * model.n_eval_episodes * model.env.get_attr("episode_steps")[0]
    run = compare.train_and_evaluate(plate.ENV_ID, "wp-gaussian", 2, steps, steps, 2, str(tmp_path))
    (saved,) = tmp_path.glob("**/*.zip")
    compared = WeightPerturbation.load(saved)
    assert compared.num_timesteps == steps == model.num_timesteps - model.env.get_attr("episode_steps")[0]
    np.testing.assert_array_equal(compared.policy.flat_parameters().numpy(), model.policy.flat_parameters().numpy())
    assert run["returns"][-1] != plate_run("gaussian", 2, 3)["score"]
