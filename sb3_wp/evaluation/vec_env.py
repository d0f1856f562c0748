"""Candidate evaluation on any SB3 ``VecEnv``: one candidate per sub-env, one batched forward per step."""

from __future__ import annotations

import numpy as np
import torch as th

from sb3_wp.evaluation.base import CandidateEvaluator, Evaluation, StepHook


class VecEnvEvaluator(CandidateEvaluator):
    """
    Runs candidates on the sub-envs of a VecEnv, each sub-env under its own parameter vector.

    The episodes to run (K candidates × ``n_episodes``) form a queue. Every sub-env starts one; a
    sub-env whose episode ends takes the next pending one (the VecEnv has already reset it). Once the
    queue is empty, sub-envs that finish idle on, stepping under their last parameters; their steps
    are real and counted, their rewards discarded. Rewards are those the VecEnv returns (normalised,
    if it is a ``VecNormalize`` with ``norm_reward=True``).
    """

    def evaluate(
        self, candidates: th.Tensor, n_episodes: int, on_step: StepHook, seed: int | None = None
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
        running_return = np.zeros(n_envs)
        running_length = np.zeros(n_envs, dtype=np.int64)
        n_steps, n_done = 0, 0

        if seed is not None:
            self.env.seed(seed)
        obs = self.env.reset()
        while n_done < n_jobs:
            actions = self.policy.batched_actions(obs, params)
            obs, rewards, dones, infos = self.env.step(actions)
            n_steps += n_envs
            running_return += rewards
            running_length += 1
            if not on_step(n_envs, {"dones": dones, "infos": infos, "rewards": rewards, "new_obs": obs}):
                return None
            finished = np.flatnonzero(dones)
            if len(finished) == 0:
                continue
            # All finished sub-envs at once, in index order: record their episodes, then hand them the next jobs.
            jobs = job_of_env[finished]
            counted, counted_jobs = finished[jobs >= 0], jobs[jobs >= 0]
            episode_returns[counted_jobs % n_candidates, counted_jobs // n_candidates] = running_return[counted]
            episode_lengths[counted_jobs % n_candidates, counted_jobs // n_candidates] = running_length[counted]
            n_done += len(counted)
            running_return[finished], running_length[finished] = 0.0, 0
            n_new = min(len(finished), n_jobs - next_job)
            new_jobs = np.arange(next_job, next_job + n_new)
            job_of_env[finished[:n_new]] = new_jobs
            job_of_env[finished[n_new:]] = -1
            params[th.from_numpy(finished[:n_new])] = candidates[th.from_numpy(new_jobs % n_candidates)]
            next_job += n_new
        return Evaluation(episode_returns, episode_lengths, n_steps)
