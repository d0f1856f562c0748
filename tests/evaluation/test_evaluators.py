"""Choosing a candidate evaluator by name, its keyword arguments, per-job seeding and the replay of batched episodes."""

import csv
import importlib
import time

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor, load_results
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

from sb3_wp import WeightPerturbation
from sb3_wp.envs import FlappingPlateEnv, make_batch_vec_env
from sb3_wp.evaluation import (
    EVALUATORS,
    CandidateEvaluator,
    OpenLoopEvaluator,
    VecEnvEvaluator,
    check_evaluator_kwargs,
    make_evaluator,
    resolve_evaluator,
)
from sb3_wp.evaluation.base import EpisodeRecorder, merge_clocks, queue_clock, replay_episodes
from sb3_wp.evaluation.open_loop import find_monitor
from sb3_wp.policies import SplinePolicy, smoothed_square_wave


def test_names_resolve_to_their_classes_and_classes_pass_through():
    assert resolve_evaluator("vec_env") is VecEnvEvaluator
    assert resolve_evaluator("open_loop") is OpenLoopEvaluator

    class Mine(VecEnvEvaluator):
        pass

    assert resolve_evaluator(Mine) is Mine


@pytest.mark.parametrize("evaluator", ["threads", 3, dict, "VEC_ENV"])
def test_anything_else_is_refused_with_the_accepted_values(evaluator):
    message = f"evaluator must be one of {sorted(EVALUATORS)}, a CandidateEvaluator subclass or None, got {evaluator!r}"
    with pytest.raises(ValueError) as error:
        resolve_evaluator(evaluator)
    assert str(error.value) == message


def _failing_import(name):
    real = importlib.import_module

    def import_module(module_name, *args):
        if module_name.startswith("sb3_wp.evaluation."):
            raise ImportError(f"No module named {name!r}", name=name)
        return real(module_name, *args)

    return import_module


def test_a_missing_ray_names_the_extra(monkeypatch):
    monkeypatch.setattr(importlib, "import_module", _failing_import("ray._private"))
    with pytest.raises(ImportError) as error:
        resolve_evaluator("ray")
    assert str(error.value) == 'evaluator="ray" needs Ray, which is not installed: pip install "sb3_wp[ray]"'


@pytest.mark.parametrize(
    "evaluator, missing",
    [
        ("ray", "msgpack"),  # Ray is there, something it needs is not: that error is the real one
        ("ray", "rayleigh"),  # a module whose name only starts like Ray's
        ("open_loop", "ray"),  # only the Ray back-end may miss Ray
    ],
)
def test_other_import_errors_are_raised_as_they_are(monkeypatch, evaluator, missing):
    monkeypatch.setattr(importlib, "import_module", _failing_import(missing))
    with pytest.raises(ImportError) as error:
        resolve_evaluator(evaluator)
    assert error.value.name == missing and "sb3_wp[ray]" not in str(error.value)


def test_unknown_evaluator_kwargs_are_named_with_the_accepted_ones():
    class Plain(CandidateEvaluator):
        def evaluate(self, candidates, n_episodes, on_step, seed=None):
            raise NotImplementedError

    class Tunable(Plain):
        def __init__(self, env, policy, threads: int = 1, batch: int = 2):
            super().__init__(env, policy)

    check_evaluator_kwargs(Tunable, {"threads": 2})
    with pytest.raises(ValueError) as error:
        check_evaluator_kwargs(Tunable, {"threads": 2, "workers": 4, "policy": None})
    assert str(error.value) == (
        "evaluator_kwargs ['policy', 'workers'] not accepted by Tunable; accepted: ['batch', 'threads']"
    )
    with pytest.raises(ValueError) as error:
        check_evaluator_kwargs(Plain, {"self": 1})
    assert str(error.value) == "evaluator_kwargs ['self'] not accepted by Plain; accepted: none"


