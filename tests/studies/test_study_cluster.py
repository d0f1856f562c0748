"""Studies on Ray (``--cluster``): every run bitwise the local one, a killed worker loses nothing, bad values
refused before any work, ``--resume`` reads finished runs back."""

import json
import os
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
import ray
import torch as th
from threadpoolctl import threadpool_info

from experiments import compare as compare_module
from experiments import fig1, figures
from experiments import reproduce as reproduce_module
from experiments.compare import main as compare_main
from experiments.fig1 import fig1a_task
from experiments.figures import RunOptions, check_cluster, run_tasks
from experiments.reproduce import main as reproduce_main
from experiments.reshape_grid import grid_run

# The Ray workers unpickle this module's task functions; they cannot import it by name.
ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])

#: Small Fig. 1a tasks: a few WP runs on random bowls each.
BOWL_TASKS = [dict(n_params=n, matrix="random", start=0, stop=20, runs_per_matrix=10) for n in (2, 3, 5, 8)]
#: Two-update WP runs on the flapping plate, a reshaped cell of the grid.
PLATE_TASKS = [dict(task="plate", cell="whitened", seed=seed, n_updates=2) for seed in range(4)]


@pytest.fixture(scope="module")
def local_ray():
    # Workers told to use two threads: the tasks must run with one all the same, as in a local worker process.
    ray.init(
        num_cpus=2,
        include_dashboard=False,
        log_to_driver=False,
        runtime_env={"env_vars": {"OMP_NUM_THREADS": "2", "OPENBLAS_NUM_THREADS": "2", "MKL_NUM_THREADS": "2"}},
    )
    yield
    ray.shutdown()


def dies_on_first_attempt(marker: str | None, **task):
    """``fig1a_task(**task)``; with a ``marker``, after killing its own worker process the first time it is called."""
    if marker is not None and not os.path.exists(marker):
        Path(marker).touch()
        os._exit(1)
    return fig1a_task(**task)


def logged_grid_run(log: str, **task):
    """``grid_run(**task)``, noting each call in ``log`` (the worker processes share this machine's disk)."""
    with open(log, "a") as handle:
        handle.write(json.dumps(task, sort_keys=True) + "\n")
    return grid_run(**task)


def cluster_cpus():
    return int(ray.cluster_resources()["CPU"])


def test_local_starts_a_ray_sized_by_workers_and_stops_it():
    # First in the module: the other tests share one Ray, started by their fixture.
    assert not ray.is_initialized()
    assert run_tasks(cluster_cpus, [{}], workers=3, desc="test", cluster="local") == [3]
    assert not ray.is_initialized()


def test_reproduce_local_starts_one_ray_for_all_its_studies(monkeypatch, tmp_path):
    seen = []

    def studies(name, options, out):
        seen.append((name, options.cluster, int(ray.cluster_resources()["CPU"])))
        return SimpleNamespace(passed=True)

    monkeypatch.setattr(reproduce_module, "reproduce", studies)
    assert reproduce_main(["all", "--quick", "--cluster", "local", "--workers", "3", "--out", str(tmp_path)]) == 0
    assert seen == [(name, "local", 3) for name in reproduce_module.FIGURES]
    assert not ray.is_initialized()


def square(seed):
    return seed**2


def test_a_study_read_back_whole_starts_no_ray(tmp_path, monkeypatch):
    tasks = [dict(seed=seed) for seed in range(3)]
    assert run_tasks(square, tasks, workers=1, desc="test", cache=tmp_path) == [0, 1, 4]
    monkeypatch.setattr(ray, "init", lambda *args, **kwargs: pytest.fail("Ray was started"))
    assert run_tasks(square, tasks, workers=1, desc="test", cache=tmp_path, cluster="local") == [0, 1, 4]


