"""Fast path for open-loop policies: every candidate's whole episode at once, simulated in C threads.

An open-loop policy (``PerturbablePolicy.open_loop``) acts on the clock alone, so its actions for a
whole episode are known before the episode starts. Envs that can simulate given action sequences
offer two methods, which know nothing of weight perturbation:

- ``clock_observations() -> (episode_steps, obs_dim)``: the observations of one episode as an
  open-loop policy reads them (the clock exact, state entries arbitrary);
- ``simulate_actions(actions (K, episode_steps, act_dim), seed) -> (returns (K,), final_obs, final_infos)``:
  the episodes' returns, scored exactly as ``step`` scores them (e.g.
  :meth:`sb3_wp.envs.FlappingPlateEnv.simulate_actions`, which runs ``mujoco.rollout``); envs that also
  take ``episode_seeds`` (one seed per episode, as ``reset(seed=...)`` would seed it) can run jobs seeded
  one by one, as :class:`~sb3_wp.evaluation.RayEvaluator`'s workers do.

:class:`OpenLoopEvaluator` builds all candidates' action sequences with one batched policy forward
and hands them to the env in one call; there is no Python in the simulation loop.
"""

from __future__ import annotations

import time
from typing import ClassVar

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper, VecMonitor

from sb3_wp.evaluation.base import CandidateEvaluator, Evaluation, StepHook, queue_clock, replay_episodes
from sb3_wp.policies.base import PerturbablePolicy

SIMULATE_METHOD = "simulate_actions"
CLOCK_METHOD = "clock_observations"


def supports_open_loop(env: VecEnv, policy: PerturbablePolicy) -> bool:
    """
    Whether :class:`OpenLoopEvaluator` can stand in for the step API on this env and policy.

    It can when the policy is open-loop and the VecEnv is a plain one whose envs offer the two methods, or SB3's
    ``VecMonitor`` over one (as :func:`~sb3_wp.envs.make_batch_vec_env` returns); not under other
    ``VecEnvWrapper`` s, such as ``VecNormalize``, that would change rewards or observations.

    :param env: the training environment
    :param policy: the policy
    """
    if isinstance(env, VecMonitor):
        env = env.venv
    if not policy.open_loop or isinstance(env, VecEnvWrapper):
        return False
    return all(env.has_attr(name) for name in (SIMULATE_METHOD, CLOCK_METHOD))


def find_monitor(env: VecEnv, index: int = 0) -> Monitor | None:
    """
    The ``Monitor`` wrapper of one sub-env, if it lives in this process.

    :param env: a VecEnv
    :param index: the sub-env
    :return: its Monitor, or None (no Monitor, or the sub-env runs in another process, as in ``SubprocVecEnv``)
    """
    wrapped = env.envs[index] if isinstance(env, DummyVecEnv) else None
    while isinstance(wrapped, gym.Wrapper):
        if isinstance(wrapped, Monitor):
            return wrapped
        wrapped = wrapped.env
    return None


def record_episode(monitor: Monitor, episode_return: float, episode_length: int, info: dict) -> dict:
    """
    Book an episode that ran past the Monitor (simulated in one call) as Monitor books the episodes it sees.

    The same statistics (``get_episode_rewards`` etc.) and the same row through its ``ResultsWriter``
    (``r``, ``l``, ``t`` and its ``info_keywords``), so ``load_results`` and rl_zoo3's plots read them.

    :param monitor: the sub-env's Monitor
    :param episode_return: the episode's return
    :param episode_length: its length in env steps
    :param info: the episode's final ``info``
    :return: the Monitor-style ``"episode"`` entry
    """
    elapsed = time.time() - monitor.t_start
    monitor.episode_returns.append(episode_return)
    monitor.episode_lengths.append(episode_length)
    monitor.episode_times.append(elapsed)
    monitor.total_steps += episode_length
    # Monitor rounds the return in its row, VecMonitor does not.
    return _write_row(monitor, round(episode_return, 6), episode_length, elapsed, info)


def record_vec_monitor_episode(monitor: VecMonitor, episode_return: float, episode_length: int, info: dict) -> dict:
    """
    Book an episode simulated past a ``VecMonitor`` as it books the episodes it sees end: its count, and the row of
    its ``ResultsWriter`` (``r``, ``l``, ``t`` and its ``info_keywords``).

    :param monitor: the VecMonitor
    :param episode_return: the episode's return
    :param episode_length: its length in env steps
    :param info: the episode's final ``info``
    :return: the Monitor-style ``"episode"`` entry
    """
    monitor.episode_count += 1
    return _write_row(monitor, episode_return, episode_length, time.time() - monitor.t_start, info)


def _write_row(
    monitor: Monitor | VecMonitor, episode_return: float, episode_length: int, elapsed: float, info: dict
) -> dict:
    """:return: the ``"episode"`` entry of a monitor (``r``, ``l``, ``t``, its ``info_keywords``), written as a row"""
    episode = {"r": episode_return, "l": episode_length, "t": round(elapsed, 6)}
    episode.update({key: info[key] for key in monitor.info_keywords})
    if monitor.results_writer is not None:
        monitor.results_writer.write_row(episode)
    return episode


