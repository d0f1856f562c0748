"""`sb3-wp compare`: WP variants, PPO and ARS trained from the zoo configs and scored the same way."""

import json
import math
import shutil

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import unwrap_vec_normalize

from experiments.compare import (
    DEFAULT_VARIANTS,
    LearningCurveRecorder,
    Metric,
    band,
    main,
    markdown_table,
    metric_for,
    steps_to_threshold,
    summarize,
)
from experiments.swingup import ENV_KEYS, SWINGUP_CONFIG
from sb3_wp import WeightPerturbation
from sb3_wp.zoo import UPDATE_ARGUMENTS

BOWL = "sb3_wp/QuadraticBowl-v0"
BUDGET = 200


@pytest.fixture(scope="module")
def bowl_comparison(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare")
    code = main(
        ["--env", BOWL, "--seeds", "2", "--budget", str(BUDGET), "--workers", "2", "--n-evals", "2",
         "--eval-episodes", "1", "--threshold", "0.5", "--out", str(out)]
    )  # fmt: skip
    assert code == 0
    return out, json.loads((out / "compare_sb3_wp-QuadraticBowl-v0.json").read_text())


def test_compare_writes_curves_table_and_numbers(bowl_comparison):
    out, report = bowl_comparison
    assert (out / "compare_sb3_wp-QuadraticBowl-v0.png").stat().st_size > 0
    table = (out / "compare_sb3_wp-QuadraticBowl-v0.md").read_text()
    assert "env steps to cost J(w) ≤ 0.5" in table
    for variant in DEFAULT_VARIANTS:
        (row,) = [line for line in table.splitlines() if line.startswith(f"| {variant} |")]
        assert "±" in row
    assert sorted((run["variant"], run["seed"]) for run in report["runs"]) == sorted(
        (variant, seed) for variant in DEFAULT_VARIANTS for seed in (0, 1)
    )
    for run in report["runs"]:
        assert run["steps"][0] == 0
        assert run["steps"][-1] >= BUDGET
        assert np.all(np.diff(run["steps"]) > 0)
        assert np.all(np.diff(run["seconds"]) >= 0)


def test_final_score_is_the_saved_models_cost(bowl_comparison):
    out, report = bowl_comparison
    for run in report["runs"]:
        if not run["variant"].startswith("wp-"):
            continue
        (model_path,) = (out / "runs" / run["variant"] / f"seed_{run['seed']}").glob("wp/*/sb3_wp-QuadraticBowl-v0.zip")
        model = WeightPerturbation.load(model_path)
        env = make_vec_env(BOWL, n_envs=1, env_kwargs=dict(n_params=model.policy.n_params))
        bowl = env.envs[0].unwrapped
        # The bowl is noise-free and the policy's parameter vector is w: the last evaluation's cost is J(w).
        assert -run["returns"][-1] == pytest.approx(bowl.cost(model.policy.parameters_to_vector()), rel=1e-5, abs=1e-6)


def test_wp_trains_the_entry_as_it_stands(bowl_comparison, tmp_path):
    # The bowl's entry samples the Gaussian: as it stands it is the wp-gaussian run, bit for bit.
    argv = ["--env", BOWL, "--algos", "wp", "--seeds", "1", "--budget", str(BUDGET), "--n-evals", "2",
            "--eval-episodes", "1", "--threshold", "0.5", "--out", str(tmp_path)]  # fmt: skip
    assert main(argv) == 0
    (run,) = json.loads((tmp_path / "compare_sb3_wp-QuadraticBowl-v0.json").read_text())["runs"]
    _, report = bowl_comparison
    (gaussian,) = [run for run in report["runs"] if run["variant"] == "wp-gaussian" and run["seed"] == 0]
    assert run["variant"] == "wp" and run["returns"] == gaussian["returns"]


def deterministic_return(model: WeightPerturbation, env_id: str) -> float:
    """The deterministic policy's episode from the env's fixed start, summed as SB3's Monitor sums and rounds it."""
    env = gym.make(env_id)
    obs, _ = env.reset(seed=0)
    rewards, done = [], False
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, _ = env.step(action)
        rewards.append(float(reward))
        done = terminated or truncated
    return round(sum(rewards), 6)


class EvaluateAt(BaseCallback):
    """Scores the model with :func:`deterministic_return` at given env-step counts, at the start and at the end."""

    def __init__(self, env_id: str, steps: list[int]) -> None:
        super().__init__()
        self.env_id, self.wanted = env_id, set(steps)
        self.steps: list[int] = []
        self.returns: list[float] = []

    def _evaluate(self) -> None:
        self.steps.append(self.num_timesteps)
        self.returns.append(deterministic_return(self.model, self.env_id))

    def _on_training_start(self) -> None:
        self._evaluate()

    def _on_step(self) -> bool:
        if self.num_timesteps in self.wanted:
            self._evaluate()
        return True

    def _on_training_end(self) -> None:
        self._evaluate()


@pytest.mark.parametrize("env_id", ["sb3_wp/CartPoleSwingUp-v0", "sb3_wp/CartPoleSwingUp-v1"])
def test_wp_on_the_cartpoles_batch_env_is_a_plain_run_of_its_entry(env_id, tmp_path):
    # The entry trains on the batch env through rl_zoo3; the reference is WeightPerturbation on gymnasium's envs in a
    # DummyVecEnv, scored by its own episode loop. 10 100 steps: 3 updates of 17 × 200 steps on v0, the last one past
    # the budget, so that the final evaluation is of the trained weights.
    argv = ["--env", env_id, "--algos", "wp", "--seeds", "1", "--budget", "10100", "--n-evals", "3",
            "--eval-episodes", "1", "--out", str(tmp_path)]  # fmt: skip
    assert main(argv) == 0
    (run,) = json.loads((tmp_path / f"compare_{env_id.replace('/', '-')}.json").read_text())["runs"]
    config = {key: value for key, value in SWINGUP_CONFIG.items() if key not in ENV_KEYS}
    env = make_vec_env(env_id, n_envs=SWINGUP_CONFIG["n_envs"], seed=0)
    reference = EvaluateAt(env_id, run["steps"][1:-1])
    WeightPerturbation(env=env, seed=0, **config).learn(10_100, callback=reference)
    assert run["steps"] == reference.steps
    assert run["returns"] == reference.returns
    assert len(set(run["returns"])) > 2  # the weights moved between evaluations


def test_seeds_differ(bowl_comparison):
    _, report = bowl_comparison
    gaussian = [run["returns"] for run in report["runs"] if run["variant"] == "wp-gaussian"]
    assert gaussian[0] != gaussian[1]


def test_steps_to_threshold_for_costs_and_returns():
    steps = np.array([0, 100, 200, 300])
    cost = Metric("cost", sign=-1.0, threshold=1.0)
    assert steps_to_threshold(steps, np.array([5.0, 2.0, 1.0, 0.5]), cost) == 200
    assert math.isnan(steps_to_threshold(steps, np.array([5.0, 4.0, 3.0, 2.0]), cost))
    reward = Metric("return", threshold=10.0)
    assert steps_to_threshold(steps, np.array([0.0, 11.0, 9.0, 12.0]), reward) == 100


def test_band_interpolates_runs_sampled_at_different_steps():
    first = (np.array([0.0, 50.0, 100.0]), np.array([0.0, 50.0, 100.0]))
    second = (np.array([0.0, 30.0, 90.0, 120.0]), np.array([2.0, 32.0, 92.0, 122.0]))
    grid, mean, std = band([first, second], n_points=11)
    assert grid[-1] == 100.0
    np.testing.assert_allclose(mean, grid + 1.0)
    np.testing.assert_allclose(std, np.sqrt(2.0))


def test_table_reports_mean_std_and_seeds_reaching_the_threshold():
    runs = [
        {"variant": "wp-shell", "seed": seed, "steps": [0, 100], "seconds": [0.0, 2.0 + seed],
         "returns": [-9.0, final], "success_rates": [math.nan, math.nan]}
        for seed, final in enumerate([-1.0, -3.0])
    ]  # fmt: skip
    metric = Metric("cost", sign=-1.0, threshold=2.0)
    rows = summarize(runs, metric)
    assert rows[0]["final"] == [1.0, 3.0]
    table = markdown_table(rows, metric, budget=100, eval_every=100)
    (row,) = [line for line in table.splitlines() if line.startswith("| wp-shell |")]
    # cost 2 ± 1.41 (ddof = 1); one seed of two reached cost <= 2, at step 100; 2.5e3 ± 707 s per 100k steps
    assert "| 2 ± 1.41 |" in row
    assert "100 ± 0 (1/2 reached)" in row
    assert "2.5e+03 ± 707" in row


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--env", "NoSuchEnv-v0", "--budget", "10"], "unknown env id 'NoSuchEnv-v0'"),
        (["--env", "CartPole-v1"], "no --budget given and no 'CartPole-v1' entry"),
        (["--env", BOWL, "--algos", "sac"], "invalid choice: 'sac'"),
        (["--env", BOWL, "--seeds", "0"], "expected an integer >= 1"),
    ],
)
def test_bad_arguments_give_one_line_error(tmp_path, capsys, argv, message):
    try:
        code = main([*argv, "--out", str(tmp_path)])
    except SystemExit as exit_:
        code = exit_.code
    assert code == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(errors) == 1
    assert message in errors[0]


