"""``-optimize`` for WP cannot end below ARS's point: ARS's update is the first trial, trials average seeds, their
budget is where ARS's own curve has left its start, and the space holds ARS's knob values."""

import argparse
import csv
import functools
import json
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import optuna
import pytest
import rl_zoo3.exp_manager

from sb3_wp.zoo import (
    CONFIG_DIR,
    ConfigError,
    ZooExperimentManager,
    config_entries,
    register,
    train,
    wp_hyperparams_from_ars,
)
from sb3_wp.zoo.sampler import TOP_FRACTIONS, ars_trial_params, sample_wp_params
from sb3_wp.zoo.tuning import COMPARE_RESULTS, ars_trial_budget, steps_to_leave_start, trial_seeds

LOCOMOTION = ["Swimmer-v5", "Hopper-v5", "HalfCheetah-v5", "Walker2d-v5", "Ant-v5"]
BOWL = "sb3_wp/QuadraticBowl-v0"
CHECKOUT = Path(__file__).resolve().parents[2]
ZOO_PAGE = CHECKOUT / "docs" / "ZOO.md"


def enqueued_trial(point):
    study = optuna.create_study()
    study.enqueue_trial(point)
    return study.ask()


@pytest.mark.parametrize("env_id", [*LOCOMOTION, BOWL])
def test_the_enqueued_first_trial_samples_the_ars_entrys_update(env_id):
    entry = config_entries(CONFIG_DIR / "ars.yml")[env_id]
    trial = enqueued_trial(ars_trial_params(entry))
    with warnings.catch_warnings():
        # Optuna only warns when an enqueued value lies outside the space: the point must be inside it.
        warnings.simplefilter("error")
        sampled = sample_wp_params(trial, n_actions=1, n_envs=1, additional_args={})
    assert sampled == wp_hyperparams_from_ars(entry)


def test_the_enqueued_point_is_ars_update_by_hand():
    # Walker2d-v5: α 0.03, ν 0.025, 40 directions, the best 30 kept, alive bonus offset -1.
    trial = enqueued_trial(ars_trial_params(config_entries(CONFIG_DIR / "ars.yml")["Walker2d-v5"]))
    sampled = sample_wp_params(trial, n_actions=1, n_envs=1, additional_args={})
    assert sampled["learning_rate"] == pytest.approx(2 * 0.03 / 0.025 * np.sqrt(59 / 60), rel=1e-12)
    assert sampled["noise_kwargs"] == {"sigma": 0.025}
    assert (sampled["n_perturbations"], sampled["n_top"], sampled["antithetic"]) == (40, 30, True)
    assert (sampled["fitness_shaping"], sampled["baseline"], sampled["noise"]) == ("std", "none", "gaussian")
    assert sampled["env_wrapper"] == [{"sb3_wp.zoo.RewardOffset": {"offset": -1.0}}]
    assert sampled["vec_env"] == "dummy"


@pytest.mark.parametrize("env_id", LOCOMOTION)
def test_the_space_holds_the_ars_knob_values(env_id):
    entry = config_entries(CONFIG_DIR / "ars.yml")[env_id]
    trial = enqueued_trial(ars_trial_params(entry))
    sample_wp_params(trial, n_actions=1, n_envs=1, additional_args={})
    space = trial.distributions
    kept = entry["n_top"] / entry["n_delta"]
    assert any(choice == pytest.approx(kept, rel=1e-12) for choice in space["top_fraction"].choices)
    assert min(space["top_fraction"].choices) == 1 / 16
    assert space["sigma"].low <= entry["delta_std"] <= space["sigma"].high
    step = 2 * entry["learning_rate"] / entry["delta_std"] * np.sqrt(1 - 1 / (2 * entry["n_top"]))
    assert space["learning_rate"].low <= step <= space["learning_rate"].high
    assert space["n_perturbations"].low <= entry["n_delta"] <= space["n_perturbations"].high
    assert entry["alive_bonus_offset"] in space["alive_bonus_offset"].choices


def test_kept_shares_reach_down_to_a_sixteenth():
    assert {1 / 16, 1 / 8, 1 / 4, 1 / 2, 1.0} <= set(TOP_FRACTIONS)


