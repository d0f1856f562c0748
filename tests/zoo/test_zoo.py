"""`sb3-wp train / enjoy / plot` on rl_zoo3 itself, from zoo configs written into a temp dir."""

import argparse
import csv
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import optuna
import pytest
import rl_zoo3
import yaml
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from sb3_wp import WeightPerturbation
from sb3_wp.algorithm import PAPER_UPDATE
from sb3_wp.distributions import DEFAULT_SIGMA, ShellPerturbation
from sb3_wp.zoo import (
    CONFIG_DIR,
    DEFAULT_ENTRY,
    UPDATE_ARGUMENTS,
    ConfigError,
    ZooExperimentManager,
    config_entries,
    convert_wp_params,
    enjoy,
    learning_curves,
    packaged_entry,
    plot,
    register,
    sample_wp_params,
    train,
    zoo_config,
)
from sb3_wp.zoo.configs import evaluate_string

PENDULUM_STEPS = 200  # Pendulum-v1's episode length, fixed by its TimeLimit
PENDULUM_CONFIG = {
    "n_envs": 1,
    "n_timesteps": 10_000,
    "policy": "LinearPolicy",
    "learning_rate": "lin_0.001",
    "noise": "shell",
    "noise_kwargs": "dict(sigma=0.05)",
    "n_perturbations": 2,
    # The unperturbed rollout and one candidate per perturbation, as the step counts below assume.
    **PAPER_UPDATE,
}


def write_config(folder: Path, entries: dict) -> Path:
    path = folder / "wp.yml"
    path.write_text(yaml.safe_dump(entries))
    return path


@pytest.fixture(scope="module")
def pendulum_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("zoo")
    config = write_config(folder, {"Pendulum-v1": PENDULUM_CONFIG})
    requested = 1_000
    code = train(
        ["--env", "Pendulum-v1", "-conf", str(config), "-f", str(folder / "logs"), "-tb", str(folder / "tb"),
         "-n", str(requested), "--seed", "3", "--eval-freq", "600", "--eval-episodes", "1", "--verbose", "0"]
    )  # fmt: skip
    assert code == 0
    return folder, requested


def test_train_saves_model_where_rl_zoo3_puts_it(pendulum_run):
    folder, requested = pendulum_run
    model_path = folder / "logs" / "wp" / "Pendulum-v1_1" / "Pendulum-v1.zip"
    assert model_path.is_file()
    model = WeightPerturbation.load(model_path)
    # Training stops at the first update boundary at or after the request; one update here is the
    # unperturbed rollout plus n_perturbations candidates, one episode each.
    steps_per_update = (PENDULUM_CONFIG["n_perturbations"] + 1) * PENDULUM_STEPS
    assert requested <= model.num_timesteps < requested + steps_per_update
    # The noise and its kwargs came from the YAML, the kwargs as a Python string.
    assert isinstance(model.distribution, ShellPerturbation)
    assert model.noise_kwargs == {"sigma": 0.05}
    # rl_zoo3 saved the config next to the model, for enjoy and for reproducing the run.
    assert (model_path.parent / "Pendulum-v1" / "config.yml").is_file()


def test_tensorboard_run_is_named_after_the_algorithm(pendulum_run):
    folder, _ = pendulum_run
    runs = sorted(path.name for path in (folder / "tb" / "Pendulum-v1").iterdir())
    assert runs == ["WeightPerturbation_1"]


def test_enjoy_runs_the_saved_model(pendulum_run, capsys):
    folder, _ = pendulum_run
    code = enjoy(["--env", "Pendulum-v1", "-f", str(folder / "logs"), "--no-render", "-n", str(2 * PENDULUM_STEPS)])
    assert code == 0
    out = capsys.readouterr().out
    assert "2 Episodes" in out
    assert "Mean reward" in out


def test_plot_writes_learning_curves(pendulum_run):
    folder, _ = pendulum_run
    for y_axis in ("train", "eval"):
        out = folder / f"curve_{y_axis}.png"
        code = plot(["--env", "Pendulum-v1", "-f", str(folder / "logs"), "-y", y_axis, "-w", "2", "-o", str(out)])
        assert code == 0
        assert out.stat().st_size > 0