def test_reproduce_on_a_local_ray_writes_what_one_local_process_writes(local_ray, tmp_path):
    assert reproduce_main(["fig1a", "--quick", "--out", str(tmp_path / "local")]) == 0
    assert reproduce_main(["fig1a", "--quick", "--out", str(tmp_path / "ray"), "--cluster", "local"]) == 0
    local, on_ray = (json.loads((tmp_path / name / "fig1a.json").read_text()) for name in ("local", "ray"))
    assert (tmp_path / "ray" / "fig1a.csv").read_bytes() == (tmp_path / "local" / "fig1a.csv").read_bytes()
    assert on_ray["summary"] == local["summary"] and on_ray["checks"] == local["checks"]
    assert on_ray["options"] == {**local["options"], "cluster": "local"}


def test_compare_on_a_local_ray_trains_the_runs_of_worker_processes(local_ray, tmp_path):
    argv = ["--env", "sb3_wp/QuadraticBowl-v0", "--algos", "wp-shell", "ars", "--seeds", "2", "--budget", "200",
            "--n-evals", "2", "--eval-episodes", "1"]  # fmt: skip
    assert compare_main([*argv, "--workers", "2", "--out", str(tmp_path / "local")]) == 0
    assert compare_main([*argv, "--cluster", "local", "--out", str(tmp_path / "ray")]) == 0
    local, on_ray = (
        json.loads((tmp_path / name / "compare_sb3_wp-QuadraticBowl-v0.json").read_text()) for name in ("local", "ray")
    )

    def without_clock(report):  # training seconds differ from run to run; everything else must not
        return [{key: value for key, value in run.items() if key != "seconds"} for run in report]

    assert without_clock(on_ray["runs"]) == without_clock(local["runs"])
    assert sorted((run["variant"], run["seed"]) for run in on_ray["runs"]) == [
        ("ars", 0), ("ars", 1), ("wp-shell", 0), ("wp-shell", 1)
    ]  # fmt: skip


def thread_counts():
    return th.get_num_threads(), max(pool["num_threads"] for pool in threadpool_info())


def fails_once_noted(log: str):
    with open(log, "a") as handle:
        handle.write("attempt\n")
    raise FloatingPointError("diverged")


def test_tasks_on_ray_run_with_one_torch_and_one_blas_thread(local_ray):
    assert run_tasks(thread_counts, [{}] * 2, workers=1, desc="test") == [(1, 1)] * 2
    assert run_tasks(thread_counts, [{}] * 2, workers=1, desc="test", cluster="local") == [(1, 1)] * 2


def test_a_task_that_raises_on_ray_is_not_retried_and_leaves_nothing_in_the_cache(local_ray, tmp_path):
    log, cache = tmp_path / "attempts.log", tmp_path / "runs"
    with pytest.raises(FloatingPointError, match="diverged"):
        run_tasks(fails_once_noted, [dict(log=str(log))], workers=1, desc="test", cache=cache, cluster="local")
    assert log.read_text() == "attempt\n" and not cache.exists()


def test_a_worker_killed_mid_study_costs_only_its_run_which_is_rerun(local_ray, tmp_path):
    # The second and the last task kill their worker process on their first attempt, while others run.
    markers = [str(tmp_path / f"died-{index}") if index in (1, 3) else None for index in range(4)]
    tasks = [dict(marker=marker, **task) for marker, task in zip(markers, BOWL_TASKS, strict=True)]
    results = run_tasks(dies_on_first_attempt, tasks, workers=1, desc="test", cluster="local")
    assert sorted(path.name for path in tmp_path.iterdir()) == ["died-1", "died-3"]
    expected = run_tasks(fig1a_task, BOWL_TASKS, workers=1, desc="test")
    assert len(results) == len(expected)
    for result, reference in zip(results, expected, strict=True):
        assert result.keys() == reference.keys()
        assert result["decades"].tobytes() == reference["decades"].tobytes()
        assert [result[key] for key in ("snr", "snr_stderr", "snr_samples")] == [
            reference[key] for key in ("snr", "snr_stderr", "snr_samples")
        ]


