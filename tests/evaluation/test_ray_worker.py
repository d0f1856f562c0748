"""What a Ray worker does, run in this process without a cluster: each job a naive episode from its seed, the
seeded candidates rebuilt from its own table, failures named by job, the envs it builds, and the groups it relays."""

import functools
import math
import os
import pickle
import types

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium.envs.mujoco.hopper_v5 import HopperEnv
from ray.exceptions import ActorDiedError
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

from sb3_wp import WeightPerturbation
from sb3_wp.envs import RolloutVecEnv
from sb3_wp.evaluation import OpenLoopEvaluator, VecEnvEvaluator, ray_workers
from sb3_wp.evaluation.base import queue_clock, sample_candidates
from sb3_wp.evaluation.ray_workers import (
    EvaluationWorker,
    WorkerCall,
    _check_int,
    _describe,
    _factory_from_spec,
    _JobFailure,
    _WorkerFailure,
    batch_vec_env,
    gym_vec_env,
    job_seeds,
    worker_groups,
)
from sb3_wp.rng import NoiseTable, TorchRNG

HOPPER = "Hopper-v5"
#: Short episodes that end early at different steps under random linear policies.
HOPPER_KWARGS = {"max_episode_steps": 60}
N_JOBS = 7
TABLE_SIZE = 1 << 12


@functools.cache
def hopper_policy() -> tuple[type, dict]:
    model = WeightPerturbation("LinearPolicy", make_vec_env(HOPPER, n_envs=1, env_kwargs=HOPPER_KWARGS), seed=0)
    return type(model.policy), model.policy._get_constructor_parameters()


def worker(n_envs: int, env_id=HOPPER, env_kwargs=HOPPER_KWARGS, noise=None) -> EvaluationWorker:
    policy_class, parameters = hopper_policy()
    noise = np.zeros(TABLE_SIZE, dtype=np.float32) if noise is None else noise
    return EvaluationWorker(functools.partial(gym_vec_env, env_id, env_kwargs), n_envs, policy_class, parameters, noise)


def random_candidates(n_candidates: int = N_JOBS, scale: float = 0.5) -> np.ndarray:
    policy_class, parameters = hopper_policy()
    n_params = policy_class(**parameters).n_params
    return np.random.default_rng(1).normal(0.0, scale, (n_candidates, n_params))


def naive_episode(candidate: np.ndarray, seed: int) -> tuple[float, int, dict, np.ndarray]:
    """One episode of SB3's ``predict`` under ``candidate``, from a fresh env reset with ``seed``."""
    policy_class, parameters = hopper_policy()
    policy = policy_class(**parameters)
    policy.set_flat_parameters(th.as_tensor(candidate))
    env = Monitor(gym.make(HOPPER, **HOPPER_KWARGS))
    obs, _ = env.reset(seed=int(seed))
    total, length, done = 0.0, 0, False
    while not done:
        action, _ = policy.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = env.step(action)
        total, length, done = total + float(reward), length + 1, terminated or truncated
    return total, length, info, obs


@pytest.mark.parametrize("n_envs", [1, 3])
def test_every_job_is_the_naive_episode_of_its_candidate_from_its_seed(n_envs):
    candidates = random_candidates()
    seeds = job_seeds(11, N_JOBS)
    result = worker(n_envs).run(candidates, seeds, 5)
    expected = [naive_episode(candidate, seed) for candidate, seed in zip(candidates, seeds)]
    lengths = np.array([length for _, length, _, _ in expected])
    assert len(set(lengths.tolist())) > 2  # early ends at different steps: the queue really hands jobs out
    np.testing.assert_array_equal(result.episode_lengths, lengths)
    # The VecEnv hands rewards over in float32.
    np.testing.assert_allclose(result.episode_returns, [total for total, _, _, _ in expected], rtol=1e-6)
    assert [info["episode"]["l"] for info in result.infos] == lengths.tolist()
    assert [info["episode"]["r"] for info in result.infos] == [info["episode"]["r"] for _, _, info, _ in expected]
    np.testing.assert_allclose(result.final_observations, [obs for _, _, _, obs in expected], rtol=1e-9)
    clock = queue_clock(lengths, n_envs, count_idle=True)
    np.testing.assert_array_equal(result.clock.step_counts, clock.step_counts)
    np.testing.assert_array_equal(result.clock.end_steps, clock.end_steps)
    np.testing.assert_array_equal(result.clock.env_indices, clock.env_indices)
    assert result.clock.n_envs == n_envs


