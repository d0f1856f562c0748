"""The benchmark scripts refuse bad arguments up front, by name, with what they accept."""

import argparse
import importlib
from pathlib import Path

import pytest

BENCHMARKS = sorted(
    path.stem for path in (Path(__file__).parents[2] / "benchmarks").glob("*.py") if path.stem != "__init__"
)
SCRIPTS = [name for name in BENCHMARKS if name != "common"]

REFUSED = [
    ("batch", ["--repeats", "0"], "argument --repeats: expected an integer >= 1, got '0'"),
    ("batch", ["--steps", "1000"], "argument --steps: expected an integer >= 16000, got '1000'"),
    ("batch", ["--cartpole-steps", "0"], "argument --cartpole-steps: expected an integer >= 1, got '0'"),
    (
        "batch",
        ["--demo-before", "no-such-commit"],
        "argument --demo-before: expected a commit of this checkout's git history, got 'no-such-commit'",
    ),
    ("barycentric", ["--repeats", "0"], "argument --repeats: expected an integer >= 1, got '0'"),
    ("barycentric", ["--calls", "0"], "argument --calls: expected an integer >= 1, got '0'"),
    ("demo", ["--repeats", "0"], "argument --repeats: expected an integer >= 1, got '0'"),
    ("demo", ["--timesteps", "-5"], "argument --timesteps: expected an integer >= 1, got '-5'"),
    ("envs", ["--repeats", "0"], "argument --repeats: expected an integer >= 1, got '0'"),
    ("envs", ["--steps", "0"], "argument --steps: expected an integer >= 1, got '0'"),
    ("mutation", ["--max-children", "0"], "argument --max-children: expected an integer >= 1, got '0'"),
    ("plate", ["--repeats", "0"], "argument --repeats: expected an integer >= 1, got '0'"),
    ("plate", ["--candidates", "0"], "argument --candidates: expected an integer >= 1, got '0'"),
    ("plate", ["--candidates", "many"], "argument --candidates: expected an integer >= 1, got 'many'"),
    ("ray", ["--repeats", "0"], "argument --repeats: expected an integer >= 1, got '0'"),
    (
        "ray",
        ["--updates", "1"],
        "argument --updates: expected an integer >= 2 (the first update after the workers start is left out of the "
        "timings), got '1'",
    ),
    ("reshape", ["--repeats", "0"], "argument --repeats: expected an integer >= 1, got '0'"),
    ("reshape", ["--slsqp-max", "-1"], "argument --slsqp-max: expected an integer >= 0, got '-1'"),
    ("reshape", ["--solver-repeats", "0"], "argument --solver-repeats: expected an integer >= 1, got '0'"),
    ("reshape", ["--bowl-steps", "0"], "argument --bowl-steps: expected an integer >= 1, got '0'"),
    ("reshape", ["--cartpole-steps", "0"], "argument --cartpole-steps: expected an integer >= 1, got '0'"),
    (
        "snr_estimators",
        ["--seeds", "1"],
        "argument --seeds: expected an integer >= 2 (the spread over seeds needs two runs), got '1'",
    ),
    (
        "snr_estimators",
        ["--updates", "19"],
        "argument --updates: expected an integer >= 20 (in shorter windows the update-level SNR of the noisy probe "
        "runs can be undefined), got '19'",
    ),
    ("throughput", ["--repeats", "0"], "argument --repeats: expected an integer >= 1, got '0'"),
    (
        "throughput",
        ["--steps", "3"],
        "argument --steps: expected an integer >= 4 (one vector step of the bare loop's 4 sub-envs), got '3'",
    ),
    (
        "throughput",
        ["--steps", "1e4"],
        "argument --steps: expected an integer >= 4 (one vector step of the bare loop's 4 sub-envs), got '1e4'",
    ),
    ("throughput", ["--cartpole-steps", "0"], "argument --cartpole-steps: expected an integer >= 1, got '0'"),
]


@pytest.mark.parametrize(("name", "argv", "message"), REFUSED)
def test_a_refused_value_is_named_before_any_work(name, argv, message, capsys, monkeypatch):
    module = importlib.import_module(f"benchmarks.{name}")
    # Anything written would be work done before the refusal.
    monkeypatch.setattr(module, "write_json", lambda *args, **kwargs: pytest.fail("wrote results"), raising=False)
    with pytest.raises(SystemExit) as refusal:
        module.main(argv)
    assert refusal.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1].endswith(f"error: {message}")


#: The qualified name of the parsers that ``sb3_wp.cli.int_at_least`` returns.
_CHECKED = "int_at_least.<locals>.parse"


class _Parsed(Exception):
    def __init__(self, parser: argparse.ArgumentParser) -> None:
        self.parser = parser


@pytest.mark.parametrize("name", SCRIPTS)
def test_every_count_of_a_benchmark_is_checked(name, monkeypatch):
    def capture(parser, *args, **kwargs):
        raise _Parsed(parser)

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", capture)
    with pytest.raises(_Parsed) as parsed:
        importlib.import_module(f"benchmarks.{name}").main([])
    counts = [
        action
        for action in parsed.value.parser._actions
        if (isinstance(action.default, int) and not isinstance(action.default, bool)) or action.type is int
    ]
    unchecked = [action.dest for action in counts if getattr(action.type, "__qualname__", "") != _CHECKED]
    assert not unchecked, f"benchmarks/{name}.py takes counts without a check of their range: {unchecked}"


def test_the_refusals_cover_every_checked_benchmark():
    assert {name for name, _, _ in REFUSED} == set(SCRIPTS)
