"""The console script: help, dispatch, bad subcommands, and the demo pipeline on a tiny budget."""

import json
import subprocess
import sys
from importlib.metadata import entry_points
from pathlib import Path

import gymnasium as gym
import numpy as np
from matplotlib.image import imread
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from sb3_wp import WeightPerturbation, cli, demo
from sb3_wp.cli import STUDIES, SUBCOMMANDS, main
from sb3_wp.demo import learning_curve_figure


def test_help_lists_every_subcommand(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in SUBCOMMANDS)


def test_unknown_subcommand_is_a_one_line_error(capsys):
    assert main(["fly"]) == 2
    err = capsys.readouterr().err.strip()
    assert "unknown subcommand 'fly'" in err and len(err.splitlines()) == 1


def test_console_script_is_installed():
    # The executable pip generated from [project.scripts], next to this interpreter, run as a user would.
    script = Path(sys.executable).with_name("sb3-wp")
    assert script.is_file(), f"no sb3-wp next to {sys.executable}: the package is not installed"
    (entry_point,) = entry_points(group="console_scripts", name="sb3-wp")
    assert entry_point.value == "sb3_wp.cli:main"
    result = subprocess.run([str(script), "--help"], capture_output=True, text=True, check=False)
    assert result.returncode == 0 and "usage: sb3-wp" in result.stdout
    assert all(name in result.stdout for name in SUBCOMMANDS)
    result = subprocess.run([str(script), "fly"], capture_output=True, text=True, check=False)
    assert result.returncode == 2 and "unknown subcommand 'fly'" in result.stderr


def test_demo_writes_tensorboard_run_plot_and_model(tmp_path, capsys, monkeypatch):
    trained_on, make_batch_vec_env = [], demo.make_batch_vec_env
    monkeypatch.setattr(
        demo,
        "make_batch_vec_env",
        lambda env_id, *args, **kwargs: trained_on.append(env_id) or make_batch_vec_env(env_id, *args, **kwargs),
    )
    # Several updates of 17 episodes of up to 200 steps: enough for the SNR callback's first values.
    assert main(["demo", "--out", str(tmp_path), "--timesteps", "20000"]) == 0
    assert trained_on == ["sb3_wp/CartPoleSwingUp-v1"]
    run_dir = tmp_path / "tb" / "WeightPerturbation_1"
    assert list(run_dir.glob("events.out.tfevents.*"))
    accumulator = EventAccumulator(str(run_dir))
    accumulator.Reload()
    tags = set(accumulator.Tags()["scalars"])
    assert {"snr/measured", "snr/theory", "snr/measured_single", "snr/theory_single", "snr/window"} <= tags
    model = WeightPerturbation.load(tmp_path / "model.zip")
    assert model.num_timesteps >= 20000
    out = capsys.readouterr().out
    assert "final policy: return" in out
    theory, window = (accumulator.Scalars(tag)[-1].value for tag in ("snr/theory", "snr/window"))
    assert f"theory {theory:.4f}" in out and f"SNR of the updates (last {int(window)} updates" in out

    # The picture the demo wrote: two panels, the return above the SNR, drawn from the event file.
    figure = learning_curve_figure(run_dir, tmp_path / "again.png")
    returns_axes, snr_axes = figure.axes
    (return_line, _) = returns_axes.get_lines()
    logged = {tag: [event.value for event in accumulator.Scalars(tag)] for tag in ("train/baseline", "snr/measured")}
    np.testing.assert_allclose(return_line.get_ydata(), logged["train/baseline"])
    labels = [line.get_label() for line in snr_axes.get_lines()]
    assert labels[0].startswith("measured") and labels[1].startswith("theory")
    np.testing.assert_allclose(snr_axes.get_lines()[0].get_ydata(), logged["snr/measured"])
    height, width = imread(tmp_path / "learning_curve.png").shape[:2]
    assert (width, height) == tuple(round(size * 120) for size in figure.get_size_inches())

    # The demo trains on v1, where a stop ends the episode; its report agrees with a replay of the saved model.
    env = gym.make("sb3_wp/CartPoleSwingUp-v1")
    obs, _ = env.reset(seed=0)
    positions, terminated = [], False
    while not terminated and len(positions) < env.spec.max_episode_steps:
        obs, _, terminated, _, _ = env.step(model.predict(obs, deterministic=True)[0])
        positions.append(obs[0])
    touched = max(np.abs(positions)) >= 2.0
    assert f"touched an end stop: {'yes' if touched else 'no'}" in out


def test_bench_rejects_unknown_names(tmp_path, capsys):
    (tmp_path / "benchmarks").mkdir()
    (tmp_path / "benchmarks" / "speed.py").write_text("def main(argv):\n    return None\n")
    assert main(["bench", "nope", "--root", str(tmp_path)]) == 2
    assert "unknown benchmark(s) ['nope']; available: ['speed']" in capsys.readouterr().err
    assert main(["bench", "--root", str(tmp_path / "missing")]) == 2


def test_bench_runs_the_named_benchmarks_with_their_arguments(tmp_path, capsys, monkeypatch):
    folder = tmp_path / "benchmarks"
    folder.mkdir()
    (folder / "__init__.py").write_text("")
    for name in ("first", "second", "mutation"):
        out = str(tmp_path / name)
        (folder / f"{name}.py").write_text(
            f"import json, pathlib\ndef main(argv):\n    pathlib.Path({out!r}).write_text(json.dumps(argv))\n"
        )
    # bench imports the checkout's benchmarks package: keep this one from leaking into other tests.
    monkeypatch.setattr(sys, "path", list(sys.path))
    for module in [name for name in sys.modules if name == "benchmarks" or name.startswith("benchmarks.")]:
        monkeypatch.delitem(sys.modules, module)
    assert main(["bench", "second", "--root", str(tmp_path), "--", "--repeats", "1"]) == 0
    assert json.loads((tmp_path / "second").read_text()) == ["--repeats", "1"]
    assert not (tmp_path / "first").exists()
    assert "== benchmarks/second.py" in capsys.readouterr().out
    for module in [name for name in sys.modules if name == "benchmarks" or name.startswith("benchmarks.")]:
        monkeypatch.delitem(sys.modules, module)
    assert main(["bench", "--root", str(tmp_path)]) == 0
    assert json.loads((tmp_path / "first").read_text()) == []
    assert not (tmp_path / "mutation").exists(), "the hours-long mutation benchmark runs only when named"


def test_studies_run_from_the_checkout_next_to_the_package_from_any_directory(tmp_path, monkeypatch, capsys):
    # An editable install finds experiments/ beside sb3_wp/, wherever the command is run.
    monkeypatch.chdir(tmp_path)
    assert cli.source_checkout() == Path(__file__).resolve().parents[2]
    script = Path(sys.executable).with_name("sb3-wp")
    for name in STUDIES:
        result = subprocess.run([str(script), name, "--help"], cwd=tmp_path, capture_output=True, text=True)
        assert result.returncode == 0 and f"usage: sb3-wp {name}" in result.stdout
    # Installed from a wheel and run outside a checkout: a one-line error, not an ImportError.
    monkeypatch.setattr(cli, "source_checkout", lambda: None)
    for name in STUDIES:
        assert main([name, "--help"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"sb3-wp {name}: ") and "source checkout" in err and len(err.splitlines()) == 1