def test_seeded_jobs_run_the_candidates_rebuilt_from_the_workers_own_table():
    table = NoiseTable(TABLE_SIZE, seed=3)
    policy_class, parameters = hopper_policy()
    policy = policy_class(**parameters)
    weights = th.as_tensor(random_candidates(1, 0.2)[0])
    distribution = WeightPerturbation("LinearPolicy", make_vec_env(HOPPER, n_envs=1), seed=0).distribution
    distribution.setup(policy.n_params)
    candidates = sample_candidates(distribution, weights, 3, True, True, TorchRNG(0), table)
    indices = np.array([6, 0, 2, 5])
    seeds = job_seeds(4, len(indices))
    # The driver's vectors, from its own copy of the same numbers.
    expected = worker(2).run(candidates.vectors(indices).numpy(), seeds, 9)
    seeded = worker(2, noise=table.noise.copy()).run_seeded(candidates.with_table(None), indices, seeds, 9)
    np.testing.assert_array_equal(seeded.episode_returns, expected.episode_returns)
    np.testing.assert_array_equal(seeded.episode_lengths, expected.episode_lengths)
    other_table = worker(2, noise=NoiseTable(TABLE_SIZE, seed=4).noise).run_seeded(
        candidates.with_table(None), indices, seeds, 9
    )
    assert not np.array_equal(other_table.episode_returns, expected.episode_returns)


def test_a_seeded_runs_time_includes_rebuilding_its_candidates(monkeypatch):
    table = NoiseTable(TABLE_SIZE, seed=3)
    policy_class, parameters = hopper_policy()
    weights = th.zeros(policy_class(**parameters).n_params, dtype=th.float64)
    distribution = WeightPerturbation("LinearPolicy", make_vec_env(HOPPER, n_envs=1), seed=0).distribution
    distribution.setup(len(weights))
    candidates = sample_candidates(distribution, weights, 1, True, False, TorchRNG(0), table)
    seeded_worker = worker(1, noise=table.noise)
    # A clock that reads 1000 at the start, 1010 in the rebuild, 1015 and 1040 around the episodes, 1100 at the end.
    readings = iter([1000.0, 1010.0, 1015.0, 1040.0, 1100.0])
    monkeypatch.setattr(ray_workers, "time", types.SimpleNamespace(perf_counter=lambda: next(readings)))
    original = type(candidates).vectors

    def timed_vectors(self, indices=None):
        next(readings)  # the rebuild's own reading: 10
        return original(self, indices)

    monkeypatch.setattr(type(candidates), "vectors", timed_vectors)
    result = seeded_worker.run_seeded(candidates.with_table(None), np.array([0, 1]), job_seeds(0, 2), 0)
    assert result.seconds == 100.0
    readings = iter([2000.0, 2025.0])
    assert seeded_worker.run(np.zeros((1, len(weights))), job_seeds(0, 1), 0).seconds == 25.0