@pytest.mark.parametrize("push, touched", [(0.0, 0), (1.0, 3)])
def test_recorder_counts_the_evaluation_episodes_that_touched_a_stop(push, touched):
    # A constant push of +1 (the bias; the weights are 0) drives the cart into the stop within 2 s; 0 never moves it.
    env = make_vec_env("sb3_wp/CartPoleSwingUp-v0", n_envs=2, seed=0)
    model = WeightPerturbation("LinearPolicy", env, policy_kwargs=dict(bias=True), n_perturbations=1, seed=0)
    model.policy.set_flat_parameters(th.tensor([0.0, 0.0, 0.0, 0.0, push]))
    recorder = LearningCurveRecorder(make_vec_env("sb3_wp/CartPoleSwingUp-v0", n_envs=2), 10**9, n_eval_episodes=3)
    recorder.init_callback(model)
    recorder.on_training_start({}, {})
    assert recorder.stop_episodes == [touched]
    eval_env = make_vec_env("sb3_wp/CartPoleSwingUp-v0", n_envs=1)
    eval_env.reset()
    positions = [eval_env.step(np.array([[push]]))[0][0, 0] for _ in range(200)]
    assert (max(positions) >= 2.0) == (touched > 0)


@pytest.mark.parametrize("algo", ["wp", "ars", "ppo"])
def test_recorder_counts_training_episodes_from_the_monitors(algo):
    # Pendulum's episodes all last 200 steps, and each run ends on finished episodes: steps / 200 of them.
    from sb3_contrib import ARS
    from stable_baselines3 import PPO

    env = make_vec_env("Pendulum-v1", n_envs=2, seed=0)
    model = {
        "wp": lambda: WeightPerturbation("LinearPolicy", env, n_perturbations=2, seed=0),
        "ars": lambda: ARS("LinearPolicy", env, n_delta=1, seed=0),
        "ppo": lambda: PPO("MlpPolicy", env, n_steps=200, batch_size=100, n_epochs=1, seed=0),
    }[algo]()
    recorder = LearningCurveRecorder(make_vec_env("Pendulum-v1", n_envs=1), eval_every=400, n_eval_episodes=1)
    model.learn(1200, callback=recorder)
    assert recorder.steps[0] == recorder.episodes[0] == 0
    assert recorder.steps[-1] >= 1200
    assert recorder.episodes[-1] * 200 == recorder.steps[-1]
    assert recorder.episodes == sorted(recorder.episodes)