def test_plot_with_fewer_episodes_than_the_window_says_how_many_and_suggests_w(pendulum_run, capsys):
    folder, _ = pendulum_run
    (monitor,) = (folder / "logs" / "wp" / "Pendulum-v1_1").glob("*.monitor.csv")
    n_episodes = len(monitor.read_text().splitlines()) - 2  # the JSON header and the column names
    assert 1 <= n_episodes < 10
    code = plot(["--env", "Pendulum-v1", "-f", str(folder / "logs"), "-y", "train", "-o", str(folder / "short.png")])
    assert code == 2
    assert capsys.readouterr().err == (
        f"sb3-wp plot: error: no train curves for Pendulum-v1 under {folder / 'logs'} (algorithms: all): fewer "
        f"training episodes than the window of 10 (-w): wp/Pendulum-v1_1 has {n_episodes}; use -w {n_episodes} or "
        "less\n"
    )
    assert not (folder / "short.png").exists()


def test_learning_curves_are_the_rolling_mean_of_the_monitor_file(pendulum_run):
    folder, _ = pendulum_run
    run = folder / "logs" / "wp" / "Pendulum-v1_1"
    (monitor,) = run.glob("*.monitor.csv")
    with monitor.open() as file:
        next(file)  # the JSON header line
        episodes = list(csv.DictReader(file))
    lengths = np.array([int(row["l"]) for row in episodes])
    rewards = np.array([float(row["r"]) for row in episodes])
    window = 3  # odd, so that a rolling median would differ from the mean
    assert len(episodes) > window
    # By hand: x is the env steps at each episode's end, y the mean of the last `window` episode returns.
    expected_x = np.cumsum(lengths)[window - 1 :]
    expected_y = np.array([rewards[end - window + 1 : end + 1].mean() for end in range(window - 1, len(rewards))])
    curves = learning_curves(folder / "logs", "Pendulum-v1", None, "train", "steps", window)
    assert set(curves) == {"wp/Pendulum-v1_1"}
    x, y = curves["wp/Pendulum-v1_1"]
    np.testing.assert_array_equal(x, expected_x)
    np.testing.assert_allclose(y, expected_y, rtol=1e-12)
    evaluations = np.load(run / "evaluations.npz")
    x, y = learning_curves(folder / "logs", "Pendulum-v1", ["wp"], "eval", "steps", window)["wp/Pendulum-v1_1"]
    np.testing.assert_array_equal(x, evaluations["timesteps"])
    np.testing.assert_allclose(y, [np.mean(results) for results in evaluations["results"]], rtol=1e-12)


def test_snr_callback_logs_snr_scalars(tmp_path):
    config = write_config(
        tmp_path,
        {
            "sb3_wp/QuadraticBowl-v0": {
                "n_envs": 2,
                "n_timesteps": 200,
                "policy": "LinearPolicy",
                "env_kwargs": {"n_params": 4},
                "learning_rate": 1.0,
                "noise": "gaussian",
                "noise_kwargs": "dict(sigma=0.1)",
                "n_perturbations": 4,
                "callback": [{"sb3_wp.callbacks.SNRCallback": {"window": 2}}],
            }
        },
    )
    code = train(
        ["--env", "sb3_wp/QuadraticBowl-v0", "-conf", str(config), "-f", str(tmp_path / "logs"),
         "-tb", str(tmp_path / "tb"), "--seed", "0", "--eval-freq", "-1", "--verbose", "0"]
    )  # fmt: skip
    assert code == 0
    accumulator = EventAccumulator(str(tmp_path / "tb" / "sb3_wp-QuadraticBowl-v0" / "WeightPerturbation_1"))
    accumulator.Reload()
    assert any(tag.startswith("snr/") for tag in accumulator.Tags()["scalars"])