@pytest.mark.parametrize(
    ("change", "named"),
    [({"n_delta": 100, "n_top": 10}, "n_delta=100"), ({"n_top": 5}, "n_top=5"), ({"alive_bonus_offset": -5}, "-5")],
)
def test_an_ars_point_outside_the_space_is_refused_by_name(change, named):
    entry = {"learning_rate": 0.02, "delta_std": 0.03, "n_delta": 8, "n_top": 4, "alive_bonus_offset": 0, **change}
    with pytest.raises(ConfigError, match=named):
        ars_trial_params(entry)


def test_the_step_rule_on_a_synthetic_curve():
    steps = np.array([[0, 10, 20, 30], [0, 10, 20, 31]])
    returns = np.array([[0.0, 1.0, 5.0, 10.0], [2.0, 3.0, 3.0, 10.0]])
    # Mean curve 1, 2, 4, 10: it gains 9; half of it (4.5) first at the last evaluation, whose latest seed is at
    # 31; a quarter (2.25) at the third, at 20.
    assert steps_to_leave_start(steps, returns, gain_share=0.5) == 31
    assert steps_to_leave_start(steps, returns, gain_share=0.25) == 20
    assert steps_to_leave_start(steps, returns, gain_share=1 / 9) == 10
    assert steps_to_leave_start(steps, returns[:, ::-1]) is None


@pytest.mark.parametrize(
    ("steps", "returns", "gain_share", "named"),
    [
        ([[0, 1]], [[0.0, 1.0, 2.0]], 0.5, "steps and returns"),
        ([[0]], [[0.0]], 0.5, "n_evaluations >= 2"),
        ([[0, 1]], [[0.0, 1.0]], 0.0, "gain_share"),
        ([[0, 1]], [[0.0, 1.0]], 1.5, "gain_share"),
    ],
)
def test_the_step_rule_refuses_bad_curves_by_name(steps, returns, gain_share, named):
    with pytest.raises(ValueError, match=named):
        steps_to_leave_start(steps, returns, gain_share)


@pytest.mark.parametrize("env_id", ["Swimmer-v5", "Hopper-v5", "HalfCheetah-v5", "Walker2d-v5"])
def test_the_budget_is_where_the_committed_ars_mean_first_makes_half_its_gain(env_id):
    result = json.loads((CHECKOUT / COMPARE_RESULTS / f"compare_{env_id}.json").read_text())
    runs = [run for run in result["runs"] if run["variant"] == "ars"]
    assert len(runs) == 5
    n_points = len(runs[0]["returns"])
    mean = [sum(run["returns"][i] for run in runs) / len(runs) for i in range(n_points)]
    first = next(i for i in range(n_points) if mean[i] - mean[0] >= 0.5 * (mean[-1] - mean[0]))
    assert ars_trial_budget(env_id) == max(run["steps"][first] for run in runs)


def test_outside_a_source_checkout_there_is_no_budget_rule(monkeypatch):
    monkeypatch.setattr("sb3_wp.zoo.tuning.source_checkout", lambda: None)
    assert ars_trial_budget("Hopper-v5") is None


def test_zoo_page_states_the_budgets_the_rule_gives():
    text = ZOO_PAGE.read_text()
    for env_id in ["Swimmer-v5", "Hopper-v5", "HalfCheetah-v5", "Walker2d-v5"]:
        assert f"| {env_id} | {ars_trial_budget(env_id):,} |" in text
    assert ars_trial_budget("Ant-v5") is None or f"| Ant-v5 | {ars_trial_budget('Ant-v5'):,} |" in text


def test_trial_seeds_are_distinct_within_and_across_trials():
    seeds = [trial_seeds(7, number, 3) for number in range(4)]
    assert seeds[0] == [7, 8, 9] and seeds[1] == [10, 11, 12]
    assert len({seed for trial in seeds for seed in trial}) == 12


def manager(tmp_path, **kwargs):
    return ZooExperimentManager(argparse.Namespace(), "wp", BOWL, str(tmp_path), **kwargs)


@pytest.mark.parametrize("n_trial_seeds", [0, -1, 1.5, True])
def test_bad_seed_counts_are_refused_before_any_work(tmp_path, n_trial_seeds):
    with pytest.raises(ValueError, match="n_trial_seeds must be an integer >= 1"):
        manager(tmp_path / "logs", n_trial_seeds=n_trial_seeds)
    assert not (tmp_path / "logs").exists()


def test_parallel_wp_trials_are_refused(tmp_path):
    with pytest.raises(ValueError, match="n_jobs must be 1"):
        manager(tmp_path, optimize_hyperparameters=True, n_jobs=2)


