"""The Ray back-end: the local loop's weights over the same (seeded) candidates, the same on any worker layout,
faults, save/load, zoo, no Ray."""

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import warnings
from functools import cache
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import ray
import torch as th
import yaml
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

from experiments import compare as compare_module
from experiments import fig4 as fig4_module
from experiments.compare import main as compare_main
from experiments.plate import PLATE_CONFIG
from experiments.reproduce import main as reproduce_main
from experiments.swingup import ENV_KEYS, SWINGUP_CONFIG
from sb3_wp import WeightPerturbation
from sb3_wp.envs import RolloutVecEnv
from sb3_wp.evaluation import VecEnvEvaluator, ray_workers
from sb3_wp.evaluation.base import DenseCandidates, SeededCandidates, sample_candidates
from sb3_wp.evaluation.ray_workers import EvaluationError, RayEvaluator, WorkerCall, job_seeds
from sb3_wp.rng import NoiseTable, TorchRNG
from sb3_wp.zoo import train

# The workers unpickle this module's env factories; they cannot import it by name.
ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])

CARTPOLE = "sb3_wp/CartPoleSwingUp-v0"
EPISODE_STEPS = 200  # the cart-pole's TimeLimit; it has no termination
N_PERTURBATIONS = 4  # 5 candidates with the value baseline
STEPS_PER_UPDATE = (N_PERTURBATIONS + 1) * EPISODE_STEPS
#: Random initial states: the episodes then depend on their seeds.
STOCHASTIC = {"reset_noise_scale": 0.1}


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    # Logical CPUs: the tests' single-CPU workers fit on this 2-core machine.
    ray.init(num_cpus=8, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def cartpole_model(
    evaluator=None, env_kwargs=None, n_envs=5, seed=0, env=None, **evaluator_kwargs
) -> WeightPerturbation:
    config = {key: value for key, value in SWINGUP_CONFIG.items() if key not in ENV_KEYS}
    if env is None:
        env = make_vec_env(CARTPOLE, n_envs=n_envs, seed=seed, env_kwargs=env_kwargs)
    return WeightPerturbation(
        env=env,
        seed=seed,
        evaluator=evaluator,
        evaluator_kwargs=evaluator_kwargs or None,
        **{**config, "n_perturbations": N_PERTURBATIONS},
    )


def trained(model: WeightPerturbation, n_updates: int = 2, **learn_kwargs) -> th.Tensor:
    model.learn(n_updates * STEPS_PER_UPDATE, **learn_kwargs)
    assert model._n_updates == n_updates
    return model.policy.flat_parameters()


@cache
def stochastic_reference(n_updates: int = 2) -> th.Tensor:
    """Weights after ``n_updates`` on the stochastic cart-pole, one Ray worker with one env."""
    return trained(cartpole_model("ray", STOCHASTIC, num_workers=1, envs_per_worker=1), n_updates)


@pytest.fixture
def seeded_local_loop(monkeypatch):
    """The local loop draws its candidates from the Ray evaluator's noise table (one seed per update)."""
    monkeypatch.setattr(VecEnvEvaluator, "noise_table", noise_table())


@cache
def noise_table() -> NoiseTable:
    """The table of a RayEvaluator's default ``noise_table_size``."""
    return NoiseTable()


def test_ray_equals_the_local_loop_over_the_same_seeded_candidates(monkeypatch):
    ray_model = cartpole_model("ray", num_workers=2, envs_per_worker=2)
    ray_weights = trained(ray_model)
    drawn = trained(cartpole_model())
    monkeypatch.setattr(VecEnvEvaluator, "noise_table", noise_table())
    local = cartpole_model()
    assert th.equal(ray_weights, trained(local))
    assert isinstance(local.evaluator, VecEnvEvaluator) and isinstance(ray_model.evaluator, RayEvaluator)
    # The local loop's own draws are other candidates: the seeds, not the vectors, reach the workers.
    assert not th.equal(ray_weights, drawn)


@pytest.mark.parametrize("noise, noise_kwargs", [("shell", {}), ("reshaped", {"start_after": 1})])
def test_every_distribution_with_antithetic_pairs_gives_the_seeded_local_weights(
    noise, noise_kwargs, seeded_local_loop
):
    config = {key: value for key, value in SWINGUP_CONFIG.items() if key not in ENV_KEYS}
    # 9 candidates (4 pairs and the value baseline) on 3 sub-envs fill every vector step, locally and on Ray.
    config.update(noise=noise, noise_kwargs={"sigma": 0.2, **noise_kwargs}, antithetic=True, n_top=3)

    def weights(evaluator=None, **evaluator_kwargs) -> th.Tensor:
        env = make_vec_env(CARTPOLE, n_envs=3, seed=0)
        model = WeightPerturbation(
            env=env, seed=0, evaluator=evaluator, evaluator_kwargs=evaluator_kwargs or None,
            **{**config, "n_perturbations": N_PERTURBATIONS},
        )  # fmt: skip
        model.learn(3 * (2 * N_PERTURBATIONS + 1) * EPISODE_STEPS)
        assert model._n_updates == 3
        return model.policy.flat_parameters()

    local = weights()
    assert th.equal(weights("ray", num_workers=3, envs_per_worker=1), local)
    assert th.equal(weights("ray", num_workers=1), local)


@pytest.mark.parametrize("num_workers", [1, 2])
def test_ray_rebuilds_the_batch_env_and_equals_the_local_loop(num_workers, seeded_local_loop):
    # Constructor arguments other than the defaults, so that a worker env built without them shows in the weights.
    episode_steps, env_kwargs = 120, {"force_limit": 50.0}

    def batch_env() -> VecMonitor:
        env = RolloutVecEnv(CARTPOLE, 5, max_episode_steps=episode_steps, env_kwargs=env_kwargs)
        env.seed(0)
        return VecMonitor(env, info_keywords=("is_success",))

    local = cartpole_model(env=batch_env())
    ray_model = cartpole_model("ray", env=batch_env(), num_workers=num_workers)
    n_updates = 3
    for model in (local, ray_model):
        model.learn(n_updates * (N_PERTURBATIONS + 1) * episode_steps)
        assert model._n_updates == n_updates
    assert th.equal(ray_model.policy.flat_parameters(), local.policy.flat_parameters())
    assert isinstance(local.evaluator, VecEnvEvaluator) and isinstance(ray_model.evaluator, RayEvaluator)

    def worker_env(worker) -> tuple:
        env = worker.env
        return (
            type(env),
            env.info_keywords,
            type(env.venv),
            env.venv.env_id,
            env.venv.max_episode_steps,
            env.venv.env_kwargs,
        )

    described = ray.get([worker.__ray_call__.remote(worker_env) for worker in ray_model.evaluator.workers])
    assert (
        described == [(VecMonitor, ("is_success",), RolloutVecEnv, CARTPOLE, episode_steps, env_kwargs)] * num_workers
    )


@pytest.mark.parametrize("num_workers, envs_per_worker, members", [(2, 3, [1]), (4, 1, [1, 1]), (5, 1, [2, 1])])
def test_worker_layouts_give_the_same_weights_on_the_stochastic_cartpole(num_workers, envs_per_worker, members):
    model = cartpole_model("ray", STOCHASTIC, num_workers=num_workers, envs_per_worker=envs_per_worker)
    weights = trained(model)
    assert th.equal(weights, stochastic_reference())
    # One driver call per group, its relay passing the calls on to the group's other members.
    assert [relay["members"] for relay in model.evaluator.last_timings["relays"]] == members
    # Not a property of the policy alone: the random starts matter, so the seeds are really used.
    assert not th.equal(weights, trained(cartpole_model(env_kwargs=STOCHASTIC)))


def test_worker_layouts_give_the_same_weights_on_the_noisy_plate():
    """The open-loop fast path on the workers, with the plate's measurement noise and random initial spins."""
    config = {key: value for key, value in PLATE_CONFIG.items() if key not in ENV_KEYS}

    def weights(evaluator=None, **evaluator_kwargs) -> th.Tensor:
        env = make_vec_env("sb3_wp/FlappingPlate-v0", n_envs=1, seed=0)
        model = WeightPerturbation(
            env=env, seed=0, evaluator=evaluator, evaluator_kwargs=evaluator_kwargs or None, **config
        )
        model.learn(3 * 5 * 600)
        return model.policy.flat_parameters()

    one = weights("ray", num_workers=1)
    assert th.equal(weights("ray", num_workers=2), one)
    assert not th.equal(weights(), one)


class SlowSteps(gym.Wrapper):
    """Sleeps at every step, so that an update lasts long enough to kill a worker in the middle of it."""

    def step(self, action):
        time.sleep(0.001)
        return super().step(action)


class NonFiniteActionError(gym.Wrapper):
    def step(self, action):
        if not np.all(np.isfinite(action)):
            raise ValueError(f"non-finite action {action}")
        return super().step(action)


def checked_slow_cartpole() -> gym.Env:
    return NonFiniteActionError(SlowSteps(gym.make(CARTPOLE, **STOCHASTIC)))


@pytest.fixture(scope="module")
def two_workers():
    """2 workers with 2 envs each, one group, shared by the tests below (starting workers takes seconds)."""
    model = cartpole_model()
    evaluator = RayEvaluator(model.env, model.policy, num_workers=2, envs_per_worker=2, env_id=checked_slow_cartpole)
    yield evaluator
    evaluator.close()


@pytest.fixture
def four_workers():
    """4 workers with 1 env each: two groups, workers 0-1 and 2-3, relayed by workers 0 and 2."""
    model = cartpole_model()
    evaluator = RayEvaluator(model.env, model.policy, num_workers=4, envs_per_worker=1, env_id=checked_slow_cartpole)
    assert evaluator.groups == [range(0, 2), range(2, 4)]
    yield evaluator
    evaluator.close()


def shared_model(evaluator: RayEvaluator) -> WeightPerturbation:
    model = cartpole_model("ray", STOCHASTIC)
    model.evaluator = evaluator
    return model


class KillWorkerDuringUpdate(BaseCallback):
    """At the start of update ``update``, kills worker ``worker``'s process while its jobs are running."""

    def __init__(self, update: int, worker: int, delay: float) -> None:
        super().__init__()
        self.update, self.worker, self.delay = update, worker, delay
        self.killed_pid: int | None = None

    def _on_rollout_start(self) -> None:
        if self.model._n_updates + 1 == self.update:
            self.killed_pid = self.model.evaluator.worker_pids()[self.worker]
            threading.Timer(self.delay, os.kill, (self.killed_pid, signal.SIGKILL)).start()

    def _on_step(self) -> bool:
        return True


@pytest.mark.parametrize(
    "workers, killed",
    [("two_workers", 0), ("two_workers", 1), ("four_workers", 3)],
    ids=["the relay", "its member", "a member of the second group"],
)
def test_a_worker_killed_mid_update_is_replaced_and_the_update_is_the_fault_free_one(workers, killed, request):
    evaluator = request.getfixturevalue(workers)
    model = shared_model(evaluator)
    killer = KillWorkerDuringUpdate(update=2, worker=killed, delay=0.1)
    model.learn(2 * STEPS_PER_UPDATE, callback=killer)
    assert killer.killed_pid is not None and evaluator.worker_pids()[killed] != killer.killed_pid
    assert th.equal(model.policy.flat_parameters(), stochastic_reference())


def test_an_env_error_names_worker_and_candidate_and_the_model_stays_consistent(two_workers, tmp_path):
    model = shared_model(two_workers)
    weights = trained(model, n_updates=1)
    steps = model.num_timesteps
    candidates = weights.repeat(5, 1)
    candidates[3] = float("nan")  # jobs 0-2 run on worker 0, jobs 3-4 on worker 1
    with pytest.raises(EvaluationError, match=r"^Ray worker 1 of 2 failed on candidate 3 \(episode 0\): ValueError"):
        model.evaluate_candidates(candidates)
    assert th.equal(model.policy.flat_parameters(), weights) and model.num_timesteps == steps
    model.save(tmp_path / "model")
    assert th.equal(WeightPerturbation.load(tmp_path / "model").policy.flat_parameters(), weights)
    model.learn(STEPS_PER_UPDATE, reset_num_timesteps=False)  # the workers go on serving
    assert model._n_updates == 2 and th.equal(model.policy.flat_parameters(), stochastic_reference())


def test_an_env_error_on_a_member_of_the_second_group_names_it_and_its_candidate(four_workers):
    model = shared_model(four_workers)
    candidates = model.policy.flat_parameters().repeat(5, 1)
    candidates[4] = float("nan")  # jobs 0-1 on worker 0, then one each: job 4 on worker 3, the second relay's member
    with pytest.raises(EvaluationError, match=r"^Ray worker 3 of 4 failed on candidate 4 \(episode 0\): ValueError"):
        model.evaluate_candidates(candidates)


def always(n_env_steps: int, step_locals: dict) -> bool:
    return True


def test_vectors_of_several_episodes_each_give_the_local_loops_episodes_from_the_job_seeds(two_workers):
    n_params = two_workers.policy.n_params
    candidates = 0.3 * th.randn(3, n_params, generator=th.Generator().manual_seed(0), dtype=two_workers.policy.dtype)
    evaluation = two_workers.evaluate(candidates, 2, always, seed=5)
    local = VecEnvEvaluator(make_vec_env(checked_slow_cartpole, n_envs=2), two_workers.policy)
    expected = local.evaluate(candidates, 2, always, job_seeds=job_seeds(5, 6))
    assert evaluation.episode_returns.shape == (3, 2)
    np.testing.assert_array_equal(evaluation.episode_returns, expected.episode_returns)
    np.testing.assert_array_equal(evaluation.episode_lengths, expected.episode_lengths)
    # Jobs 0-2 and 3-5 on each worker's 2 envs: two rounds of 2 x 200 steps each, idle sub-envs counted.
    assert evaluation.n_steps == 2 * 2 * 2 * EPISODE_STEPS
    assert sorted(two_workers.last_timings) == ["relays", "submit", "wait", "workers"]
    assert len(two_workers.last_timings["workers"]) == 2 and min(two_workers.last_timings["workers"]) > 0
    # One group: worker 0 relays worker 1's call.
    assert [relay["members"] for relay in two_workers.last_timings["relays"]] == [1]


def test_fewer_jobs_than_workers_run_on_the_first_workers_only(two_workers):
    candidate = two_workers.policy.flat_parameters()[None]
    evaluation = two_workers.evaluate(candidate, 1, always, seed=3)
    local = VecEnvEvaluator(make_vec_env(checked_slow_cartpole, n_envs=2), two_workers.policy)
    expected = local.evaluate(candidate, 1, always, job_seeds=job_seeds(3, 1))
    np.testing.assert_array_equal(evaluation.episode_returns, expected.episode_returns)
    # One worker's 2 envs, one of them idle.
    assert evaluation.n_steps == 2 * EPISODE_STEPS and len(two_workers.last_timings["workers"]) == 1


class RecordsResets(gym.Wrapper):
    """Keeps the seed of every reset."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.reset_seeds: list = []

    def reset(self, *, seed=None, options=None):
        self.reset_seeds.append(seed)
        return super().reset(seed=seed, options=options)


def recorded_cartpole() -> gym.Env:
    return RecordsResets(gym.make(CARTPOLE))


@pytest.mark.parametrize("path", ["vectors", "seeded"])
def test_a_workers_idle_sub_env_starts_from_the_seed_of_its_first_job(path):
    model = cartpole_model("ray")
    evaluator = RayEvaluator(model.env, model.policy, num_workers=1, envs_per_worker=2, env_id=recorded_cartpole)
    candidate = model.policy.flat_parameters()[None]
    if path == "vectors":
        evaluator.evaluate(candidate, 1, always, seed=5)
    else:
        model.evaluator = evaluator
        table = evaluator.noise_table
        batch = sample_candidates(model.distribution, candidate[0].double(), 1, False, False, TorchRNG(0), table)
        evaluator.evaluate_batch(batch, 1, always, seed=5)

    def reset_seeds(worker) -> list:
        return [sub_env.env.env.reset_seeds for sub_env in worker.env.envs]

    (seeds,) = ray.get([worker.__ray_call__.remote(reset_seeds) for worker in evaluator.workers])
    first_job = int(job_seeds(5, 1)[0])
    # The VecEnv is seeded with the worker's first job seed (sub-env 0 then resets with it again for its job):
    # sub-env 1, which has no job, starts from that seed + 1. Both reset unseeded when their episodes end.
    assert seeds == [[first_job, first_job, None], [first_job + 1, None]]
    evaluator.close()


def test_seeded_candidates_travel_as_their_seed_and_others_as_vectors(two_workers, monkeypatch):
    model = shared_model(two_workers)
    weights = model.policy.flat_parameters().double()
    seeded = sample_candidates(model.distribution, weights, 1, True, False, TorchRNG(0), two_workers.noise_table)
    dense = DenseCandidates(weights, th.from_numpy(seeded.perturbations(np.arange(2)).numpy()), False)
    expected = two_workers.evaluate(seeded.vectors().to(model.policy.dtype), 1, always, seed=2)
    from_vectors = two_workers.evaluate_batch(dense, 1, always, seed=2)
    assert np.array_equal(from_vectors.episode_returns, expected.episode_returns)

    def built_here(self, indices=None):
        raise AssertionError("the driver built the vectors of seeded candidates")

    # The workers rebuild them in their own processes: here, only the update reads the table.
    monkeypatch.setattr(SeededCandidates, "vectors", built_here)
    evaluation = two_workers.evaluate_batch(seeded, 1, always, seed=2)
    assert np.array_equal(evaluation.episode_returns, expected.episode_returns)


def fails_outside_any_episode(worker, failing_seed, seeds):
    if seeds[0] == failing_seed:
        raise ray_workers._JobFailure(None, "boom")
    return worker.run(np.zeros((len(seeds), worker.policy.n_params)), seeds, 0)


def raises_a_plain_error(worker):
    raise KeyError("not a job's failure")


def test_worker_failures_outside_episodes_name_the_worker_and_its_jobs(two_workers):
    failing_seed = job_seeds(0, 6)[3]  # the first job of worker 1: jobs 3-5, candidates 0-2 of their second episode

    def call(indices, seeds):
        return WorkerCall(fails_outside_any_episode, (failing_seed, seeds))

    with pytest.raises(EvaluationError) as error:
        two_workers._evaluate_jobs(call, 3, 2, always, 0)
    assert str(error.value) == "Ray worker 1 of 2 failed on its jobs 3..5 (candidates [0, 1, 2]): boom"

    def plain(indices, seeds):
        return WorkerCall(raises_a_plain_error, ())

    with pytest.raises(EvaluationError) as error:
        two_workers._evaluate_jobs(plain, 3, 2, always, 0)
    assert str(error.value) == 'Ray worker 0 of 2: KeyError: "not a job\'s failure"'


def test_a_worker_that_dies_without_restarts_left_is_named():
    model = cartpole_model()
    evaluator = RayEvaluator(model.env, model.policy, num_workers=1, max_restarts=0)

    def exits(indices, seeds):
        return WorkerCall(lambda _: os._exit(1), ())

    with pytest.raises(EvaluationError, match=r"^Ray worker 0 of 1 died and could not be restarted: \w+"):
        evaluator._evaluate_jobs(exits, 1, 1, always, 0)
    evaluator.close()


def test_by_default_one_worker_per_cluster_cpu_shares_out_the_envs_and_each_takes_one_cpu(monkeypatch):
    model = cartpole_model(n_envs=5)

    def described(worker) -> tuple:
        return worker.env.num_envs, ray.get_runtime_context().get_assigned_resources()

    # A one-CPU cluster: the default is one worker with all 5 envs.
    monkeypatch.setattr(ray, "cluster_resources", lambda: {"CPU": 1.0})
    alone = RayEvaluator(model.env, model.policy)
    monkeypatch.undo()
    assert ray.get([worker.__ray_call__.remote(described) for worker in alone.workers]) == [(5, {"CPU": 1.0})]
    alone.close()
    shared = RayEvaluator(model.env, model.policy, num_workers=2)
    assert ray.get([worker.__ray_call__.remote(described) for worker in shared.workers]) == [(3, {"CPU": 1.0})] * 2
    shared.close()
    assert shared.num_workers == 0


class Recorder(BaseCallback):
    """
    The job and ``info`` of every episode reported as done, and every update's evaluation; returns False at call
    ``stop_at`` if given.
    """

    def __init__(self, stop_at: int | None = None) -> None:
        super().__init__()
        self.stop_at = stop_at
        self.jobs: list[int] = []
        self.infos: list[dict] = []
        self.evaluations: list = []

    def _on_step(self) -> bool:
        for env_index in np.flatnonzero(self.locals["dones"]):
            self.jobs.append(int(self.locals["jobs"][env_index]))
            self.infos.append(self.locals["infos"][env_index])
        return self.n_calls != self.stop_at

    def _on_rollout_end(self) -> None:
        self.evaluations.append(self.locals["evaluation"])


def test_callbacks_see_one_monitor_episode_per_job_and_num_timesteps_counts_idle_steps(two_workers):
    # Worker 0 runs jobs 0-2 on 2 envs (one idles for an episode), worker 1 jobs 3-4: 6 episodes' steps, on
    # 2 x 2 sub-envs stepped side by side for one episode, then on worker 0's 2 for another.
    model = shared_model(two_workers)
    recorder = Recorder()
    model.learn(1, callback=recorder)
    assert model.num_timesteps == recorder.evaluations[0].n_steps == 6 * EPISODE_STEPS
    assert recorder.n_calls == 2 * EPISODE_STEPS
    assert recorder.jobs == [0, 1, 3, 4, 2]  # in the order their episodes ended
    assert [info["episode"]["l"] for info in recorder.infos] == [EPISODE_STEPS] * 5
    # Monitor rounds its returns to 6 decimals.
    returns = recorder.evaluations[0].episode_returns[recorder.jobs, 0]
    assert [info["episode"]["r"] for info in recorder.infos] == [round(float(r), 6) for r in returns]
    assert [info["r"] for info in model.ep_info_buffer] == [info["episode"]["r"] for info in recorder.infos]


def test_a_callback_returning_false_stops_without_applying_the_update(two_workers):
    model = shared_model(two_workers)
    after_one = trained(model, n_updates=1)
    steps = model.num_timesteps
    model.learn(10 * STEPS_PER_UPDATE, callback=Recorder(stop_at=3), reset_num_timesteps=False)
    assert model._n_updates == 1 and th.equal(model.policy.flat_parameters(), after_one)
    assert model.num_timesteps == steps + 3 * 2 * 2  # 3 vector steps of 2 workers' 2 envs


def test_save_load_and_exact_resume(tmp_path):
    model = cartpole_model("ray", STOCHASTIC, num_workers=1)
    trained(model, n_updates=1)
    model.save(tmp_path / "model")
    loaded = WeightPerturbation.load(tmp_path / "model", env=make_vec_env(CARTPOLE, n_envs=5, env_kwargs=STOCHASTIC))
    assert loaded.evaluator is None and (loaded.evaluator_class, loaded.evaluator_kwargs) == ("ray", {"num_workers": 1})
    loaded.learn(STEPS_PER_UPDATE, reset_num_timesteps=False)
    assert isinstance(loaded.evaluator, RayEvaluator)
    assert th.equal(loaded.policy.flat_parameters(), stochastic_reference())
    # All 5 envs on the one worker by default: no idle steps.
    assert loaded.num_timesteps == 2 * STEPS_PER_UPDATE


def test_zoo_yaml_with_evaluator_ray(tmp_path):
    entry = {
        "n_envs": 5,  # the update seeds depend on n_envs
        "n_timesteps": STEPS_PER_UPDATE,
        **{key: value for key, value in SWINGUP_CONFIG.items() if key not in ENV_KEYS},
        "n_perturbations": N_PERTURBATIONS,
        "env_kwargs": STOCHASTIC,
        "evaluator": "ray",
        "evaluator_kwargs": "dict(num_workers=2)",
    }
    config = tmp_path / "wp.yml"
    config.write_text(yaml.safe_dump({CARTPOLE: entry}))
    code = train(
        ["--env", CARTPOLE, "-conf", str(config), "-f", str(tmp_path / "logs"), "--seed", "0", "--verbose", "0"]
    )
    assert code == 0
    model = WeightPerturbation.load(
        tmp_path / "logs" / "wp" / "sb3_wp-CartPoleSwingUp-v0_1" / "sb3_wp-CartPoleSwingUp-v0.zip"
    )
    assert (model.evaluator_class, model.evaluator_kwargs) == ("ray", {"num_workers": 2})
    # Ray's weights, which differ from the local loop's on this env (test_worker_layouts_...).
    assert th.equal(model.policy.flat_parameters(), stochastic_reference(1))


def test_bad_ray_arguments_fail_before_any_work():
    env = make_vec_env(CARTPOLE, n_envs=2)
    model = cartpole_model()

    def refused(message: str, **kwargs) -> None:
        with pytest.raises(ValueError) as error:
            RayEvaluator(**{"env": env, "policy": model.policy, **kwargs})
        assert str(error.value) == message

    refused("num_workers must be an integer >= 1, got 0", num_workers=0)
    refused(
        "num_workers=64 needs 64 CPUs, the Ray cluster has 8: lower num_workers or add nodes with "
        "`ray start --address ...`",
        num_workers=64,
    )
    wrapper = (
        "RayEvaluator rebuilds the envs on its workers and cannot rebuild the VecEnv wrapper VecNormalize: train on "
        "a plain VecEnv (e.g. without VecNormalize), or on a batch env (RolloutVecEnv) with at most a VecMonitor "
        "over it"
    )
    refused(wrapper, env=VecNormalize(env))
    refused(wrapper, env=VecNormalize(VecMonitor(RolloutVecEnv(CARTPOLE, 2))))
    with pytest.raises(ValueError, match=r"evaluator_kwargs \['n_workers'\] not accepted by RayEvaluator"):
        cartpole_model("ray", n_workers=2)
    with pytest.raises(ValueError, match="evaluator must be one of"):
        cartpole_model("ry")


@pytest.mark.parametrize("answers", [False, True])
def test_address_none_starts_a_local_ray_when_the_ray_start_cluster_is_gone(answers, tmp_path, monkeypatch):
    # The address file `ray start` leaves in Ray's temporary folder, naming a port that accepts connections or not.
    server = socket.create_server(("", 0))
    port = server.getsockname()[1]
    if not answers:
        server.close()
    (tmp_path / "ray").mkdir()
    (tmp_path / "ray" / "ray_current_cluster").write_text(f"127.0.0.1:{port}")
    monkeypatch.setenv("RAY_TMPDIR", str(tmp_path))
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    timeouts = []
    connect = socket.create_connection

    def probe(address, timeout=None):
        timeouts.append(timeout)
        return connect(address, timeout=timeout)

    monkeypatch.setattr(ray_workers.socket, "create_connection", probe)

    class Joined(Exception):
        pass

    addresses = []

    def init(address=None, **kwargs):
        # Stands in for ray.init, which retries a cluster that is gone for minutes: the verdict is the address.
        addresses.append(address)
        raise Joined

    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", init)
    model = cartpole_model()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(Joined):
            RayEvaluator(model.env, model.policy)
    server.close()
    assert timeouts == [ray_workers.ADDRESS_PROBE_SECONDS]  # a cluster gone quiet is not waited for
    stale = [str(warning.message) for warning in caught if "does not answer" in str(warning.message)]
    if answers:
        assert len(addresses) == 1 and addresses[0].endswith(f":{port}") and not stale
    else:
        assert addresses == ["local"] and len(stale) == 1
        assert re.fullmatch(
            rf"the Ray cluster at \S+:{port} \(named by RAY_ADDRESS or by the address file of an earlier "
            r"`ray start`\) does not answer \(.+\): starting a local Ray; `ray stop` removes a stale address file",
            stale[0],
        )


def test_address_none_without_any_cluster_named_is_a_local_ray(tmp_path, monkeypatch):
    monkeypatch.setenv("RAY_TMPDIR", str(tmp_path))  # no address file there
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert ray_workers.default_ray_address() == "local"


def test_without_ray_asking_for_it_fails_at_construction_with_one_line():
    code = (
        "import sys; sys.modules['ray'] = None\n"
        "from sb3_wp import WeightPerturbation\n"
        "WeightPerturbation('LinearPolicy', 'sb3_wp/QuadraticBowl-v0', evaluator='vec_env')\n"
        "try:\n"
        "    WeightPerturbation('LinearPolicy', 'sb3_wp/QuadraticBowl-v0', evaluator='ray')\n"
        "except ImportError as error:\n"
        "    print(error)\n"
    )
    environment = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=environment, check=True)
    assert result.stdout == 'evaluator="ray" needs Ray, which is not installed: pip install "sb3_wp[ray]"\n'


@pytest.mark.parametrize("main", [compare_main, reproduce_main])
def test_evaluator_ray_with_worker_processes_is_refused_in_one_line(main, capsys):
    arguments = ["--env", CARTPOLE] if main is compare_main else ["fig4", "--quick"]
    with pytest.raises(SystemExit) as exit_info:
        main([*arguments, "--evaluator", "ray", "--workers", "2"])
    assert exit_info.value.code == 2
    assert capsys.readouterr().err.endswith(
        "error: --evaluator ray runs each run's candidates in parallel: use it with --workers 1\n"
    )


def test_compare_with_evaluator_ray_on_the_cartpoles_batch_env_gives_the_local_curve(
    tmp_path, monkeypatch, seeded_local_loop
):
    argv = ["--env", CARTPOLE, "--algos", "wp", "--seeds", "1", "--budget", "10100", "--n-evals", "3",
            "--eval-episodes", "1"]  # fmt: skip
    runs = {}
    for evaluator in ("vec_env", "ray"):
        if evaluator == "ray":
            # One worker with all 17 sub-envs: the local loop's layout, so its callbacks see the same env-step counts.
            monkeypatch.setitem(compare_module.VARIANTS, "wp", ("wp", {"evaluator_kwargs": {"num_workers": 1}}))
        assert compare_main([*argv, "--evaluator", evaluator, "--out", str(tmp_path / evaluator)]) == 0
        report = json.loads((tmp_path / evaluator / "compare_sb3_wp-CartPoleSwingUp-v0.json").read_text())
        (runs[evaluator],) = report["runs"]
    for key in ("steps", "returns", "success_rates"):
        assert runs["ray"][key] == runs["vec_env"][key]
    assert runs["ray"]["returns"][-1] != runs["ray"]["returns"][0]


def test_evaluator_reaches_the_runs_of_compare_and_reproduce(monkeypatch):
    class Captured(Exception):
        pass

    captured = {}

    def capture(function, tasks, workers, desc, cache=None, cluster=None, uncached=()):
        assert cache is None and cluster is None  # nothing is kept without --resume, no cluster without --cluster
        captured[desc] = tasks
        raise Captured

    monkeypatch.setattr(compare_module, "run_tasks", capture)
    monkeypatch.setattr(fig4_module, "run_tasks", capture)
    with pytest.raises(Captured):
        compare_main(["--env", CARTPOLE, "--budget", "1000", "--evaluator", "ray"])
    with pytest.raises(Captured):
        reproduce_main(["fig4", "--quick", "--evaluator", "ray"])
    assert sorted(captured) == ["compare sb3_wp/CartPoleSwingUp-v0", "fig4"]
    assert all(task["evaluator"] == "ray" for tasks in captured.values() for task in tasks)
