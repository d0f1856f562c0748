"""Mutation score of the core modules, measured with mutmut (a benchmark of the test suite, not a CI step).

Each module is mutated on its own, in a scratch copy of the checkout (``runs/mutation/NAME``), and every
mutant is run against only the tests that exercise that module, so that a run fits in the background on
two cores. mutmut 3 records which of those tests reach each mutated function and runs just those. The
score is killed / (mutants - skipped), a mutant that times out counting as killed (as in mutmut's own
badge). ``--recheck`` retests the survivors of the last run against the current tests (mutmut collects
the coverage of the new tests first). Writes ``benchmarks/results/mutation.json`` and the table of the
"Mutation score" section of docs/BENCHMARKS.md; ``--list-survivors`` prints the diff of every survivor.

    python -m benchmarks.mutation [NAME ...] [--max-children 2] [--recheck]      (or: make mutation)
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from benchmarks.common import (
    RESULTS,
    ROOT,
    add_from_results,
    conditions_text,
    end_conditions,
    publish,
    start_conditions,
    write_json,
)
from sb3_wp.cli import int_at_least

# name -> (files or folders mutated, tests that exercise them)
MODULES: dict[str, tuple[list[str], list[str]]] = {
    "snr": (["sb3_wp/snr.py"], ["tests/core/test_snr.py", "tests/core/test_reshaping.py"]),
    "reshaping": (["sb3_wp/reshaping.py"], ["tests/core/test_reshaping.py"]),
    "distributions": (
        ["sb3_wp/distributions.py"],
        [
            "tests/core/test_distributions.py",
            "tests/core/test_reshaping.py",
            "tests/core/test_save_load.py",
            "tests/core/test_bad_input.py",
        ],
    ),
    "policies": (
        ["sb3_wp/policies/*"],
        [
            "tests/core/test_policies.py",
            "tests/core/test_spline.py",
            "tests/core/test_barycentric.py",
            "tests/core/test_observation_normalization.py",
            "tests/core/test_save_load.py",
            "tests/core/test_bad_input.py",
            "tests/evaluation/test_evaluators.py",
        ],
    ),
    "evaluation": (
        [f"sb3_wp/evaluation/{name}.py" for name in ("__init__", "base", "vec_env", "open_loop")],
        [
            "tests/evaluation/test_evaluators.py",
            "tests/evaluation/test_open_loop.py",
            "tests/core/test_algorithm.py",
            "tests/core/test_fitness_shaping.py",
            "tests/core/test_observation_normalization.py",
            "tests/core/test_policies.py",
        ],
    ),
    # A worker's own code runs in this process in test_ray_worker.py: mutmut sees only the calls made here, not
    # those inside the Ray actors the other tests start.
    "ray_workers": (
        ["sb3_wp/evaluation/ray_workers.py"],
        [
            "tests/evaluation/test_ray_worker.py",
            "tests/evaluation/test_ray_seeds.py",
            "tests/evaluation/test_ray.py",
            "tests/evaluation/test_callback_clock.py",
            "tests/core/test_bad_input.py",
            # Whole zoo, compare and plate runs on Ray test the plumbing around the back-end, which the tests above
            # already hold to the local loop; each costs a minute per surviving mutant.
            "-k",
            "not zoo_yaml and not compare_with_evaluator_ray and not noisy_plate and not sb3_wp_train",
        ],
    ),
    "envs": (
        ["sb3_wp/envs/*"],
        [
            "tests/envs/test_quadratic_bowl.py",
            "tests/envs/test_cartpole_swingup.py",
            "tests/envs/test_cartpole_swingup_v1.py",
            "tests/envs/test_flapping_plate.py",
            "tests/evaluation/test_open_loop.py",
            "tests/envs/test_rollout_vec_env.py",
            "tests/core/test_bad_input.py",
        ],
    ),
    "algorithm": (
        ["sb3_wp/algorithm.py"],
        [
            "tests/core/test_algorithm.py",
            "tests/core/test_save_load.py",
            "tests/core/test_bad_input.py",
            "tests/core/test_sb3_callbacks.py",
            "tests/core/test_fitness_shaping.py",
            "tests/core/test_observation_normalization.py",
        ],
    ),
}
RESULT = RESULTS / "mutation.json"
#: mutmut's process_isolation where its default (a fork of the process that ran the tests) is not safe: after a Ray
#: session, that process holds gRPC threads, so each mutant forks from a server that has only imported the tests.
PROCESS_ISOLATION = {"ray_workers": "forkserver"}


def mutmut(work: Path, *args: str) -> subprocess.CompletedProcess:
    executable = Path(sys.executable).with_name("mutmut")
    # one torch/BLAS thread per worker: the workers are the parallelism, and forking a process that holds
    # an OpenMP pool is not safe
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "MUJOCO_GL": "egl", "PYTHONPATH": ""}
    return subprocess.run([str(executable), *args], cwd=work, env=env, capture_output=True, text=True)


def prepare(name: str) -> Path:
    """
    Copy the package, the tests and the studies they import into ``runs/mutation/NAME``, with a ``[tool.mutmut]``
    table for the module.
    """
    work = ROOT / "runs" / "mutation" / name
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for folder in ("sb3_wp", "tests", "experiments"):
        shutil.copytree(ROOT / folder, work / folder, ignore=ignore)
    write_config(work, name)
    return work


def write_config(work: Path, name: str) -> None:
    """Write the project's ``pyproject.toml`` into ``work`` with the module's ``[tool.mutmut]`` table."""
    paths, tests = MODULES[name]
    project = (ROOT / "pyproject.toml").read_text()
    table = "\n".join(
        [
            "[tool.mutmut]",
            'source_paths = ["sb3_wp"]',
            f"only_mutate = {json.dumps(paths)}",
            # The tests import the studies' configurations (experiments/), which mutmut does not copy by itself.
            'also_copy = ["experiments"]',
            f'process_isolation = "{PROCESS_ISOLATION.get(name, "fork")}"',
            f"pytest_add_cli_args_test_selection = {json.dumps(tests)}",
            # A test still running after 90 s (several times the slowest of these tests) is stuck: a mutant that
            # loops forever (a job counter that no longer advances) fails it then, instead of running into
            # mutmut's limit for the whole test selection.
            'pytest_add_cli_args = ["-p", "no:cacheprovider", "--timeout", "90"]',
            # mutmut's wall-clock limit is 15x the tests' measured time by default: on a loaded shared
            # machine that times out mutants that merely ran slowly.
            "timeout_multiplier = 20.0",
        ]
    )
    (work / "pyproject.toml").write_text(project + "\n" + table + "\n")


def copy_changed_sources(work: Path, mutated: list[str]) -> list[str]:
    """
    Copy into ``work`` the package's files that changed since its last run there.

    mutmut makes new mutants of a file newer than its mutants, and their verdicts are gone: a recheck
    retests all of them, and only the survivors of the files that did not change.

    :param mutated: the module's ``only_mutate`` patterns
    :return: the changed files among the mutated ones, as module names (``sb3_wp.envs.rollout_vec_env``)
    """
    changed = []
    for source in sorted((ROOT / "sb3_wp").rglob("*.py")):
        relative = source.relative_to(ROOT)
        copy = work / relative
        if copy.exists() and copy.read_bytes() == source.read_bytes():
            continue
        copy.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(source, copy)  # a new modification time: mutmut regenerates the file's mutants
        if any(fnmatch.fnmatch(str(relative), pattern) for pattern in mutated):
            changed.append(".".join(relative.with_suffix("").parts).removesuffix(".__init__"))
    return changed


def survivors(work: Path) -> list[str]:
    """:return: the mutants of the last run that no test killed (survived, or reached by no test)"""
    listed = mutmut(work, "results").stdout.splitlines()
    return [line.split(":")[0].strip() for line in listed if line.strip().endswith((": survived", ": no tests"))]


def measure(name: str, max_children: int, recheck: bool = False) -> dict:
    """
    Run mutmut on one module (``recheck``: only its survivors of the last run, against the current tests).

    :return: mutmut's counts, the score, the survivors and the run time
    """
    if recheck:
        # mutmut finds the new tests, collects their coverage, and retests the mutants named.
        work = ROOT / "runs" / "mutation" / name
        changed = copy_changed_sources(work, MODULES[name][0])
        names = [mutant for mutant in survivors(work) if mutant.rsplit(".", 1)[0] not in changed]
        names += [f"{module}.*" for module in changed]
        shutil.rmtree(work / "tests")
        shutil.copytree(ROOT / "tests", work / "tests", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        # The module's test list may have grown since.
        write_config(work, name)
    else:
        work, names = prepare(name), []
    start = time.perf_counter()
    run = mutmut(work, "run", "--max-children", str(max_children), *names)
    elapsed = time.perf_counter() - start
    if run.returncode != 0:
        raise RuntimeError(f"mutmut run failed for {name}:\n{run.stdout[-3000:]}\n{run.stderr[-3000:]}")
    mutmut(work, "export-cicd-stats")
    counts = json.loads((work / "mutants" / "mutmut-cicd-stats.json").read_text())
    verdicts = ("killed", "survived", "no_tests", "skipped", "suspicious", "timeout", "segfault")
    not_checked = counts["total"] - sum(counts[key] for key in verdicts) - counts["check_was_interrupted_by_user"]
    if recheck and not_checked:
        # mutmut reset the mutants it was not given (it does when the tests changed): they keep their
        # verdicts of the last run, which killed every mutant not retested.
        previous = stored()[name]
        counts = {
            **counts,
            "killed": counts["killed"] + previous["killed"],
            "timeout": counts["timeout"] + previous["timeout"],
        }
    tested = counts["total"] - counts["skipped"]
    killed = counts["killed"] + counts["timeout"]
    return {
        "paths": MODULES[name][0],
        "tests": MODULES[name][1],
        **counts,
        "score": killed / tested if tested else float("nan"),
        "survivors": survivors(work),
        "seconds": elapsed,
    }


def markdown(result: dict) -> str:
    """:return: the docs section of the stored result, the modules in the order of :data:`MODULES`"""
    results = [result["modules"][name] for name in MODULES if name in result["modules"]]
    lines = [
        "mutmut 3 over each module with the tests that exercise it (`make mutation`, i.e. "
        "`nice -n 10 python -m benchmarks.mutation [NAME ...]`; `--recheck` retests the survivors, and every "
        "mutant of a file changed since, against the current code and tests). Score = killed / (mutants - "
        "skipped), timeouts counted as killed. The run times are wall-clock, rechecks included; the date and the "
        "1-minute load average (/proc/loadavg, at the start → at the end) are those of each module's last run; "
        "`python -m benchmarks.mutation --list-survivors` prints every survivor's diff.",
        "",
        "| module | mutants | killed | timeout | survived | no tests | score | timeouts as survivors | run time "
        "| last run | load |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---|",
    ]
    for r in results:
        conditions = r.get("conditions", {})
        date = conditions["date"][:10] if "date" in conditions else "not recorded"
        load = (
            f"{conditions['load_before'][0]:.2f} → {conditions['load_after'][0]:.2f}" if conditions else "not recorded"
        )
        lines.append(
            f"| `{', '.join(r['paths'])}` | {r['total']} | {r['killed']} | {r['timeout']} | {r['survived']} "
            f"| {r['no_tests']} | {100 * r['score']:.1f} % | {100 * r['killed'] / (r['total'] - r['skipped']):.1f} % "
            f"| {r['seconds'] / 60:.0f} min | {date} | {load} |"
        )
    recorded = [r for r in results if "conditions" in r]
    latest = max(recorded, key=lambda r: r["conditions"]["date"]) if recorded else {}
    lines += ["", f"The latest run's machine: {conditions_text(latest)}" if latest else conditions_text({})]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.mutation", description=__doc__.split("\n")[0])
    parser.add_argument("names", nargs="*", help=f"modules (default: all of {', '.join(MODULES)})")
    parser.add_argument("--max-children", type=int_at_least(1), default=2, help="mutants run in parallel")
    parser.add_argument("--list-survivors", action="store_true", help="print the diff of every surviving mutant")
    parser.add_argument(
        "--recheck",
        action="store_true",
        help="retest the survivors of the last run (and every mutant of a changed file) against the current code",
    )
    add_from_results(parser)
    args = parser.parse_args(argv)
    if args.from_results:
        publish("mutation")
        return
    unknown = sorted(set(args.names) - set(MODULES))
    if unknown:
        parser.error(f"unknown module(s) {unknown}; available: {list(MODULES)}")
    names = args.names or list(MODULES)
    if args.list_survivors:
        for name in names:
            work = ROOT / "runs" / "mutation" / name
            for mutant in survivors(work):
                print(mutmut(work, "show", mutant).stdout)
        return
    for name in names:
        print(f"== mutation: {name}", flush=True)
        previous = stored().get(name, {}).get("seconds", 0.0) if args.recheck else 0.0
        conditions = start_conditions()
        result = measure(name, args.max_children, args.recheck)
        result["seconds"] += previous
        result["conditions"] = end_conditions(conditions)
        print(f"   {100 * result['score']:.1f} % killed of {result['total']}", flush=True)
        # Read again before writing: runs of other modules may have finished meanwhile.
        results = {**stored(), name: result}
        write_json("mutation", {"modules": results})
    publish("mutation")


def stored() -> dict[str, dict]:
    """:return: the modules measured so far, from ``benchmarks/results/mutation.json``"""
    return json.loads(RESULT.read_text())["modules"] if RESULT.exists() else {}


if __name__ == "__main__":
    main()