def test_table_reports_training_episodes_to_the_threshold():
    runs = [
        {"variant": "ars", "seed": seed, "steps": [0, 100, 200], "seconds": [0.0, 1.0, 2.0],
         "returns": returns, "success_rates": [math.nan] * 3, "episodes": [0, 4, 9]}
        for seed, returns in enumerate([[0.0, 5.0, 6.0], [0.0, 1.0, 5.0], [0.0, 1.0, 2.0]])
    ]  # fmt: skip
    metric = Metric("return", threshold=5.0)
    rows = summarize(runs, metric)
    assert rows[0]["episodes_to_threshold"][:2] == [4.0, 9.0]
    assert math.isnan(rows[0]["episodes_to_threshold"][2])
    header, _, row = markdown_table(rows, metric, budget=200, eval_every=100).splitlines()[:3]
    assert "training episodes to return ≥ 5" in header
    assert "| 150 ± 70.7 (2/3 reached) | 6.5 ± 3.54 (2/3 reached) |" in row
    # Runs from a training env without Monitors have no episode count, and the table no such column.
    uncounted = [{**run, "episodes": [None, None, None]} for run in runs]
    assert "training episodes" not in markdown_table(summarize(uncounted, metric), metric, budget=200, eval_every=100)


def test_table_counts_final_episodes_that_touched_a_stop_over_seeds():
    runs = [
        {"variant": "ppo", "seed": seed, "steps": [0, 100], "seconds": [0.0, 1.0], "returns": [-9.0, -1.0],
         "success_rates": [0.0, 1.0], "stop_episodes": [2, touched], "n_eval_episodes": 2}
        for seed, touched in enumerate([0, 1, 0])
    ]  # fmt: skip
    metric = Metric("cost", sign=-1.0)
    table = markdown_table(summarize(runs, metric), metric, budget=100, eval_every=100)
    header, _, row = table.splitlines()[:3]
    assert "episodes that touched a stop" in header
    assert "| 1/6 |" in row
    # Envs that do not report stop contact get no such column.
    plain = [{key: value for key, value in run.items() if key != "stop_episodes"} for run in runs]
    assert "touched a stop" not in markdown_table(summarize(plain, metric), metric, budget=100, eval_every=100)