def test_optimize_runs_trials_with_the_wp_sampler(tmp_path):
    config = write_config(tmp_path, {"Pendulum-v1": PENDULUM_CONFIG})
    code = train(
        ["--env", "Pendulum-v1", "-conf", str(config), "-f", str(tmp_path / "logs"), "-optimize",
         "--n-trials", "2", "-n", "1200", "--n-evaluations", "1", "--eval-episodes", "1", "--seed", "0",
         "--no-optim-plots", "--verbose", "0"]
    )  # fmt: skip
    assert code == 0
    (report,) = (tmp_path / "logs" / "wp").glob("report_Pendulum-v1_2-trials-1200-*.csv")
    with open(report) as file:
        trials = list(csv.DictReader(file))
    assert len(trials) == 2
    for trial in trials:
        assert trial["params_noise"] in ("gaussian", "shell", "reshaped")
        assert trial["params_fitness_shaping"] in ("none", "std", "centered_ranks")
        # The baseline is a parameter of the trials whose update it changes, and of those only.
        sampled_baseline = trial["params_antithetic"] == "False" and trial["params_fitness_shaping"] != "centered_ranks"
        assert trial["params_baseline"] in (("value", "moving_average", "none") if sampled_baseline else ("",))
        assert (trial["params_top_fraction"] != "") == (trial["params_antithetic"] == "True")
        assert float(trial["params_learning_rate"]) > 0
        assert float(trial["params_sigma"]) > 0
        assert 1 <= int(trial["params_n_perturbations"]) <= 64


@pytest.mark.parametrize(
    "sampled, expected",
    [
        # Antithetic pairs cancel the baseline: none is sampled, none is evaluated; a quarter of 8 pairs is 2.
        ({"antithetic": True, "top_fraction": 0.25, "fitness_shaping": "std", "n_perturbations": 8},
         {"antithetic": True, "n_top": 2, "baseline": "none", "n_perturbations": 8}),
        # Keeping every pair is n_top=None, overriding an n_top the entry may set.
        ({"antithetic": True, "top_fraction": 1.0, "fitness_shaping": "none", "n_perturbations": 4},
         {"antithetic": True, "n_top": None, "baseline": "none", "n_perturbations": 4}),
        # One pair is kept even when a quarter of them rounds to none.
        ({"antithetic": True, "top_fraction": 0.25, "fitness_shaping": "none", "n_perturbations": 2},
         {"n_top": 1, "n_perturbations": 2}),
        # Centred ranks ignore the baseline.
        ({"antithetic": False, "fitness_shaping": "centered_ranks", "n_perturbations": 1},
         {"antithetic": False, "n_top": None, "baseline": "none", "n_perturbations": 1}),
        ({"antithetic": False, "fitness_shaping": "none", "baseline": "value", "n_perturbations": 16},
         {"antithetic": False, "n_top": None, "baseline": "value", "n_perturbations": 16}),
    ],
)  # fmt: skip
def test_sampler_turns_the_update_knobs_into_valid_arguments(sampled, expected):
    trial = optuna.trial.FixedTrial(
        {"learning_rate": 0.1, "noise": "gaussian", "sigma": 0.05, "alive_bonus_offset": 0, **sampled}
    )
    kwargs = sample_wp_params(trial, n_actions=1, n_envs=1, additional_args={})
    assert kwargs == convert_wp_params(trial.params)
    assert {key: kwargs[key] for key in expected} == expected
    assert kwargs["noise_kwargs"] == {"sigma": 0.05}
    # Every combination builds a model: no trial is lost to an invalid one.
    model = WeightPerturbation("LinearPolicy", make_vec_env("Pendulum-v1", n_envs=1), **kwargs)
    built = (model.n_top, model.baseline, model.antithetic)
    assert built == (expected.get("n_top"), kwargs["baseline"], kwargs["antithetic"])


BAD_CONFIGS = [
    (["--algo", "nope"], {}, "unknown algorithm 'nope'"),
    (["--env", "NoSuchEnv-v0"], {}, "unknown env id 'NoSuchEnv-v0'"),
    ([], {"n_perturbation": 4}, "unknown config key(s) ['n_perturbation']"),
    ([], {"noise": "cauchy"}, "noise must be one of"),
    ([], {"noise_kwargs": "dict(sigma=-1.0)"}, "sigma must be a positive finite number, got -1.0"),
    ([], {"noise_kwargs": {"sigmaa": 0.1}}, "noise_kwargs ['sigmaa'] not accepted"),
    ([], {"noise_kwargs": "dict(sigma=)"}, "SyntaxError"),
    ([], {"policy": "NoSuchPolicy"}, "NoSuchPolicy"),
    (["-params", "baseline:'mean'"], {}, "baseline must be one of"),
    (["--env", "InvertedPendulum-v5"], {}, "Hyperparameters not found for wp-InvertedPendulum-v5"),
]