def test_each_job_plays_the_episode_of_its_own_seed_on_any_sub_env():
    # Pendulum starts at a random angle: job j must play the episode of reset(seed=job_seeds[j]), whichever
    # sub-env takes it and whatever that sub-env ran before.
    n_candidates, n_episodes = 3, 2
    job_seeds = [11, 12, 13, 14, 15, 16]
    model = WeightPerturbation("LinearPolicy", make_vec_env("Pendulum-v1", n_envs=1), seed=0)
    generator = th.Generator().manual_seed(0)
    candidates = th.randn(n_candidates, model.policy.n_params, generator=generator, dtype=th.float64)

    expected = np.zeros((n_candidates, n_episodes))
    single = gym.make("Pendulum-v1")
    for job, seed in enumerate(job_seeds):
        candidate = candidates[job % n_candidates]
        obs, _ = single.reset(seed=seed)
        done = False
        while not done:
            action = model.policy.batched_actions(obs[None], candidate[None])[0]
            obs, reward, terminated, truncated, _ = single.step(action)
            expected[job % n_candidates, job // n_candidates] += reward
            done = terminated or truncated

    for n_envs in (1, 4):
        evaluator = VecEnvEvaluator(make_vec_env("Pendulum-v1", n_envs=n_envs, seed=99), model.policy)
        evaluation = evaluator.evaluate(candidates, n_episodes, lambda n, step_locals: True, job_seeds=job_seeds)
        np.testing.assert_allclose(evaluation.episode_returns, expected, rtol=1e-5)


DRIFT_ENV = "tests/Drift-v0"  # tests/conftest.py registers it


class StepLog:
    """A hook that keeps every call: env steps, ``jobs``, ``dones``, ``rewards`` and ``infos``."""

    def __init__(self, stop_at: int | None = None) -> None:
        self.stop_at = stop_at
        self.counts, self.jobs, self.dones, self.rewards, self.infos = [], [], [], [], []

    def __call__(self, n_env_steps, step_locals) -> bool:
        self.counts.append(n_env_steps)
        self.jobs.append(step_locals["jobs"].copy())
        self.dones.append(step_locals["dones"].copy())
        self.rewards.append(np.array(step_locals["rewards"], dtype=np.float64))
        self.infos.append(step_locals["infos"])
        return len(self.counts) != self.stop_at


@pytest.fixture(scope="module")
def drift_run():
    """The VecEnv loop on DriftEnv, whose episodes end when |x| > 2: sub-envs finish out of step, some idle."""
    n_candidates, n_episodes, n_envs = 5, 2, 3
    env = make_vec_env(DRIFT_ENV, n_envs=n_envs)
    model = WeightPerturbation("LinearPolicy", env, seed=0)
    candidates = 0.8 * th.randn(n_candidates, model.policy.n_params, generator=th.Generator().manual_seed(2))
    log = StepLog()
    evaluation = VecEnvEvaluator(env, model.policy).evaluate(candidates, n_episodes, log)
    lengths = evaluation.episode_lengths.T.ravel()  # job order
    assert len(np.unique(lengths)) > 1
    jobs = np.stack(log.jobs)
    assert (jobs == -1).any()  # some sub-envs idle
    return log, evaluation, n_envs


def test_the_queue_clock_is_the_clock_of_the_vec_env_loop(drift_run):
    log, evaluation, n_envs = drift_run
    lengths = evaluation.episode_lengths.T.ravel()
    jobs, dones = np.stack(log.jobs), np.stack(log.dones)
    clock = queue_clock(lengths, n_envs, count_idle=True)
    assert clock.step_counts.tolist() == log.counts
    assert clock.n_envs == n_envs and clock.n_steps == evaluation.n_steps
    # Where and when the loop ended each job's episode.
    for job in range(len(lengths)):
        (step,), (env_index,) = np.nonzero((jobs == job) & dones)
        assert (clock.end_steps[job], clock.env_indices[job]) == (step + 1, env_index)
    # Without the idle sub-envs: the sub-envs that ran a job at each step, the episodes' steps in all.
    busy = queue_clock(lengths, n_envs, count_idle=False)
    assert busy.step_counts.tolist() == np.count_nonzero(jobs >= 0, axis=1).tolist()
    assert busy.n_steps == lengths.sum()
    np.testing.assert_array_equal(busy.end_steps, clock.end_steps)


def test_the_recorded_clock_is_the_loops(drift_run):
    _, evaluation, n_envs = drift_run
    env = make_vec_env(DRIFT_ENV, n_envs=n_envs)
    model = WeightPerturbation("LinearPolicy", env, seed=0)
    candidates = 0.8 * th.randn(5, model.policy.n_params, generator=th.Generator().manual_seed(2))
    recorder = EpisodeRecorder(10, env.observation_space.shape)
    VecEnvEvaluator(env, model.policy).evaluate(candidates, 2, recorder)
    clock, expected = recorder.clock(), queue_clock(evaluation.episode_lengths.T.ravel(), n_envs, count_idle=True)
    for field in ("step_counts", "end_steps", "env_indices"):
        np.testing.assert_array_equal(getattr(clock, field), getattr(expected, field))
    assert clock.n_envs == n_envs
    assert [info["episode"]["l"] for info in recorder.infos] == evaluation.episode_lengths.T.ravel().tolist()
    np.testing.assert_array_equal(
        recorder.final_observations, [info["terminal_observation"] for info in recorder.infos]
    )


def test_a_replay_reports_the_loops_steps_and_each_job_once_at_its_last(drift_run):
    log, evaluation, n_envs = drift_run
    lengths, returns = evaluation.episode_lengths.T.ravel(), evaluation.episode_returns.T.ravel()
    jobs, dones = np.stack(log.jobs), np.stack(log.dones)
    job_dones = dones & (jobs >= 0)
    infos = [log.infos[step][env_index] for step, env_index in zip(*np.nonzero(job_dones), strict=True)]
    infos = [infos[order] for order in np.argsort(jobs[job_dones], kind="stable")]  # job order
    final_observations = np.array([info["terminal_observation"] for info in infos])
    replay = StepLog()
    assert replay_episodes(replay, queue_clock(lengths, n_envs, True), returns, infos, final_observations)
    assert replay.counts == log.counts
    np.testing.assert_array_equal(np.stack(replay.jobs), jobs)
    # Each job's episode once, where and when the loop ended it; the idle sub-envs' episodes are not reported.
    np.testing.assert_array_equal(np.stack(replay.dones), job_dones)
    for step, env_index in zip(*np.nonzero(job_dones), strict=True):
        assert replay.infos[step][env_index] is log.infos[step][env_index]
    # The rewards of a job sum to its return, as the loop's do.
    replay_rewards, loop_rewards = np.stack(replay.rewards), np.stack(log.rewards)
    for job in range(len(lengths)):
        running = jobs == job
        assert replay_rewards[running].sum() == pytest.approx(loop_rewards[running].sum(), rel=1e-6)
        assert replay_rewards[running].sum() == returns[job]
    # A hook that says stop is not called again.
    stopped = StepLog(stop_at=4)
    assert not replay_episodes(stopped, queue_clock(lengths, n_envs, True), returns, infos, final_observations)
    assert len(stopped.counts) == 4


def test_clocks_side_by_side_step_as_one_vec_env_with_all_their_sub_envs():
    # Two blocks of 4 equal episodes, each on 2 sub-envs: the loop of 4 sub-envs on the 8 episodes.
    block = queue_clock(np.full(4, 5), 2, count_idle=True)
    merged = merge_clocks([block, block])
    local = queue_clock(np.full(8, 5), 4, count_idle=True)
    np.testing.assert_array_equal(merged.step_counts, local.step_counts)
    assert merged.n_envs == 4 and merged.env_indices.tolist() == [0, 1, 0, 1, 2, 3, 2, 3]
    np.testing.assert_array_equal(np.sort(merged.end_steps), np.sort(local.end_steps))
    # Blocks of different lengths: a step counts the sub-envs of the blocks still running.
    short = queue_clock(np.full(1, 3), 2, count_idle=True)
    merged = merge_clocks([block, short])
    assert merged.step_counts.tolist() == [4] * 3 + [2] * 7 and merged.n_steps == block.n_steps + short.n_steps
    assert merged.env_indices.tolist() == [0, 1, 0, 1, 2] and merged.end_steps.tolist() == [5, 5, 10, 10, 3]


PLATE = "sb3_wp/FlappingPlate-v0"


def _spline_candidates(n: int) -> th.Tensor:
    start = th.tensor(smoothed_square_wave(), dtype=th.float64)
    return start + 0.3 * th.randn(n, len(start), generator=th.Generator().manual_seed(1), dtype=th.float64)


def test_open_loop_episodes_are_booked_into_the_monitor_as_it_books_stepped_ones(tmp_path):
    # A wrapper outside the Monitor must not hide it.
    env = make_vec_env(PLATE, n_envs=1, monitor_dir=str(tmp_path), wrapper_class=gym.wrappers.RecordEpisodeStatistics)
    policy = SplinePolicy(env.observation_space, env.action_space)
    evaluator = OpenLoopEvaluator(env, policy)
    monitor = env.envs[0].env
    assert isinstance(monitor, Monitor) and evaluator._monitor is monitor
    seen = []
    evaluation = evaluator.evaluate(_spline_candidates(3), 2, lambda n, step_locals: seen.append(step_locals) or True)
    job_returns = evaluation.episode_returns.T.ravel()  # job order: episode-major
    assert monitor.get_episode_rewards() == job_returns.tolist()
    assert monitor.get_episode_lengths() == [600] * 6
    assert monitor.get_total_steps() == 6 * 600
    times = monitor.get_episode_times()
    assert times == sorted(times) and 0 < times[0] and times[-1] <= time.time() - monitor.t_start
    env.close()  # flushes the Monitor's file
    (path,) = tmp_path.glob("*.monitor.csv")
    rows = list(csv.DictReader(path.read_text().splitlines()[1:]))  # after the Monitor's JSON header line
    np.testing.assert_array_equal([float(row["r"]) for row in rows], np.round(job_returns, 6))
    assert [int(row["l"]) for row in rows] == [600] * 6
    # Seconds since the Monitor started, as Monitor writes them: to the microsecond.
    written = [float(row["t"]) for row in rows]
    assert all(0 < t == round(t, 6) for t in written) and written == sorted(written)
    assert len(load_results(str(tmp_path))) == 6
    # The hook sees the Monitor's own entry, the one its file has, at the episode's last step.
    reported = [step_locals for step_locals in seen if step_locals["dones"][0]]
    for step_locals, row in zip(reported, rows, strict=True):
        assert step_locals["infos"][0]["episode"] == {"r": float(row["r"]), "l": 600, "t": float(row["t"])}
    assert written == [round(t, 6) for t in times]


def test_open_loop_on_the_batch_env_books_its_episodes_into_the_vec_monitor(tmp_path):
    env = make_batch_vec_env(PLATE, 2, monitor_dir=str(tmp_path), env_kwargs=dict(noise_std=0.0))
    policy = SplinePolicy(env.observation_space, env.action_space)
    evaluator = make_evaluator(env, policy)
    assert isinstance(evaluator, OpenLoopEvaluator)
    candidates = _spline_candidates(3)
    seen = []
    evaluation = evaluator.evaluate(candidates, 2, lambda n, step_locals: seen.append(step_locals) or True)
    # The reference: the same jobs on one sub-env of the step API.
    reference_env = make_vec_env(PLATE, n_envs=1, env_kwargs=dict(noise_std=0.0))
    stepped = VecEnvEvaluator(reference_env, policy).evaluate(candidates, 2, lambda *_: True)
    np.testing.assert_allclose(evaluation.episode_returns, stepped.episode_returns, rtol=1e-6)
    assert env.episode_count == 6
    env.close()
    (path,) = tmp_path.glob("*.monitor.csv")
    rows = list(csv.DictReader(path.read_text().splitlines()[1:]))
    job_returns = evaluation.episode_returns.T.ravel()
    np.testing.assert_array_equal(sorted(float(row["r"]) for row in rows), sorted(job_returns.tolist()))
    assert [int(row["l"]) for row in rows] == [600] * 6
    reported = [
        step_locals["infos"][index]["episode"] for step_locals in seen for index in np.flatnonzero(step_locals["dones"])
    ]
    assert [episode["r"] for episode in reported] == [float(row["r"]) for row in rows]
    # Under a wrapper that changes rewards or observations, the step API.
    assert isinstance(make_evaluator(VecNormalize(env), policy), VecEnvEvaluator)


def test_without_a_monitor_the_hook_sees_the_batchs_wall_clock():
    env = DummyVecEnv([lambda: gym.make(PLATE)])
    evaluator = OpenLoopEvaluator(env, SplinePolicy(env.observation_space, env.action_space))
    seen = []
    started = time.time()
    evaluation = evaluator.evaluate(_spline_candidates(2), 1, lambda n, step_locals: seen.append(step_locals) or True)
    wall = time.time() - started
    reported = [step_locals for step_locals in seen if step_locals["dones"][0]]
    for step_locals, episode_return in zip(reported, evaluation.episode_returns[:, 0], strict=True):
        episode = step_locals["infos"][0]["episode"]
        assert episode["r"] == episode_return and episode["l"] == 600
        # Seconds the batch took, to the microsecond (its episodes ran in one call).
        assert 0 < episode["t"] == round(episode["t"], 6) <= wall


def test_a_stop_leaves_the_unreported_episodes_out_of_the_monitor():
    env = make_vec_env(PLATE, n_envs=1)
    evaluator = OpenLoopEvaluator(env, SplinePolicy(env.observation_space, env.action_space))
    ends = []

    def stop_at_the_second(n_env_steps, step_locals):
        ends.extend(step_locals["jobs"][step_locals["dones"]].tolist())
        return len(ends) < 2

    assert evaluator.evaluate(_spline_candidates(3), 1, stop_at_the_second) is None
    assert ends == [0, 1] and len(env.envs[0].get_episode_rewards()) == 2


def test_without_a_monitor_in_this_process_nothing_is_booked():
    plain = DummyVecEnv([lambda: gym.make(PLATE)])
    assert find_monitor(plain) is None
    remote = SubprocVecEnv([lambda: Monitor(FlappingPlateEnv())])
    try:
        evaluator = OpenLoopEvaluator(remote, SplinePolicy(remote.observation_space, remote.action_space))
        assert evaluator._monitor is None
        assert evaluator.evaluate(_spline_candidates(2), 1, lambda n, step_locals: True).n_steps == 2 * 600
    finally:
        remote.close()


def test_open_loop_jobs_draw_the_noise_of_their_own_seeds_on_the_first_sub_env_only():
    env = make_vec_env(PLATE, n_envs=2, env_kwargs=dict(noise_std=0.2), seed=5)
    policy = SplinePolicy(env.observation_space, env.action_space)
    evaluator = OpenLoopEvaluator(env, policy)
    batch, job_seeds = _spline_candidates(2), [21, 22, 23, 24]
    sequences = evaluator.action_sequences(batch)
    assert sequences.shape == (2, 600, *env.action_space.shape)
    second = env.envs[1].unwrapped.np_random.bit_generator.state
    evaluation = evaluator.evaluate(batch, 2, lambda n, step_locals: True, job_seeds=job_seeds)
    assert env.envs[1].unwrapped.np_random.bit_generator.state == second
    single = gym.make(PLATE, noise_std=0.2)
    for job, seed in enumerate(job_seeds):
        single.reset(seed=seed)
        total = 0.0
        for action in sequences[job % 2]:
            total += single.step(action)[1]
        assert evaluation.episode_returns[job % 2, job // 2] == pytest.approx(total, rel=1e-12)


def test_jobs_of_different_lengths_are_handed_out_and_booked_as_one_env_would_run_them():
    # DriftEnv's episodes end when |x| > 2: their lengths differ by candidate, so sub-envs finish out of step.
    n_candidates, n_episodes, n_envs = 5, 2, 3
    env = DummyVecEnv([lambda: gym.make(DRIFT_ENV)] * n_envs)
    model = WeightPerturbation("LinearPolicy", env, seed=0)
    candidates = 0.8 * th.randn(n_candidates, model.policy.n_params, generator=th.Generator().manual_seed(2))
    single = gym.make(DRIFT_ENV)
    expected_returns = np.zeros((n_candidates, n_episodes))
    expected_lengths = np.zeros((n_candidates, n_episodes), dtype=int)
    for episode in range(n_episodes):
        for index, candidate in enumerate(candidates):
            obs, _ = single.reset()
            done = False
            while not done:
                action = model.policy.batched_actions(obs[None], candidate[None])[0]
                obs, reward, terminated, truncated, _ = single.step(action)
                expected_returns[index, episode] += reward
                expected_lengths[index, episode] += 1
                done = terminated or truncated
    assert len(np.unique(expected_lengths)) > 1

    calls = []

    def hook(n_env_steps, step_locals):
        calls.append((n_env_steps, step_locals["jobs"].copy()))
        return True

    evaluation = VecEnvEvaluator(env, model.policy).evaluate(candidates, n_episodes, hook)
    np.testing.assert_allclose(evaluation.episode_returns, expected_returns, rtol=1e-6)
    np.testing.assert_array_equal(evaluation.episode_lengths, expected_lengths)
    # Every vector step is reported with the jobs its sub-envs ran; idle sub-envs (job -1) count too.
    assert evaluation.n_steps == sum(n for n, _ in calls) == len(calls) * n_envs
    jobs = np.stack([job for _, job in calls])
    assert jobs[0].tolist() == [0, 1, 2]
    for job in range(n_candidates * n_episodes):
        assert np.count_nonzero(jobs == job) == expected_lengths[job % n_candidates, job // n_candidates]
    # A hook that says stop ends the evaluation without a result.
    stopped = []
    assert (
        VecEnvEvaluator(env, model.policy).evaluate(candidates, 1, lambda n, step_locals: stopped.append(n) or False)
        is None
    )
    assert stopped == [n_envs]