class OpenLoopEvaluator(CandidateEvaluator):
    """
    Evaluates candidates of an open-loop policy through the env's ``simulate_actions`` (first sub-env).

    The episodes (K candidates × ``n_episodes``) are ordered as :class:`~sb3_wp.evaluation.VecEnvEvaluator`
    orders its jobs: episode ``j`` is episode ``j // K`` of candidate ``j % K``. They are simulated in
    one call, with the env's generator reseeded with ``seed`` if given; with one sub-env the returns
    are then those of the step API, bit for bit up to summation order.

    Step counting: every episode counts its full length, ``K × n_episodes × episode_steps`` env steps
    in all (no idle sub-envs). Once the batch has run, ``on_step`` is called once per vector step of
    :class:`~sb3_wp.evaluation.VecEnvEvaluator`'s loop on the VecEnv's ``num_envs`` sub-envs running the
    same episodes (:func:`~sb3_wp.evaluation.base.queue_clock`), each call with the env steps of the sub-envs
    running an episode at that step: ``num_envs`` per call, as SB3's loop counts them, until the last episodes,
    where the loop would idle sub-envs and this path counts no steps for them. SB3's callbacks
    (``EvalCallback``, ``CheckpointCallback``, ``EveryNTimesteps``) thus fire at the env-step counts of the step
    API whenever the episodes fill the sub-envs (always on one sub-env). An episode is reported at its last
    step with ``dones`` True, its final observation and ``info`` (with a Monitor-style ``"episode"`` entry, so
    rollout statistics are logged as with the step API) and its return as the reward
    (:func:`~sb3_wp.evaluation.base.replay_episodes`). A callback returning False stops the evaluation at
    that step (the result is None), as it would stop the step API. The simulation runs past the sub-env's
    ``Monitor`` wrapper (or the ``VecMonitor`` over the VecEnv), so each episode is booked into it as it is reported
    (:func:`record_episode`, :func:`record_vec_monitor_episode`): it appears in the monitor's file
    (``*.monitor.csv``, read by ``sb3-wp plot -y train``) as a stepped episode would. With a
    ``SubprocVecEnv`` the Monitor lives in another process and the episodes are not in its file.

    :param env: a plain VecEnv whose envs offer ``simulate_actions`` and ``clock_observations``, or a ``VecMonitor``
        over one
    :param policy: an open-loop policy
    """

    reports_every_step: ClassVar[bool] = False

    def __init__(self, env: VecEnv, policy: PerturbablePolicy) -> None:
        if not supports_open_loop(env, policy):
            raise ValueError(
                f"OpenLoopEvaluator needs an open-loop policy (got {type(policy).__name__}, "
                f"open_loop={policy.open_loop}) and a plain VecEnv (or a VecMonitor over one) whose envs offer "
                f"{SIMULATE_METHOD}() and {CLOCK_METHOD}() (got {type(env).__name__})"
            )
        super().__init__(env, policy)
        self._clock: np.ndarray | None = None
        self._monitor: Monitor | VecMonitor | None = env if isinstance(env, VecMonitor) else find_monitor(env)

    def action_sequences(self, candidates: th.Tensor) -> np.ndarray:
        """
        Every candidate's actions over one episode, from one batched forward pass.

        :param candidates: parameter vectors, shape ``(K, n_params)``
        :return: actions, shape ``(K, episode_steps, *action_shape)``
        """
        if self._clock is None:
            self._clock = np.asarray(self.env.env_method(CLOCK_METHOD, indices=0)[0])
        n_candidates, n_steps = len(candidates), len(self._clock)
        observations = np.tile(self._clock, (n_candidates, 1))
        params = candidates.repeat_interleave(n_steps, dim=0)
        actions = self.policy.batched_actions(observations, params)
        return actions.reshape(n_candidates, n_steps, *actions.shape[1:])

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
        :param on_step: hook called once per vector step of the equivalent step-by-step loop, after the batch has run
        :param seed: if given, the env's generator is reseeded with it before the batch
        :param job_seeds: if given, one seed per job: job ``j`` draws its randomness as an episode
            started by ``reset(seed=job_seeds[j])`` would (passed on as ``simulate_actions(episode_seeds=...)``)
        :return: the evaluation, or None if ``on_step`` stopped it
        """
        start = time.time()
        n_candidates = len(candidates)
        sequences = self.action_sequences(candidates)
        episode_steps = sequences.shape[1]
        jobs = np.tile(sequences, (n_episodes,) + (1,) * (sequences.ndim - 1))
        seeds = {} if job_seeds is None else {"episode_seeds": job_seeds}
        returns, final_observations, final_infos = self.env.env_method(
            SIMULATE_METHOD, jobs, seed=seed, indices=0, **seeds
        )[0]
        elapsed = round(time.time() - start, 6)
        returns = np.asarray(returns, dtype=np.float64)
        lengths = np.full(len(returns), episode_steps, dtype=np.int64)
        infos = [
            {**info, "episode": {"r": float(episode_return), "l": episode_steps, "t": elapsed}}
            for episode_return, info in zip(returns, final_infos, strict=True)
        ]
        monitor = self._monitor
        book = record_vec_monitor_episode if isinstance(monitor, VecMonitor) else record_episode

        def booked(n_env_steps: int, step_locals: dict) -> bool:
            # Booked as reported, so that a callback's stop leaves out of the Monitor what it leaves out of training.
            if np.count_nonzero(step_locals["dones"]):
                for env_index in np.flatnonzero(step_locals["dones"]):
                    info = step_locals["infos"][env_index]
                    info["episode"] = book(monitor, info["episode"]["r"], info["episode"]["l"], info)
            return on_step(n_env_steps, step_locals)

        clock = queue_clock(lengths, self.env.num_envs, count_idle=False)
        if not replay_episodes(on_step if monitor is None else booked, clock, returns, infos, final_observations):
            return None
        episode_returns = returns.reshape(n_episodes, n_candidates).T
        episode_lengths = lengths.reshape(n_episodes, n_candidates).T
        return Evaluation(episode_returns, episode_lengths, n_candidates * n_episodes * episode_steps)