@pytest.mark.parametrize("value", ["0", "two"])
def test_a_bad_n_trial_seeds_flag_is_one_line_and_trains_nothing(tmp_path, capsys, value):
    code = train(["--env", BOWL, "-f", str(tmp_path / "logs"), "-optimize", "--n-trial-seeds", value])
    assert code == 2
    assert f"--n-trial-seeds must be an integer >= 1, got '{value}'" in capsys.readouterr().err
    assert not (tmp_path / "logs").exists()


class FakeTrial:
    number = 3

    def __init__(self):
        self.user_attrs, self.reports = {}, []

    def set_user_attr(self, key, value):
        self.user_attrs[key] = value

    def report(self, value, step):
        self.reports.append((value, step))

    def should_prune(self):
        return True


def test_the_objective_averages_runs_of_distinct_seeds_and_prunes_on_the_first(tmp_path, monkeypatch):
    runs = []

    def inner_objective(self, trial):
        # What rl_zoo3's objective does with the seed and the trial: its envs take self.seed, its model is built
        # by ALGOS with seed=None, its evaluation callback reports to the trial and asks whether to prune.
        model_seed = rl_zoo3.exp_manager.ALGOS["wp"](seed=None)
        trial.report(1.0, 1)
        runs.append((self.seed, trial.should_prune(), model_seed))
        return 10.0 * self.seed

    monkeypatch.setattr(rl_zoo3.exp_manager.ExperimentManager, "objective", inner_objective)
    # wp's sampler in rl_zoo3's registry, whichever tests ran before in this process.
    register()
    monkeypatch.setitem(rl_zoo3.exp_manager.ALGOS, "wp", lambda **kwargs: kwargs["seed"])
    zoo = manager(tmp_path, n_trial_seeds=3, seed=5)
    trial = FakeTrial()
    value = zoo.objective(trial)
    seeds = [seed for seed, _, _ in runs]
    assert seeds == trial_seeds(5, 3, 3) and len(set(seeds)) == 3
    # The model gets the seed its envs get.
    assert [model_seed for _, _, model_seed in runs] == seeds
    assert value == pytest.approx(np.mean([10.0 * seed for seed in seeds]))
    assert trial.user_attrs == {"seeds": seeds, "seed_values": [10.0 * seed for seed in seeds]}
    # Only the first seed reports to the pruner and may be pruned.
    assert trial.reports == [(1.0, 1)]
    assert [pruned for _, pruned, _ in runs] == [True, False, False]
    assert zoo.seed == 5


def test_a_trial_pruned_on_its_first_seed_trains_no_other(tmp_path, monkeypatch):
    runs = []

    def inner_objective(self, trial):
        runs.append(self.seed)
        raise optuna.TrialPruned()

    monkeypatch.setattr(rl_zoo3.exp_manager.ExperimentManager, "objective", inner_objective)
    with pytest.raises(optuna.TrialPruned):
        manager(tmp_path).objective(FakeTrial())
    assert len(runs) == 1


def tune(tmp_path, *extra):
    folder = tmp_path / "logs"
    code = train(
        ["--env", BOWL, "-f", str(folder), "-optimize", "--n-trials", "2", "--n-evaluations", "1",
         "--eval-episodes", "1", "--seed", "0", "--no-optim-plots", "--verbose", "0", *extra]
    )  # fmt: skip
    assert code == 0
    (report,) = (folder / "wp").glob("report_*.csv")
    with open(report) as file:
        return report.name, list(csv.DictReader(file))


def test_a_tiny_study_starts_from_ars_and_trains_each_trial_on_two_seeds(tmp_path):
    name, trials = tune(tmp_path, "-n", "80")
    assert "2-trials-80-" in name
    point = ars_trial_params(config_entries(CONFIG_DIR / "ars.yml")[BOWL])
    first = trials[0]
    for key, value in point.items():
        column = first[f"params_{key}"]
        assert (float(column) == value) if isinstance(value, float) else (column == str(value)), key
    seeds = [json.loads(trial["user_attrs_seeds"]) for trial in trials]
    assert seeds == [[0, 1], [2, 3]]
    # Two pairs, four episodes an update: the entry's four sub-envs.
    assert first["user_attrs_n_envs"] == "4"
    for trial in trials:
        values = json.loads(trial["user_attrs_seed_values"])
        assert len(values) == 2 and values[0] != values[1]
        assert float(trial["value"]) == pytest.approx(np.mean(values))
    # Seeded runs: the same study again scores the same, bit for bit.
    _, again = tune(tmp_path / "again", "-n", "80")
    assert [trial["user_attrs_seed_values"] for trial in again] == [trial["user_attrs_seed_values"] for trial in trials]