def test_resume_reads_back_finished_runs_and_gives_the_same_curves(bowl_comparison, tmp_path, monkeypatch):
    from experiments import compare as compare_module

    argv = ["--env", BOWL, "--algos", "wp-gaussian", "ars", "--budget", str(BUDGET), "--n-evals", "2",
            "--eval-episodes", "1", "--threshold", "0.5", "--resume", "--out", str(tmp_path)]  # fmt: skip
    # A first comparison stopped after one seed, then the full one resumed in the same folder.
    assert main([*argv, "--seeds", "1"]) == 0
    trained = []

    class CountingRecorder(LearningCurveRecorder):
        def _on_training_start(self):
            trained.append(self.model.seed)
            super()._on_training_start()

    monkeypatch.setattr(compare_module, "LearningCurveRecorder", CountingRecorder)
    assert main([*argv, "--seeds", "2"]) == 0
    assert trained == [1, 1]  # seed 0 of both variants was read back
    resumed = json.loads((tmp_path / "compare_sb3_wp-QuadraticBowl-v0.json").read_text())["runs"]
    # The same curves as the uninterrupted comparison (made with 2 workers, without --resume).
    _, report = bowl_comparison
    uninterrupted = {(run["variant"], run["seed"]): run["returns"] for run in report["runs"]}
    assert {(run["variant"], run["seed"]): run["returns"] for run in resumed} == {
        key: uninterrupted[key] for key in [("wp-gaussian", 0), ("wp-gaussian", 1), ("ars", 0), ("ars", 1)]
    }


@pytest.fixture
def training_envs(monkeypatch):
    """The training envs of the runs `train_and_evaluate` makes, as its recorder sees them."""
    from experiments import compare as compare_module

    seen = []

    class EnvRecorder(LearningCurveRecorder):
        def _on_training_start(self):
            seen.append(self.training_env)
            super()._on_training_start()

    monkeypatch.setattr(compare_module, "LearningCurveRecorder", EnvRecorder)
    return seen


def test_wp_defaults_trains_weight_perturbations_defaults_on_the_entrys_batch_env(tmp_path, training_envs):
    from experiments import compare as compare_module
    from sb3_wp.envs import RolloutVecEnv, make_batch_vec_env

    run = compare_module.train_and_evaluate("Hopper-v5", "wp-defaults", 0, 300, 300, 1, str(tmp_path))
    assert run["steps"][-1] >= 300
    (saved,) = tmp_path.rglob("Hopper-v5.zip")
    model = WeightPerturbation.load(saved)
    # What WeightPerturbation("LinearPolicy", env) trains, on the 8 sub-envs of Hopper's entry, stepped as one batch.
    reference = WeightPerturbation("LinearPolicy", make_batch_vec_env("Hopper-v5", n_envs=8))
    # rl_zoo3 makes an entry's learning rate a constant schedule, the one WeightPerturbation makes of a float.
    assert model.lr_schedule(1.0) == reference.lr_schedule(1.0) == model.lr_schedule(0.0)
    for name in ["noise", "noise_kwargs", "n_perturbations", "baseline", "baseline_momentum",
                 "antithetic", "fitness_shaping", "n_top", "normalize_observations", "n_eval_episodes",
                 "policy_kwargs"]:  # fmt: skip
        assert getattr(model, name) == getattr(reference, name), name
    assert model.distribution.noise_scale == reference.distribution.noise_scale
    # Written out in the entry, so that a kept run is trained again when a default changes.
    assert set(UPDATE_ARGUMENTS) <= set(run["entry"])
    (training_env,) = training_envs
    assert training_env.num_envs == 8 and isinstance(training_env.unwrapped, RolloutVecEnv)


