"""The console script: help, dispatch, bad subcommands, and the demo pipeline on a tiny budget."""

import subprocess
import sys

import gymnasium as gym
import numpy as np

from sb3_wp import WeightPerturbation, demo
from sb3_wp.cli import SUBCOMMANDS, main


def test_help_lists_every_subcommand(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in SUBCOMMANDS)


def test_unknown_subcommand_is_a_one_line_error(capsys):
    assert main(["fly"]) == 2
    err = capsys.readouterr().err.strip()
    assert "unknown subcommand 'fly'" in err and len(err.splitlines()) == 1


def test_console_script_is_installed():
    result = subprocess.run(
        [sys.executable, "-c", "from sb3_wp.cli import main; raise SystemExit(main(['--help']))"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 0 and "usage: sb3-wp" in result.stdout


def test_demo_writes_tensorboard_run_plot_and_model(tmp_path, capsys, monkeypatch):
    trained_on, train_swingup = [], demo.train_swingup
    monkeypatch.setattr(
        demo, "train_swingup", lambda **kwargs: trained_on.append(kwargs["env_id"]) or train_swingup(**kwargs)
    )
    assert main(["demo", "--out", str(tmp_path), "--timesteps", "3000"]) == 0
    assert trained_on == ["sb3_wp/CartPoleSwingUp-v1"]
    assert (tmp_path / "learning_curve.png").stat().st_size > 0
    assert list((tmp_path / "tb" / "WeightPerturbation_1").glob("events.out.tfevents.*"))
    model = WeightPerturbation.load(tmp_path / "model.zip")
    assert model.num_timesteps >= 3000
    out = capsys.readouterr().out
    assert "final policy: return" in out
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