class RecordsResets(gym.Wrapper):
    """Keeps the seed and options of every reset."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.resets: list[tuple] = []

    def reset(self, *, seed=None, options=None):
        self.resets.append((seed, options))
        return super().reset(seed=seed, options=options)


def recorded_hopper() -> gym.Env:
    return RecordsResets(gym.make(HOPPER, **HOPPER_KWARGS))


def test_sub_envs_left_idle_start_from_the_vec_envs_seed_and_jobs_from_their_own():
    policy_class, parameters = hopper_policy()
    table = NoiseTable(TABLE_SIZE, seed=3)
    distribution = WeightPerturbation("LinearPolicy", make_vec_env(HOPPER, n_envs=1), seed=0).distribution
    distribution.setup(policy_class(**parameters).n_params)
    weights = th.zeros(policy_class(**parameters).n_params, dtype=th.float64)
    candidates = sample_candidates(distribution, weights, 1, True, False, TorchRNG(0), table).with_table(None)
    seeds = job_seeds(1, 2)
    runs = {
        "vectors": lambda worker: worker.run(random_candidates(2), seeds, 40),
        "seeded": lambda worker: worker.run_seeded(candidates, np.array([0, 1]), seeds, 40),
    }
    for run in runs.values():
        idle = EvaluationWorker(
            functools.partial(gym_vec_env, recorded_hopper, None), 3, policy_class, parameters, table.noise
        )
        run(idle)
        resets = [sub_env.env.env.resets for sub_env in idle.env.envs]
        # Sub-envs 0 and 1 are reset as the VecEnv starts (seeds 40 and 41), then with their jobs' seeds; sub-env 2
        # has no job and keeps the VecEnv's seed 42.
        assert [sub_env_resets[0] for sub_env_resets in resets] == [(40, None), (41, None), (42, None)]
        assert [sub_env_resets[1][0] for sub_env_resets in resets[:2]] == seeds.tolist()


class FailsOn(gym.Wrapper):
    """Raises in ``reset`` for the seed ``reset_seed``, and in ``step`` on a non-finite action."""

    def __init__(self, env: gym.Env, reset_seed: int) -> None:
        super().__init__(env)
        self.reset_seed = reset_seed

    def reset(self, *, seed=None, options=None):
        if seed == self.reset_seed:
            raise RuntimeError(f"cannot reset   with\nseed {seed}")
        return super().reset(seed=seed, options=options)

    def step(self, action):
        if not np.all(np.isfinite(action)):
            raise ValueError("non-finite action")
        return super().step(action)


def failing_hopper(reset_seed: int = -1) -> gym.Env:
    return FailsOn(gym.make(HOPPER, **HOPPER_KWARGS), reset_seed)


def test_an_env_error_names_the_workers_job_whose_episode_raised():
    candidates = random_candidates(5)
    candidates[3] = np.nan
    seeds = job_seeds(2, 5)
    with pytest.raises(_JobFailure) as failure:
        worker(2, env_id=failing_hopper, env_kwargs=None).run(candidates, seeds, 0)
    assert (failure.value.job, failure.value.message) == (3, "ValueError: non-finite action")
    # A job reset with the failing seed, handed out by the queue after the first two.
    with pytest.raises(_JobFailure) as failure:
        worker(2, env_id=failing_hopper, env_kwargs={"reset_seed": int(seeds[4])}).run(random_candidates(5), seeds, 0)
    assert (failure.value.job, failure.value.message) == (4, f"RuntimeError: cannot reset with seed {seeds[4]}")


def test_an_error_outside_any_episode_names_no_job():
    with pytest.raises(_JobFailure) as failure:
        worker(2).run(random_candidates(3), job_seeds(0, 2), 0)  # a seed short: the third job has none
    assert failure.value.job is None and failure.value.message.startswith("IndexError: ")


def test_a_worker_takes_the_open_loop_path_where_it_applies_and_names_its_process():
    assert isinstance(worker(1).evaluator, VecEnvEvaluator)
    env = make_vec_env("sb3_wp/FlappingPlate-v0", n_envs=1)
    model = WeightPerturbation("SplinePolicy", env, seed=0)
    plate = EvaluationWorker(
        functools.partial(gym_vec_env, "sb3_wp/FlappingPlate-v0", None),
        2,
        type(model.policy),
        model.policy._get_constructor_parameters(),
        np.zeros(TABLE_SIZE, dtype=np.float32),
    )
    assert isinstance(plate.evaluator, OpenLoopEvaluator)
    assert plate.env.num_envs == 2 and plate.pid() == os.getpid()


def test_a_workers_batch_env_has_the_training_envs_constructor_arguments_and_writes_no_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    env = batch_vec_env("sb3_wp/CartPoleSwingUp-v0", 2, 120, {"force_limit": 50.0}, ("is_success",), 3)
    assert isinstance(env, VecMonitor) and isinstance(env.venv, RolloutVecEnv)
    batch = env.venv
    assert (batch.env_id, batch.num_envs, batch.n_threads, batch.max_episode_steps, batch.env_kwargs) == (
        "sb3_wp/CartPoleSwingUp-v0",
        3,
        2,
        120,
        {"force_limit": 50.0},
    )
    assert env.info_keywords == ("is_success",) and env.results_writer is None
    env.reset()
    env.step(np.zeros((3, 1)))
    assert list(tmp_path.iterdir()) == []


class Unrecorded(gym.Wrapper):
    """A wrapper that does not record its constructor arguments: its spec cannot rebuild it."""


def test_the_workers_rebuild_a_gym_env_from_its_spec_without_the_monitor():
    env = make_vec_env(HOPPER, n_envs=2, wrapper_class=gym.wrappers.ClipAction, env_kwargs=HOPPER_KWARGS)
    rebuilt = _factory_from_spec(env)()
    assert not isinstance(rebuilt, Monitor)
    assert rebuilt.spec.id == HOPPER and rebuilt.spec.max_episode_steps == 60
    assert [wrapper.name for wrapper in rebuilt.spec.additional_wrappers] == ["ClipAction"]
    with pytest.raises(ValueError) as error:
        _factory_from_spec(make_vec_env(HOPPER, n_envs=1, wrapper_class=Unrecorded))
    assert str(error.value) == (
        "RayEvaluator cannot rebuild the env's wrappers ['Unrecorded'] from its spec: "
        "pass evaluator_kwargs=dict(env_id=<a picklable factory>)"
    )
    with pytest.raises(ValueError) as error:
        _factory_from_spec(DummyVecEnv([HopperEnv]))
    assert str(error.value) == (
        "RayEvaluator rebuilds the envs on its workers from their gymnasium spec, and this env has none: "
        "pass evaluator_kwargs=dict(env_id=<a picklable factory>)"
    )


def test_a_workers_gym_envs_name_the_seed_of_a_failing_episode():
    env = gym_vec_env(failing_hopper, {"reset_seed": 7}, 2)
    assert env.num_envs == 2
    for sub_env in env.envs:
        assert isinstance(sub_env, ray_workers._EpisodeLabel) and isinstance(sub_env.env, Monitor)
        assert sub_env.episode_seed is None  # before any reset: no job's episode
    with pytest.raises(ray_workers._EpisodeFailure) as failure:
        env.env_method("reset", seed=7, indices=1)
    assert failure.value.seed == 7 and failure.value.message == "RuntimeError: cannot reset with seed 7"


@pytest.mark.parametrize("value", [0, -1, 1.5, True, "2", None])
def test_counts_are_integers_at_least_their_minimum(value):
    with pytest.raises(ValueError, match=f"^num_workers must be an integer >= 1, got {value!r}$"):
        _check_int("num_workers", value, 1)
    for accepted in (1, np.int64(3)):
        _check_int("num_workers", accepted, 1)
    _check_int("max_restarts", 0, 0)


def test_errors_are_described_by_type_and_their_message_on_one_line():
    assert _describe(ValueError("a\n  b  c")) == "ValueError: a b c"
    assert _describe(KeyboardInterrupt()) == "KeyboardInterrupt"


def test_an_episodes_label_passes_the_reset_options_through():
    label = ray_workers._EpisodeLabel(recorded_hopper())
    label.reset(seed=3, options={"any": 1})
    assert label.env.resets == [(3, {"any": 1})] and label.episode_seed == 3


@pytest.mark.parametrize(
    "failure, fields",
    [(ray_workers._EpisodeFailure(12, "ValueError: x"), ("seed", 12)), (_JobFailure(4, "ValueError: x"), ("job", 4))],
)
def test_failures_keep_their_fields_across_processes(failure, fields):
    copy = pickle.loads(pickle.dumps(failure))  # as Ray sends a worker's exception to the driver
    name, value = fields
    assert (getattr(copy, name), copy.message, copy.args) == (value, "ValueError: x", (value, "ValueError: x"))


@pytest.mark.parametrize("n_workers", range(1, 21))
def test_the_groups_are_contiguous_and_about_the_square_root_of_the_workers(n_workers):
    groups = worker_groups(n_workers)
    size = math.ceil(math.sqrt(n_workers))
    assert [index for group in groups for index in group] == list(range(n_workers))  # each once, in order
    assert all(group.step == 1 for group in groups)
    assert len(groups) == math.ceil(n_workers / size)  # the driver's calls
    assert max(len(group) for group in groups) == size  # a relay's calls: one fewer
    if n_workers == 1:
        assert groups == [range(0, 1)]


def test_a_relay_without_members_returns_its_own_result_alone():
    candidates, seeds = random_candidates(3), job_seeds(2, 3)
    relayed = worker(2).relay(WorkerCall("run", (candidates, seeds, 5)), [])
    (result,) = relayed.results
    np.testing.assert_array_equal(result.episode_returns, worker(2).run(candidates, seeds, 5).episode_returns)
    assert relayed.seconds >= 0.0


def test_a_relay_names_its_own_failure_at_position_0():
    candidates = random_candidates(3)
    candidates[1] = np.nan
    call = WorkerCall("run", (candidates, job_seeds(2, 3), 5))
    with pytest.raises(_WorkerFailure) as failure:
        worker(2, env_id=failing_hopper, env_kwargs=None).relay(call, [])
    assert (failure.value.position, failure.value.kind, failure.value.job) == (0, "jobs", 1)
    assert failure.value.message == "ValueError: non-finite action"


@pytest.mark.parametrize(
    "failure, expected",
    [
        (_WorkerFailure(2, "jobs", 1, "ValueError: x"), "W failed on candidate 1 (episode 2): ValueError: x"),
        (
            _WorkerFailure(2, "jobs", None, "ValueError: x"),
            "W failed on its jobs 6..8 (candidates [0, 1, 2]): ValueError: x",
        ),
        (_WorkerFailure(2, "error", None, "KeyError: 'k'"), "W: KeyError: 'k'"),
        (
            _WorkerFailure(2, "died", None, "ActorDiedError: gone"),
            "W died and could not be restarted: ActorDiedError: gone",
        ),
    ],
    ids=["a job", "its jobs", "outside its jobs", "died"],
)
def test_a_workers_failure_is_described_by_its_jobs_in_the_update(failure, expected):
    # The worker's jobs 6-8 of an update of 3 candidates: the third episode of each.
    assert failure.describe("W", np.arange(6, 9), 3) == expected
    copy = pickle.loads(pickle.dumps(failure))  # as Ray sends a relay's exception to the driver
    assert (copy.position, copy.kind, copy.job, copy.message) == (2, failure.kind, failure.job, failure.message)


def test_a_failure_is_classified_by_what_the_worker_raised():
    assert vars(_WorkerFailure.of(3, _JobFailure(4, "ValueError: x"))) == {
        "position": 3,
        "kind": "jobs",
        "job": 4,
        "message": "ValueError: x",
    }
    assert vars(_WorkerFailure.of(1, KeyError("k"))) == {
        "position": 1,
        "kind": "error",
        "job": None,
        "message": "KeyError: 'k'",
    }
    died = _WorkerFailure.of(2, ActorDiedError())
    assert (died.position, died.kind, died.job) == (2, "died", None) and died.message.startswith("ActorDiedError: ")