def test_ars_defaults_trains_sb3_contribs_defaults_on_one_env(tmp_path, training_envs):
    from sb3_contrib import ARS

    from experiments import compare as compare_module

    run = compare_module.train_and_evaluate("Hopper-v5", "ars-defaults", 0, 300, 300, 1, str(tmp_path))
    assert run["steps"][-1] >= 300
    (saved,) = tmp_path.rglob("Hopper-v5.zip")
    model = ARS.load(saved)
    reference = ARS("LinearPolicy", "Hopper-v5")
    for name in ["n_delta", "n_top", "zero_policy", "alive_bonus_offset", "n_eval_episodes", "learning_rate"]:
        assert getattr(model, name) == getattr(reference, name), name
    assert model.delta_std_schedule(1.0) == reference.delta_std_schedule(1.0)
    assert isinstance(model.policy, type(reference.policy))
    # Hopper's ARS entry normalises observations and runs the alive-bonus offset: the defaults do neither.
    (training_env,) = training_envs
    assert training_env.num_envs == 1 and unwrap_vec_normalize(training_env) is None
    assert not list(tmp_path.rglob("vecnormalize.pkl"))


def test_ant_is_scored_against_its_random_search_threshold():
    metric = metric_for("Ant-v5")
    assert (metric.name, metric.sign, metric.threshold) == ("return", 1.0, 3580.0)


def test_resume_trains_again_a_run_whose_entry_changed(tmp_path, monkeypatch):
    from experiments import compare as compare_module

    argv = ["--env", BOWL, "--algos", "wp-gaussian", "ars", "--seeds", "1", "--budget", str(BUDGET), "--n-evals",
            "2", "--eval-episodes", "1", "--resume"]  # fmt: skip
    assert main([*argv, "--out", str(tmp_path / "first")]) == 0
    trained = []

    class CountingRecorder(LearningCurveRecorder):
        def _on_training_start(self):
            trained.append(self.model.__class__.__name__)
            super()._on_training_start()

    monkeypatch.setattr(compare_module, "LearningCurveRecorder", CountingRecorder)
    # The kept results alone, in another folder: named by what they trained, not by where their logs went.
    shutil.copytree(tmp_path / "first" / "results", tmp_path / "copy" / "results")
    assert main([*argv, "--out", str(tmp_path / "copy")]) == 0
    assert trained == []
    # An edited zoo entry: the WP run is trained again, ARS's is read back.
    config_entries = compare_module.config_entries

    def edited(path):
        entries = config_entries(path)
        return {**entries, BOWL: {**entries[BOWL], "learning_rate": 0.5}} if path.name == "wp.yml" else entries

    monkeypatch.setattr(compare_module, "config_entries", edited)
    assert main([*argv, "--out", str(tmp_path / "copy")]) == 0
    assert trained == ["WeightPerturbation"]
    runs = json.loads((tmp_path / "copy" / "compare_sb3_wp-QuadraticBowl-v0.json").read_text())["runs"]
    assert [run["entry"]["learning_rate"] for run in runs if run["variant"] == "wp-gaussian"] == [0.5]
    # An edited variant, likewise.
    monkeypatch.setitem(compare_module.VARIANTS, "wp-gaussian", ("wp", {"noise": "gaussian", "n_perturbations": 3}))
    assert main([*argv, "--out", str(tmp_path / "copy")]) == 0
    assert trained == ["WeightPerturbation"] * 2
