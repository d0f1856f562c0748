"""Candidate evaluation on any SB3 ``VecEnv``: one candidate per sub-env, one batched forward per step."""

from __future__ import annotations

import contextlib
from collections.abc import Callable

import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecEnv, VecMonitor
from stable_baselines3.common.vec_env.base_vec_env import VecEnvStepReturn

from sb3_wp.envs import RolloutVecEnv
from sb3_wp.evaluation.base import CandidateEvaluator, Evaluation, StepHook
from sb3_wp.evaluation.open_loop import record_vec_monitor_episode


class VecEnvEvaluator(CandidateEvaluator):
    """
    Runs candidates on the sub-envs of a VecEnv, each sub-env under its own parameter vector.

    The episodes to run (K candidates × ``n_episodes``) form a queue. Every sub-env starts one; a
    sub-env whose episode ends takes the next pending one (the VecEnv has already reset it). Once the
    queue is empty, sub-envs that finish idle on, stepping under their last parameters; their steps
    are real and counted, their rewards discarded. Rewards are those the VecEnv returns (normalised,
    if it is a ``VecNormalize`` with ``norm_reward=True``).

    On a batch env (:class:`~sb3_wp.envs.RolloutVecEnv`, under any VecEnv wrappers) the sub-envs step with
    ``infos`` built only where an episode ends (:meth:`~sb3_wp.envs.RolloutVecEnv.infos_at_episode_ends`): the
    hook's ``infos`` are empty dicts for the sub-envs whose episode goes on. On a batch env alone or under SB3's
    ``VecMonitor`` alone (what :func:`~sb3_wp.envs.make_batch_vec_env` returns), the evaluator drives the batch
    itself (:meth:`~sb3_wp.envs.RolloutVecEnv.step_resetting`) and does the VecMonitor's bookkeeping where
    episodes end: the same ``info["episode"]`` entries, counts, running sums and log rows as its ``step_wait``,
    without its loop over the sub-envs at every step. Under any other wrapper (``VecNormalize`` for one), the
    sub-envs step through the VecEnv API.
    """

    def evaluate(
        self,
        candidates: th.Tensor,
        n_episodes: int,
        on_step: StepHook,
        seed: int | None = None,
        job_seeds: np.ndarray | None = None,
    ) -> Evaluation | None:
        """
        :param candidates: parameter vectors, shape ``(K, n_params)``
        :param n_episodes: episodes per candidate
        :param on_step: hook called after every vector step (see :data:`~sb3_wp.evaluation.StepHook`)
        :param seed: if given, the VecEnv is seeded with it before its first reset
        :param job_seeds: if given, one seed per job: the sub-env that takes job ``j`` is reset with
            ``seed=job_seeds[j]``, so that the episode does not depend on which sub-env runs it, nor after what
            (for VecEnvs that do not transform observations: the reset's observation is the sub-env's own)
        :return: the evaluation, or None if ``on_step`` stopped it
        """
        with _infos_at_episode_ends(self.env):
            return self._run(candidates, n_episodes, on_step, seed, job_seeds)

    def _run(
        self,
        candidates: th.Tensor,
        n_episodes: int,
        on_step: StepHook,
        seed: int | None,
        job_seeds: np.ndarray | None,
    ) -> Evaluation | None:
        n_candidates, n_envs = len(candidates), self.env.num_envs
        n_jobs = n_candidates * n_episodes
        episode_returns = np.zeros((n_candidates, n_episodes))
        episode_lengths = np.zeros((n_candidates, n_episodes), dtype=np.int64)
        # Job j is episode j // K of candidate j % K: the first sub-envs start distinct candidates.
        job_of_env = np.arange(n_envs)
        job_of_env[job_of_env >= n_jobs] = -1
        next_job = min(n_envs, n_jobs)
        params = candidates[np.maximum(job_of_env, 0) % n_candidates].clone()
        # A view on CPU: the policy's numpy forward reads it without a conversion per step, and the jobs handed
        # out below, written into the tensor, show through.
        step_params = params.detach().numpy() if params.device.type == "cpu" else params
        running_return = np.zeros(n_envs)
        episode_start = np.zeros(n_envs, dtype=np.int64)
        n_vector_steps, n_done = 0, 0

        if seed is not None:
            self.env.seed(seed)
        obs = self.env.reset()
        if job_seeds is not None:
            for env_index in np.flatnonzero(job_of_env >= 0):
                obs[env_index] = self._reset_seeded(env_index, job_seeds[job_of_env[env_index]])
        batch = DirectBatch(self.env) if _drivable(self.env) else None
        step: Callable[[np.ndarray], VecEnvStepReturn] = self.env.step if batch is None else batch.step
        try:
            while n_done < n_jobs:
                actions = self.policy.batched_actions(obs, step_params)
                obs, rewards, dones, infos = step(actions)
                n_vector_steps += 1
                running_return += rewards
                step_locals = {"dones": dones, "infos": infos, "rewards": rewards, "new_obs": obs, "jobs": job_of_env}
                if not on_step(n_envs, step_locals):
                    return None
                # count_nonzero: a third of the cost of ndarray.any, at every step.
                if not np.count_nonzero(dones):
                    continue
                # All finished sub-envs at once, in index order: record their episodes, then hand them the next jobs.
                finished = dones.nonzero()[0]
                finished_jobs = job_of_env[finished]
                counted, counted_jobs = finished[finished_jobs >= 0], finished_jobs[finished_jobs >= 0]
                episode_returns[counted_jobs % n_candidates, counted_jobs // n_candidates] = running_return[counted]
                episode_lengths[counted_jobs % n_candidates, counted_jobs // n_candidates] = (
                    n_vector_steps - episode_start[counted]
                )
                n_done += len(counted)
                running_return[finished], episode_start[finished] = 0.0, n_vector_steps
                n_new = min(len(finished), n_jobs - next_job)
                new_jobs = np.arange(next_job, next_job + n_new)
                # A new array, not an update in place: the hook may keep the jobs of the steps it has seen.
                job_of_env = job_of_env.copy()
                job_of_env[finished[:n_new]] = new_jobs
                job_of_env[finished[n_new:]] = -1
                params[th.from_numpy(finished[:n_new])] = candidates[th.from_numpy(new_jobs % n_candidates)]
                if job_seeds is not None:
                    for env_index, job in zip(finished[:n_new], new_jobs, strict=True):
                        obs[env_index] = self._reset_seeded(env_index, job_seeds[job])
                next_job += n_new
        finally:
            if batch is not None:
                batch.write_lengths()
        n_steps = n_vector_steps * n_envs
        return Evaluation(episode_returns, episode_lengths, n_steps)

    def _reset_seeded(self, env_index: int, seed: int) -> np.ndarray:
        """Reset one sub-env with a seed (the VecEnv's own automatic reset takes none): its first observation."""
        return self.env.env_method("reset", seed=int(seed), indices=int(env_index))[0][0]


def _infos_at_episode_ends(env: VecEnv) -> contextlib.AbstractContextManager:
    """:return: the batch env's :meth:`~sb3_wp.envs.RolloutVecEnv.infos_at_episode_ends` if ``env`` is or wraps one"""
    inner = env.unwrapped
    return inner.infos_at_episode_ends() if isinstance(inner, RolloutVecEnv) else contextlib.nullcontext()


def _drivable(env: VecEnv) -> bool:
    """:return: whether ``env`` is a batch env, or SB3's ``VecMonitor`` directly over one (nothing else around it)"""
    inner = env.venv if type(env) is VecMonitor else env
    return type(inner) is RolloutVecEnv


class DirectBatch:
    """
    A batch env, alone or under a ``VecMonitor``, stepped through its arrays
    (:meth:`~sb3_wp.envs.RolloutVecEnv.step_resetting`), with the VecMonitor's bookkeeping done as its
    ``step_wait`` does it but only where episodes end. Its float32 running returns are summed in its own array at
    every step (the same additions); its lengths are counted from the step each episode started at and written into
    it by :meth:`write_lengths`. To be made after the VecMonitor's reset, which replaces its arrays.

    :param env: a batch env or a ``VecMonitor`` over one (see :func:`_drivable`)
    """

    def __init__(self, env: VecEnv) -> None:
        self.monitor = env if isinstance(env, VecMonitor) else None
        self.batch: RolloutVecEnv = env.venv if self.monitor is not None else env
        self._n_steps = 0
        # The step each sub-env's episode started at: all at 0, made right after the VecMonitor's reset.
        self._episode_start = np.zeros(self.batch.num_envs, dtype=np.int64)

    def step(self, actions: np.ndarray) -> VecEnvStepReturn:
        """:return: what ``step(actions)`` of the VecEnv returns, ``info["episode"]`` included where episodes end"""
        observations, rewards, dones, infos = self.batch.step_resetting(actions)
        monitor = self.monitor
        if monitor is None:
            return observations, rewards, dones, infos
        monitor.episode_returns += rewards
        self._n_steps += 1
        if np.count_nonzero(dones):
            for index in dones.nonzero()[0].tolist():
                info = infos[index]
                length = np.int32(self._n_steps - self._episode_start[index])
                info["episode"] = record_vec_monitor_episode(monitor, monitor.episode_returns[index], length, info)
                monitor.episode_returns[index] = 0
                self._episode_start[index] = self._n_steps
                infos[index] = info
        return observations, rewards, dones, infos

    def write_lengths(self) -> None:
        """Bring the VecMonitor's running episode lengths up to date."""
        if self.monitor is not None:
            self.monitor.episode_lengths[:] = self._n_steps - self._episode_start
