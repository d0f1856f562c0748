"""The console script: help, dispatch, bad subcommands, and the demo pipeline on a tiny budget."""

import json
import subprocess
import sys
from importlib.metadata import entry_points
from pathlib import Path

from sb3_wp import WeightPerturbation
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


def test_demo_writes_tensorboard_run_plot_and_model(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--timesteps", "3000"]) == 0
    assert (tmp_path / "learning_curve.png").stat().st_size > 0
    assert list((tmp_path / "tb" / "WeightPerturbation_1").glob("events.out.tfevents.*"))
    model = WeightPerturbation.load(tmp_path / "model.zip")
    assert model.num_timesteps >= 3000
    assert "final policy: return" in capsys.readouterr().out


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