@pytest.mark.parametrize("extra_args, config_change, message", BAD_CONFIGS)
def test_bad_config_gives_one_line_error(tmp_path, capsys, extra_args, config_change, message):
    config = write_config(tmp_path, {"Pendulum-v1": {**PENDULUM_CONFIG, **config_change}})
    argv = ["--env", "Pendulum-v1", "-conf", str(config), "-f", str(tmp_path / "logs"), "--verbose", "0", *extra_args]
    code = train(argv)
    assert code != 0
    errors = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(errors) == 1
    assert errors[0].startswith("sb3-wp train: error: ")
    assert message in errors[0]


def test_console_script_bad_noise_exits_non_zero_without_traceback(tmp_path):
    config = write_config(tmp_path, {"Pendulum-v1": {**PENDULUM_CONFIG, "noise": "cauchy"}})
    result = subprocess.run(
        [Path(sys.executable).with_name("sb3-wp"), "train", "--env", "Pendulum-v1", "-conf", str(config),
         "-f", str(tmp_path / "logs"), "--verbose", "0"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert result.returncode != 0
    assert "Traceback" not in result.stderr
    assert "noise must be one of" in result.stderr.strip().splitlines()[-1]


def test_enjoy_without_a_model_gives_one_line_error(tmp_path, capsys):
    code = enjoy(["--env", "Pendulum-v1", "-f", str(tmp_path / "logs"), "--no-render"])
    assert code != 0
    errors = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(errors) == 1
    assert "not found" in errors[0]


def packaged_entries():
    """Every env's entry of the packaged configs (not the ``default`` entry, which belongs to no env)."""
    for path in sorted(CONFIG_DIR.glob("*.yml")):
        for env_id in yaml.safe_load(path.read_text()):
            if env_id != DEFAULT_ENTRY:
                yield pytest.param(path.stem, env_id, id=f"{path.stem}-{env_id}")


NO_ENTRY_ENV = "InvertedDoublePendulum-v5"


def test_train_on_an_env_without_an_entry_trains_the_defaults_and_says_so(tmp_path, capsys):
    assert NO_ENTRY_ENV not in config_entries(CONFIG_DIR / "wp.yml")
    code = train(["--env", NO_ENTRY_ENV, "-f", str(tmp_path), "-n", "1", "--seed", "0", "--verbose", "0"])
    assert code == 0
    expected = (
        f"no wp.yml entry for {NO_ENTRY_ENV}: training its 'default' entry, WeightPerturbation's defaults (policy "
        "LinearPolicy, n_timesteps 1e+06, learning_rate 0.8, noise gaussian, noise_kwargs {'sigma': 0.05}, "
        "n_perturbations 8, baseline none, antithetic True, fitness_shaping std, n_top None, "
        "normalize_observations auto, n_eval_episodes 1)"
    )
    assert capsys.readouterr().out.splitlines().count(expected) == 1
    # The model trained is the one WeightPerturbation builds with nothing but a policy and an env.
    trained = WeightPerturbation.load(tmp_path / "wp" / f"{NO_ENTRY_ENV}_1" / f"{NO_ENTRY_ENV}.zip")
    reference = WeightPerturbation("LinearPolicy", NO_ENTRY_ENV)
    for name in UPDATE_ARGUMENTS:
        assert getattr(trained, name) == getattr(reference, name), name
    assert type(trained.policy) is type(reference.policy) and trained.n_envs == 1
    assert trained.distribution.noise_scale == reference.distribution.noise_scale == DEFAULT_SIGMA


@pytest.mark.parametrize("algo, env_id", list(packaged_entries()))
def test_packaged_config_builds_a_model(tmp_path, algo, env_id):
    register()
    args = argparse.Namespace(algo=algo, env=env_id)
    manager = ZooExperimentManager(
        args, algo, env_id, str(tmp_path / "logs"), eval_freq=-1, config=str(CONFIG_DIR / f"{algo}.yml"), verbose=0
    )
    model, hyperparams = manager.setup_experiment()
    assert "n_timesteps" in hyperparams
    assert model.get_env() is not None
    model.get_env().close()


@pytest.mark.parametrize("algo, env_id", list(packaged_entries()))
def test_a_packaged_entry_reads_as_rl_zoo3_reads_it(tmp_path, algo, env_id):
    register()
    args = argparse.Namespace(algo=algo, env=env_id)
    manager = ZooExperimentManager(
        args, algo, env_id, str(tmp_path / "logs"), eval_freq=-1, config=str(CONFIG_DIR / f"{algo}.yml"), verbose=0
    )
    hyperparams, _ = manager.read_hyperparameters()
    model_kwargs, *_ = manager._preprocess_hyperparams(hyperparams)
    entry = packaged_entry(algo, env_id)
    assert type(entry["n_timesteps"]) is int and entry["n_timesteps"] == manager.n_timesteps
    assert entry.get("n_envs", 1) == manager.n_envs
    # What rl_zoo3 hands the algorithm (its own keys popped), with every kwargs string evaluated; a constant
    # rate (learning_rate, ARS's delta_std) it wraps into a schedule, which gives the entry's value.
    handed = {key: value(1.0) if callable(value) else value for key, value in model_kwargs.items()}
    assert {key: entry[key] for key in model_kwargs} == handed


def test_a_missing_entry_is_named_with_the_entries_there_are():
    entries = sorted(yaml.safe_load((CONFIG_DIR / "ppo.yml").read_text()))
    with pytest.raises(
        ConfigError, match=re.escape(f"the packaged ppo.yml has no entry for 'NoSuchEnv-v0'; entries: {entries}")
    ):
        packaged_entry("ppo", "NoSuchEnv-v0")
    with pytest.raises(
        ConfigError, match=re.escape("the packaged sac.yml has no entry for 'NoSuchEnv-v0'; entries: []")
    ):
        packaged_entry("sac", "NoSuchEnv-v0")


def test_default_config_is_ours_where_we_have_an_entry_else_rl_zoo3s():
    rl_zoo3_dir = Path(rl_zoo3.__file__).parent / "hyperparams"
    assert zoo_config("wp", "CartPole-v1") == CONFIG_DIR / "wp.yml"
    assert zoo_config("ppo", "sb3_wp/CartPoleSwingUp-v0") == CONFIG_DIR / "ppo.yml"
    assert zoo_config("ppo", "CartPole-v1") == rl_zoo3_dir / "ppo.yml"
    assert zoo_config("sac", "sb3_wp/CartPoleSwingUp-v0") == rl_zoo3_dir / "sac.yml"


def test_open_loop_episodes_reach_the_monitor_files_and_the_train_plot(tmp_path):
    # The plate's spline policy is open-loop: its candidates run through mujoco.rollout, past the Monitor.
    env_id, episode_steps, n_updates = "sb3_wp/FlappingPlate-v0", 600, 2
    entry = config_entries(zoo_config("wp", env_id))[env_id]
    logs = tmp_path / "logs"
    budget = n_updates * (entry["n_perturbations"] + 1) * episode_steps
    code = train(
        ["--env", env_id, "-f", str(logs), "-n", str(budget), "--seed", "0", "--verbose", "0",
         "--env-kwargs", "noise_std:0.0"]
    )  # fmt: skip
    assert code == 0
    run = logs / "wp" / "sb3_wp-FlappingPlate-v0_1"
    with open(run / "0.monitor.csv") as file:
        header, rows = file.readline(), list(csv.DictReader(file))
    assert header.startswith("#") and '"env_id": "sb3_wp/FlappingPlate-v0"' in header
    # Every episode of every update: the value rollout and the candidates, each the full 600 steps.
    assert len(rows) == n_updates * (entry["n_perturbations"] + 1)
    assert all(int(row["l"]) == episode_steps for row in rows)
    times = [float(row["t"]) for row in rows]
    assert times == sorted(times)
    # The first episode is the value rollout of the starting weights: the step API scores it the same.
    start = WeightPerturbation("SplinePolicy", env_id, policy_kwargs=eval(entry["policy_kwargs"]))
    eval_env = make_vec_env(env_id, n_envs=1, env_kwargs={"noise_std": 0.0})
    (stepped_return,), _ = evaluate_policy(start, eval_env, n_eval_episodes=1, return_episode_rewards=True)
    assert float(rows[0]["r"]) == pytest.approx(stepped_return, rel=1e-6)
    curves = learning_curves(logs, env_id, ["wp"], "train", "steps", window=1)
    steps, returns = curves["wp/sb3_wp-FlappingPlate-v0_1"]
    np.testing.assert_array_equal(steps, episode_steps * np.arange(1, len(rows) + 1))
    np.testing.assert_allclose(returns, [float(row["r"]) for row in rows])
    assert plot(["--env", env_id, "-f", str(logs), "-y", "train", "-w", "1", "-o", str(tmp_path / "train.png")]) == 0


def test_rollout_vec_env_from_the_config_trains_the_same_weights_as_dummy_vec_env(tmp_path):
    weights = {}
    for vec_env in ("rollout", "dummy"):
        folder = tmp_path / vec_env
        code = train(
            ["--env", "sb3_wp/CartPoleSwingUp-v0", "-f", str(folder), "-n", "6800", "--seed", "1", "--eval-freq", "-1",
             "--verbose", "0", "-params", f"vec_env:'{vec_env}'", "n_envs:17"]
        )  # fmt: skip
        assert code == 0
        run = folder / "wp" / "sb3_wp-CartPoleSwingUp-v0_1"
        model = WeightPerturbation.load(run / "sb3_wp-CartPoleSwingUp-v0.zip")
        weights[vec_env] = model.policy.flat_parameters()
        # Episode statistics reach the monitor file either way.
        assert sum(1 for _ in run.glob("*monitor.csv")) >= 1
    assert np.array_equal(weights["rollout"].numpy(), weights["dummy"].numpy())
    assert np.abs(weights["rollout"].numpy()).max() > 0


def test_packaged_swingup_entry_trains_on_the_rollout_vec_env(tmp_path):
    from sb3_wp.envs import RolloutVecEnv

    register()
    env_id = "sb3_wp/CartPoleSwingUp-v0"
    args = argparse.Namespace(algo="wp", env=env_id)
    manager = ZooExperimentManager(
        args, "wp", env_id, str(tmp_path / "logs"), eval_freq=-1, config=str(CONFIG_DIR / "wp.yml"), verbose=0
    )
    model, _ = manager.setup_experiment()
    assert isinstance(model.get_env().unwrapped, RolloutVecEnv)
    model.get_env().close()


def test_a_short_zoo_run_logs_the_snr_online(tmp_path):
    # The first-hour case: Pendulum, 30 000 steps (16 updates of the paper's 9 rollouts), the callback with its
    # defaults.
    entry = {
        "n_timesteps": 30_000,
        "policy": "LinearPolicy",
        "callback": "sb3_wp.callbacks.SNRCallback",
        **PAPER_UPDATE,
    }
    config = write_config(tmp_path, {"Pendulum-v1": entry})
    code = train(
        ["--env", "Pendulum-v1", "-conf", str(config), "-f", str(tmp_path / "logs"), "-tb", str(tmp_path / "tb"),
         "--seed", "0", "--eval-freq", "-1", "--verbose", "0"]
    )  # fmt: skip
    assert code == 0
    accumulator = EventAccumulator(str(tmp_path / "tb" / "Pendulum-v1" / "WeightPerturbation_1"))
    accumulator.Reload()
    windows = [event.value for event in accumulator.Scalars("snr/window")]
    # A value every 5 updates, and the last partial window when training ends.
    assert windows[:3] == [5.0, 10.0, 15.0] and windows[-1] > 15.0
    assert len(accumulator.Scalars("snr/measured")) == len(windows)


RL_ZOO3_V4_ENTRIES = [("ars", task) for task in ("Swimmer", "Hopper", "HalfCheetah", "Walker2d", "Ant")] + [
    ("ppo", task) for task in ("HalfCheetah", "Hopper")
]


@pytest.mark.parametrize("algo, task", RL_ZOO3_V4_ENTRIES)
def test_a_locomotion_baseline_is_rl_zoo3s_v4_entry_unchanged_on_v5(algo, task):
    # The baselines WP is measured against are rl_zoo3's own tuning, not ours: a changed value would change them.
    theirs = yaml.safe_load((Path(rl_zoo3.__file__).parent / "hyperparams" / f"{algo}.yml").read_text())[f"{task}-v4"]
    theirs = {
        key: evaluate_string(value) if key.endswith("_kwargs") else int(value) if key == "n_timesteps" else value
        for key, value in theirs.items()
    }
    assert packaged_entry(algo, f"{task}-v5") == theirs