def test_each_seed_of_a_trial_logs_into_its_own_folder(tmp_path):
    log = tmp_path / "trials"
    _, trials = tune(tmp_path, "-n", "80", "--optimization-log-path", str(log))
    for trial in trials:
        folder = log / f"trial_{trial['number']}"
        seeds = json.loads(trial["user_attrs_seeds"])
        assert sorted(path.name for path in folder.iterdir()) == sorted(f"seed_{seed}" for seed in seeds)
        # Each seed's own evaluations: the mean of their last returns is the trial's value.
        last = [np.load(folder / f"seed_{seed}" / "evaluations.npz")["results"][-1].mean() for seed in seeds]
        assert float(trial["value"]) == pytest.approx(np.mean(last))


def test_without_n_a_trial_trains_the_budget_of_the_ars_rule(tmp_path, monkeypatch, capsys):
    budgets = {BOWL: 40}
    monkeypatch.setattr("sb3_wp.zoo.manager.ars_trial_budget", functools.partial(dict.get, budgets))
    name, _ = tune(tmp_path, "--n-trial-seeds", "1")
    assert "2-trials-40-" in name
    assert "trials of 40 env steps" in capsys.readouterr().out


def test_a_sampled_reward_offset_wraps_the_trials_envs_not_the_model(tmp_path, monkeypatch):
    seen = []

    def inner_objective(self, trial):
        # rl_zoo3 samples first, gives the values to the model, and builds the envs from the manager's state.
        hyperparams = rl_zoo3.exp_manager.HYPERPARAMS_SAMPLER["wp"](trial, 1, 1, {})
        seen.append((set(hyperparams), self.env_wrapper, self.batch_vec_env))
        return 0.0

    monkeypatch.setattr(rl_zoo3.exp_manager.ExperimentManager, "objective", inner_objective)
    zoo = manager(tmp_path, n_trial_seeds=1)
    register()
    zoo.batch_vec_env = True
    trial = enqueued_trial(ars_trial_params(config_entries(CONFIG_DIR / "ars.yml")["Hopper-v5"]))
    zoo.objective(trial)
    ((keys, wrapper, batch),) = seen
    assert not keys & {"env_wrapper", "vec_env", "alive_bonus_offset"}
    # The offset's wrapper needs DummyVecEnv; the entry's batch env and no wrapper return after the trial.
    assert batch is False and wrapper is not None
    plain, shifted = gymnasium.make("Hopper-v5"), wrapper(gymnasium.make("Hopper-v5"))
    plain.reset(seed=0), shifted.reset(seed=0)
    action = np.full(plain.action_space.shape, 0.3, dtype=np.float32)
    assert shifted.step(action)[1] == plain.step(action)[1] - 1
    assert (zoo.env_wrapper, zoo.batch_vec_env) == (None, True)


@pytest.mark.parametrize(
    ("env_id", "sub_envs"),
    # Swimmer's ARS point is one pair: 2 episodes an update; Hopper's 8 pairs run 16, more than the entry's 8 sub-envs.
    [("Swimmer-v5", 2), ("Hopper-v5", 8)],
)
def test_a_trial_runs_no_sub_env_without_a_candidate(tmp_path, monkeypatch, env_id, sub_envs):
    seen = []

    def inner_objective(self, trial):
        rl_zoo3.exp_manager.HYPERPARAMS_SAMPLER["wp"](trial, 1, 1, {})
        # rl_zoo3 read the entry's n_envs before sampling and builds the training env with it.
        seen.append((self.n_envs, self.create_envs(8, no_log=True).num_envs))
        return 0.0

    monkeypatch.setattr(rl_zoo3.exp_manager.ExperimentManager, "objective", inner_objective)
    register()
    zoo = manager(tmp_path, n_trial_seeds=1)
    zoo.n_envs = 8
    trial = enqueued_trial(ars_trial_params(config_entries(CONFIG_DIR / "ars.yml")[env_id]))
    zoo.objective(trial)
    assert seen == [(sub_envs, sub_envs)]
    assert zoo.n_envs == 8
    assert trial.user_attrs["n_envs"] == sub_envs


def test_train_help_names_the_seed_option(capsys):
    assert train(["--help"]) == 0
    assert "--n-trial-seeds N" in capsys.readouterr().out