def test_resume_on_a_cluster_reads_finished_runs_back_and_keeps_the_new_ones(local_ray, tmp_path, capsys):
    log, cache = str(tmp_path / "calls.log"), tmp_path / "runs"
    tasks = [dict(log=log, **task) for task in PLATE_TASKS]
    # A study stopped after two runs (in this process), resumed on Ray.
    first = run_tasks(logged_grid_run, tasks[:2], workers=1, desc="test", cache=cache)
    capsys.readouterr()
    resumed = run_tasks(logged_grid_run, tasks, workers=1, desc="test", cache=cache, cluster="local")
    # The progress bar counts the runs read back as finished, then each run as it arrives.
    bar = capsys.readouterr().err
    assert "0/4" not in bar and "2/4" in bar and "3/4" in bar and "4/4" in bar
    calls = [json.loads(line) for line in Path(log).read_text().splitlines()]
    assert sorted(call["seed"] for call in calls) == [0, 1, 2, 3]  # the first two were not run again
    # This process kept the runs that came back from Ray, as a local run keeps them.
    assert len(list(cache.glob("*.json"))) == 4 and not list(cache.glob("*.partial"))
    assert run_tasks(logged_grid_run, tasks, workers=1, desc="test", cache=cache) == resumed
    assert len(Path(log).read_text().splitlines()) == 4
    fresh = json.loads(json.dumps(run_tasks(grid_run, PLATE_TASKS, workers=1, desc="test")))
    assert resumed == fresh and resumed[:2] == first


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["--cluster", "lcoal"], "argument --cluster: cluster must be 'local', 'auto' or HOST:PORT"),
        (["--cluster", "10.0.0.1"], "got '10.0.0.1'"),
        (["--cluster", "10.0.0.1:70000"], "got '10.0.0.1:70000'"),
        (["--cluster", ":6379"], "got ':6379'"),
        (["--cluster", "auto", "--workers", "2"], "--cluster: workers=2 with cluster='auto'"),
        (["--cluster", "local", "--evaluator", "ray"], "--cluster: evaluator='ray' with a cluster"),
    ],
)
@pytest.mark.parametrize("main", [compare_main, reproduce_main])
def test_cli_refuses_a_cluster_it_cannot_use_before_any_work(main, arguments, message, capsys, monkeypatch):
    def no_work(*args, **kwargs):
        raise AssertionError("a task was run")

    for module in (compare_module, fig1):
        monkeypatch.setattr(module, "run_tasks", no_work)
    monkeypatch.setattr(ray, "init", no_work)
    command = ["--env", "sb3_wp/QuadraticBowl-v0", "--budget", "100"] if main is compare_main else ["fig1a", "--quick"]
    with pytest.raises(SystemExit) as exit_info:
        main([*command, *arguments])
    assert exit_info.value.code == 2
    error = capsys.readouterr().err
    assert message in error and error.count("\n") == 1


def test_the_library_refuses_a_cluster_it_cannot_use_before_any_work(monkeypatch):
    monkeypatch.setattr(ray, "init", lambda *args, **kwargs: pytest.fail("Ray was started"))
    with pytest.raises(ValueError, match=r"cluster must be 'local', 'auto' or HOST:PORT .*got 'ray://head:10001'"):
        run_tasks(fig1a_task, BOWL_TASKS, workers=1, desc="test", cluster="ray://head:10001")
    with pytest.raises(ValueError, match=r"workers=4 with cluster='head:6379'"):
        run_tasks(fig1a_task, BOWL_TASKS, workers=4, desc="test", cluster="head:6379")
    with pytest.raises(ValueError, match=r"evaluator='ray' with a cluster"):
        RunOptions(evaluator="ray", cluster="auto")
    with pytest.raises(ValueError, match="cluster must be"):
        RunOptions(cluster=6379)
    check_cluster(None, workers=4, evaluator="ray")  # without a cluster these are --workers' own business
    monkeypatch.setattr(figures.importlib.util, "find_spec", lambda name: None)
    with pytest.raises(ImportError, match=r"cluster='local' needs Ray, which is not installed: pip install"):
        RunOptions(cluster="local")
