"""Candidate evaluation on Ray actors: every core of one machine, or a whole cluster.

Each worker is a Ray actor that owns its envs (built on the worker: the training env's batch env with a
``VecMonitor`` over it, or gymnasium envs with the wrappers ``make_vec_env`` adds) and a copy of the policy
(built from its class and constructor parameters), and reads the evaluator's noise table (put once into Ray's
object store). The current weights and the update's seed go into the object store once, each worker gets the
indices and seeds of its share of the jobs, rebuilds their candidates from the noise table
(:class:`~sb3_wp.evaluation.base.SeededCandidates`, Salimans et al. 2017), runs them with the loop of
:class:`~sb3_wp.evaluation.VecEnvEvaluator` (or the open-loop fast path where it applies) and sends back the
episodes' returns, lengths, infos and its step count.

An update costs the driver one round trip per group of about ``sqrt(W)`` workers (:func:`worker_groups`): the
group's first worker, its relay, submits its members' calls, runs its own, and sends back all their results. The
calls submitted one after another are then ``ceil(W / g)`` on the driver and ``g - 1`` on each relay, with
``g = ceil(sqrt(W))``, instead of ``W`` on the driver.

Job ``j`` (episode ``j // K`` of candidate ``j % K``, the order of the other back-ends) starts from
an env reset with the ``j``-th word of ``SeedSequence(seed)``'s state (:func:`job_seeds`), so results
do not depend on how many workers ran the jobs, nor on how many envs each had.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import socket
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import gymnasium as gym
import numpy as np
import ray
import torch as th
from ray._common.network_utils import parse_address
from ray._private.services import canonicalize_bootstrap_address
from ray.exceptions import RayActorError, RayTaskError
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecMonitor

from sb3_wp.envs.rollout_vec_env import RolloutVecEnv
from sb3_wp.evaluation.base import (
    CandidateBatch,
    CandidateEvaluator,
    EpisodeRecorder,
    Evaluation,
    SeededCandidates,
    StepClock,
    StepHook,
    merge_clocks,
    replay_episodes,
)
from sb3_wp.evaluation.open_loop import OpenLoopEvaluator, supports_open_loop
from sb3_wp.evaluation.vec_env import VecEnvEvaluator
from sb3_wp.policies.base import PerturbablePolicy
from sb3_wp.rng import NoiseTable

EnvMaker = str | Callable[..., gym.Env]

#: Seconds to wait for the cluster that Ray's default address names to accept a connection.
ADDRESS_PROBE_SECONDS = 5.0
#: Builds a worker's VecEnv from its number of sub-envs.
VecEnvMaker = Callable[[int], VecEnv]


def job_seeds(seed: int | None, n_jobs: int) -> np.ndarray:
    """
    One seed per job: job ``j``'s is word ``j`` of ``SeedSequence(seed)``'s state, which depends on the
    seed and ``j`` alone (the words are generated one after another, whatever their number).

    :param seed: the evaluation's seed (None: fresh entropy)
    :param n_jobs: number of jobs
    :return: 64-bit seeds, shape ``(n_jobs,)``
    """
    return np.random.SeedSequence(seed).generate_state(n_jobs, np.uint64)


class EvaluationError(RuntimeError):
    """A worker failed while evaluating candidates; the update in flight was not applied."""


class _EpisodeFailure(Exception):
    """An env raised inside a worker; ``seed`` is that of the job's episode (None: no job's)."""

    def __init__(self, seed: int | None, message: str) -> None:
        super().__init__(seed, message)
        self.seed = seed
        self.message = message


class _JobFailure(Exception):
    """Raised by a worker's jobs: what failed, ``job`` the worker's own index of it (None: unknown)."""

    def __init__(self, job: int | None, message: str) -> None:
        super().__init__(job, message)
        self.job = job
        self.message = message


class _WorkerFailure(Exception):
    """
    Sent from a relay to the driver: a worker of its group failed.

    :param position: the worker's position in its group (0: the relay)
    :param kind: ``"jobs"`` (its jobs raised a :class:`_JobFailure`), ``"error"`` (it raised outside its jobs) or
        ``"died"`` (its actor died and could not be restarted)
    :param job: the worker's own index of the failing job (None: no job's)
    :param message: the error, described
    """

    def __init__(self, position: int, kind: Literal["jobs", "error", "died"], job: int | None, message: str) -> None:
        super().__init__(position, kind, job, message)
        self.position = position
        self.kind = kind
        self.job = job
        self.message = message

    @classmethod
    def of(cls, position: int, error: Exception) -> _WorkerFailure:
        """
        :param position: the failing worker's position in its group
        :param error: what its call raised, in its own process or through Ray
        :return: the failure
        """
        cause = error.cause if isinstance(error, RayTaskError) else error
        if isinstance(cause, _JobFailure):
            return cls(position, "jobs", cause.job, cause.message)
        if isinstance(error, RayActorError):
            return cls(position, "died", None, _describe(error))
        return cls(position, "error", None, _describe(cause))

    def describe(self, where: str, block: np.ndarray, n_candidates: int) -> str:
        """
        :param where: the worker, by its index among all workers
        :param block: its jobs, by their indices in the update
        :param n_candidates: candidates of the update
        :return: the failure, with the candidate (and episode) of the failing job where it is known
        """
        if self.kind == "died":
            return f"{where} died and could not be restarted: {self.message}"
        if self.kind == "error":
            return f"{where}: {self.message}"
        if self.job is None:
            what = f"its jobs {block[0]}..{block[-1]} (candidates {sorted(set((block % n_candidates).tolist()))})"
        else:
            job = int(block[self.job])
            what = f"candidate {job % n_candidates} (episode {job // n_candidates})"
        return f"{where} failed on {what}: {self.message}"


class _EpisodeLabel(gym.Wrapper):
    """Remembers the seed its episode was reset with, so that an error raised inside the env names its job."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.episode_seed: int | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        self.episode_seed = seed
        try:
            return self.env.reset(seed=seed, options=options)
        except Exception as error:
            raise _EpisodeFailure(seed, _describe(error)) from error

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        try:
            return self.env.step(action)
        except Exception as error:
            raise _EpisodeFailure(self.episode_seed, _describe(error)) from error


@dataclass(frozen=True)
class WorkerResult:
    """
    What a worker sends back for its jobs, in the order it got them.

    :param episode_returns: shape ``(J,)``
    :param episode_lengths: shape ``(J,)``
    :param infos: every job's final ``info``, with Monitor's ``"episode"`` entry
    :param final_observations: shape ``(J, *obs_shape)``
    :param clock: the worker's vector steps (env steps taken, idle sub-envs' included) and where and when each
        job's episode ended
    :param seconds: time spent on the jobs, on the worker (rebuilding seeded candidates included)
    """

    episode_returns: np.ndarray
    episode_lengths: np.ndarray
    infos: list[dict[str, Any]]
    final_observations: np.ndarray
    clock: StepClock
    seconds: float


@dataclass(frozen=True)
class RelayResult:
    """
    What a relay sends back: its group's results, and its own cost of relaying.

    :param results: the relay's result, then its members', in their order
    :param seconds: the relay's CPU time submitting its members' calls and gathering their results (its own jobs
        aside)
    """

    results: list[WorkerResult]
    seconds: float


@dataclass(frozen=True)
class WorkerCall:
    """
    One worker's call of an update, as the driver describes it to the worker's relay.

    :param method: the name of an :class:`EvaluationWorker` method, or a picklable function called with the
        worker first
    :param arguments: the call's arguments; an ``ObjectRef`` among them reaches the worker resolved
    """

    method: str | Callable[..., WorkerResult]
    arguments: tuple[Any, ...]

    def submit(self, actor: ray.actor.ActorHandle) -> ray.ObjectRef:
        """
        :param actor: the worker's actor
        :return: the call, submitted to it (Ray resolves the object references among its top-level arguments)
        """
        if isinstance(self.method, str):
            return getattr(actor, self.method).remote(*self.arguments)
        return actor.__ray_call__.remote(self.method, *self.arguments)

    def run(self, worker: EvaluationWorker) -> WorkerResult:
        """
        :param worker: the worker, in this process
        :return: the call's result, run here, its object references resolved first as Ray resolves them
        """
        arguments = [ray.get(value) if isinstance(value, ray.ObjectRef) else value for value in self.arguments]
        if isinstance(self.method, str):
            return getattr(worker, self.method)(*arguments)
        return self.method(worker, *arguments)


def worker_groups(n_workers: int) -> list[range]:
    """
    The workers' groups: contiguous, ``ceil(sqrt(n_workers))`` workers each (the last one may have fewer), so that
    the driver's calls (one per group) and each relay's (one per other member) both number about ``sqrt(W)``.

    :param n_workers: number of workers
    :return: each group's workers, by their indices; its first is its relay
    """
    size = math.isqrt(n_workers - 1) + 1
    return [range(start, min(start + size, n_workers)) for start in range(0, n_workers, size)]


class EvaluationWorker:
    """
    Evaluates jobs in envs of its own; :class:`RayEvaluator` runs it as a Ray actor.

    :param make_env: picklable, builds the worker's VecEnv from its number of sub-envs (its episode ends must
        carry Monitor's ``"episode"`` entry): :func:`gym_vec_env` or :func:`batch_vec_env` with their other
        arguments bound
    :param n_envs: sub-envs stepped side by side
    :param policy_class: the policy's class
    :param policy_parameters: its constructor parameters (``_get_constructor_parameters()``)
    :param noise: the numbers of the driver's noise table (from the object store, read without a copy)
    :param members: the actors of the other workers of its group, if it is their relay (a restarted relay gets
        them again with its other constructor arguments)
    """

    def __init__(
        self,
        make_env: VecEnvMaker,
        n_envs: int,
        policy_class: type[PerturbablePolicy],
        policy_parameters: dict[str, Any],
        noise: np.ndarray,
        members: Sequence[ray.actor.ActorHandle] = (),
    ) -> None:
        self.members = members
        self.noise_table = NoiseTable.from_array(noise)
        self.env = make_env(n_envs)
        self.policy = policy_class(**policy_parameters)
        if supports_open_loop(self.env, self.policy):
            self.evaluator: VecEnvEvaluator | OpenLoopEvaluator = OpenLoopEvaluator(self.env, self.policy)
        else:
            self.evaluator = VecEnvEvaluator(self.env, self.policy)

    def pid(self) -> int:
        """:return: the process id of this worker"""
        return os.getpid()

    def relay(self, own: WorkerCall, calls: list[WorkerCall]) -> RelayResult:
        """
        Run the group's calls: submit the members' first, so that they run while this worker runs its own.

        :param own: this worker's call
        :param calls: the calls of the first ``len(calls)`` members, in their order
        :return: the results, this worker's first
        :raises _WorkerFailure: naming the failing worker by its position in the group
        """
        start = time.process_time()
        pending = [call.submit(member) for member, call in zip(self.members, calls)]
        submitted = time.process_time()
        try:
            results = [own.run(self)]
        except Exception as error:
            raise _WorkerFailure.of(0, error) from None
        gathering = time.process_time()
        for position, reply in enumerate(pending, 1):
            try:
                results.append(ray.get(reply))
            except Exception as error:
                raise _WorkerFailure.of(position, error) from None
        return RelayResult(results, submitted - start + time.process_time() - gathering)

    def run_seeded(
        self, candidates: SeededCandidates, indices: np.ndarray, seeds: np.ndarray, seed: int
    ) -> WorkerResult:
        """
        :meth:`run` of candidates rebuilt here from their seed.

        :param candidates: the update's candidates, without their noise table (this worker's is used)
        :param indices: the jobs' candidates, indices into ``candidates``, shape ``(J,)``
        :param seeds: the jobs' seeds, shape ``(J,)``
        :param seed: seed of the VecEnv, for the episodes of sub-envs left idle
        :return: the jobs' episodes
        """
        start = time.perf_counter()
        vectors = candidates.with_table(self.noise_table).vectors(indices)
        result = self.run(vectors.numpy(), seeds, seed)
        # Rebuilding the jobs' K / W vectors is this worker's work, shared out with the jobs: not the driver's.
        return dataclasses.replace(result, seconds=time.perf_counter() - start)

    def run(self, candidates: np.ndarray, seeds: np.ndarray, seed: int) -> WorkerResult:
        """
        Run one episode per row of ``candidates``.

        :param candidates: the jobs' parameter vectors, shape ``(J, n_params)``
        :param seeds: the jobs' seeds, shape ``(J,)``
        :param seed: seed of the VecEnv, for the episodes of sub-envs left idle
        :return: the jobs' episodes
        """
        start = time.perf_counter()
        recorder = EpisodeRecorder(len(candidates), self.env.observation_space.shape)
        params = th.tensor(candidates, dtype=self.policy.dtype, device=self.policy.device)
        try:
            evaluation = self.evaluator.evaluate(params, 1, recorder, seed=seed, job_seeds=seeds)
        except _EpisodeFailure as failure:
            jobs = {int(job_seed): job for job, job_seed in enumerate(seeds)}
            raise _JobFailure(jobs.get(failure.seed), failure.message) from None
        except Exception as error:
            raise _JobFailure(None, _describe(error)) from None
        assert evaluation is not None
        return WorkerResult(
            evaluation.episode_returns[:, 0],
            evaluation.episode_lengths[:, 0],
            recorder.infos,
            recorder.final_observations,
            recorder.clock(),
            time.perf_counter() - start,
        )


class RayEvaluator(CandidateEvaluator):
    """
    Evaluates candidates on Ray actors, each with ``envs_per_worker`` envs and a copy of the policy.

    The K candidates × ``n_episodes`` jobs are split into contiguous blocks, one per worker; each
    worker runs its block with the batched loop of :class:`~sb3_wp.evaluation.VecEnvEvaluator` (or
    :class:`~sb3_wp.evaluation.OpenLoopEvaluator`'s fast path) in one remote call. The driver sends the calls
    of each group of :func:`worker_groups` to the group's relay, which submits its members' calls, runs its own
    and sends back all of their results (:meth:`EvaluationWorker.relay`). Every job's episode
    starts from a reset seeded by :func:`job_seeds` from ``(seed, job index)``: the results are the
    same bit for bit on any number of workers and envs per worker, and on a deterministic env they
    are those of :class:`~sb3_wp.evaluation.VecEnvEvaluator` evaluating the same candidates.

    Candidates: an update's candidates are described by one seed (:attr:`noise_table` is set, so
    :func:`~sb3_wp.evaluation.base.sample_candidates` draws :class:`~sb3_wp.evaluation.base.SeededCandidates`):
    the workers rebuild them from their copy of the noise table and the driver's update is one pass over
    its rows. The weights therefore differ from those of the local loop's draws, and equal those of a
    local evaluator given an equal table (``evaluator.noise_table = NoiseTable(noise_table_size)``).

    Callbacks: once all workers have answered, ``on_step`` is called once per vector step of the workers'
    loops run side by side, as one VecEnv with all their sub-envs would have stepped them
    (:func:`~sb3_wp.evaluation.base.merge_clocks`): each call takes the env steps of that step on every worker
    still running, ``num_workers × envs_per_worker`` while all run (the training env's ``n_envs`` when the
    workers share it out evenly), idle sub-envs included, so ``num_timesteps`` is the exact number of env
    steps taken on all workers and SB3's callbacks (``EvalCallback``, ``CheckpointCallback``,
    ``EveryNTimesteps``) fire at the env-step counts of the local loop whenever the workers' blocks fill
    their sub-envs as the local loop fills its. Each episode is reported once, at its last step, with its
    final ``info`` (Monitor's ``"episode"`` entry), as :class:`~sb3_wp.evaluation.OpenLoopEvaluator` reports
    its episodes (:func:`~sb3_wp.evaluation.base.replay_episodes`). Unlike the step-by-step local path, a
    callback cannot stop an update half-way through its episodes (it can still reject the update, which is
    then not applied), the episodes of idle sub-envs are not reported, and the workers' Monitors write no files.

    Faults: a worker whose process dies is restarted by Ray (``max_restarts``) and its call retried (a relay's
    call submits its members' calls again); the job seeds make the retried jobs give the results the lost ones
    would have. An env raising on a worker surfaces as an :class:`EvaluationError` naming the worker and the
    candidate.

    :param env: the training environment: a plain VecEnv, or a batch env (:class:`~sb3_wp.envs.RolloutVecEnv`) with
        or without a ``VecMonitor`` over it; other VecEnv wrappers (e.g. ``VecNormalize``) are not rebuilt on the
        workers and are refused
    :param policy: the policy
    :param num_workers: Ray actors to start, one CPU each (default: one per CPU of the cluster)
    :param envs_per_worker: sub-envs each worker steps side by side (default: the training env's
        ``n_envs`` shared out among the workers, so that the batches of the policy forward stay as large)
    :param address: Ray cluster to join if Ray is not initialised in this process yet: None (the cluster named by
        ``RAY_ADDRESS`` or by the address file a ``ray start`` on this machine left, if it accepts a connection,
        otherwise a new local Ray: see :func:`default_ray_address`), ``"local"`` (a new local Ray), ``"auto"``,
        or an address such as ``"10.0.0.1:6379"``
    :param env_id: env id or picklable factory the workers build their envs from, as for ``make_vec_env``
        (default: for a batch env, a batch env of the same constructor arguments, under a ``VecMonitor``; otherwise
        the training env's gymnasium spec, wrappers recorded in it included)
    :param env_kwargs: keyword arguments of ``env_id``
    :param max_restarts: how often Ray may restart a dead worker (and retry its call)
    :param noise_table_size: numbers (float32) in the noise table the update's candidates are read from, at least
        the policy's number of parameters (the default: 64 MB, shared by the workers of a node)
    """

    reports_every_step: ClassVar[bool] = False

    def __init__(
        self,
        env: VecEnv,
        policy: PerturbablePolicy,
        num_workers: int | None = None,
        envs_per_worker: int | None = None,
        address: str | None = None,
        env_id: EnvMaker | None = None,
        env_kwargs: dict[str, Any] | None = None,
        max_restarts: int = 3,
        noise_table_size: int = 1 << 24,
    ) -> None:
        self.check_arguments(
            num_workers=num_workers,
            envs_per_worker=envs_per_worker,
            address=address,
            env_id=env_id,
            env_kwargs=env_kwargs,
            max_restarts=max_restarts,
            noise_table_size=noise_table_size,
        )
        if noise_table_size < policy.n_params:
            raise ValueError(
                f"noise_table_size must be at least the policy's {policy.n_params} parameters, got {noise_table_size}"
            )
        batch_env = _batch_env(env)
        if isinstance(env, VecEnvWrapper) and batch_env is None:
            raise ValueError(
                f"RayEvaluator rebuilds the envs on its workers and cannot rebuild the VecEnv wrapper "
                f"{type(env).__name__}: train on a plain VecEnv (e.g. without VecNormalize), or on a batch env "
                "(RolloutVecEnv) with at most a VecMonitor over it"
            )
        if env_id is not None:
            make_env: VecEnvMaker = functools.partial(gym_vec_env, env_id, env_kwargs)
        elif batch_env is not None:
            info_keywords = env.info_keywords if isinstance(env, VecMonitor) else ()
            make_env = functools.partial(
                batch_vec_env,
                batch_env.env_id,
                batch_env.n_threads,
                batch_env.max_episode_steps,
                batch_env.env_kwargs,
                info_keywords,
            )
        else:
            make_env = functools.partial(gym_vec_env, _factory_from_spec(env), None)
        super().__init__(env, policy)
        if not ray.is_initialized():
            ray.init(address=default_ray_address() if address is None else address)
        # Workers beyond the cluster's CPUs would wait for one for ever; those beyond its free CPUs only
        # until other evaluators' workers stop.
        cluster_cpus = int(ray.cluster_resources().get("CPU", 0))
        num_workers = num_workers or max(1, cluster_cpus)
        if num_workers > cluster_cpus:
            raise ValueError(
                f"num_workers={num_workers} needs {num_workers} CPUs, the Ray cluster has {cluster_cpus}: "
                "lower num_workers or add nodes with `ray start --address ...`"
            )
        envs_per_worker = envs_per_worker or math.ceil(env.num_envs / num_workers)
        actor = ray.remote(EvaluationWorker).options(
            num_cpus=1, max_restarts=max_restarts, max_task_retries=max_restarts
        )
        policy_parameters = policy._get_constructor_parameters()
        # The reference is kept, so that a restarted worker reads the same table; the driver reads it from the
        # object store too, without a copy of its own.
        self._noise_ref = ray.put(NoiseTable(noise_table_size).noise)
        self.noise_table = NoiseTable.from_array(ray.get(self._noise_ref))
        self.groups = worker_groups(num_workers)
        self.workers: list[ray.actor.ActorHandle] = []
        for group in self.groups:
            # The members exist before their relay, which gets their actors as a constructor argument.
            members = [
                actor.remote(make_env, envs_per_worker, type(policy), policy_parameters, self._noise_ref)
                for _ in group[1:]
            ]
            relay = actor.remote(make_env, envs_per_worker, type(policy), policy_parameters, self._noise_ref, members)
            self.workers += [relay, *members]
        #: Times of the last evaluation (seconds): ``submit`` (serialising and sending the driver's calls),
        #: ``wait`` (until every result is back, deserialised), ``workers`` (each worker's own time), ``relays``
        #: (each relay called: its ``members`` called and its ``seconds`` relaying them, :class:`RelayResult`).
        self.last_timings: dict[str, Any] = {}

    @classmethod
    def check_arguments(
        cls,
        num_workers: int | None = None,
        envs_per_worker: int | None = None,
        address: str | None = None,
        env_id: EnvMaker | None = None,
        env_kwargs: dict[str, Any] | None = None,
        max_restarts: int = 3,
        noise_table_size: int = 1 << 24,
    ) -> None:
        _check_int("max_restarts", max_restarts, 0)
        _check_int("noise_table_size", noise_table_size, 1)
        for name, value in (("num_workers", num_workers), ("envs_per_worker", envs_per_worker)):
            if value is not None:
                _check_int(name, value, 1)
        if address is not None and not isinstance(address, str):
            raise ValueError(f"address must be None, 'auto' or a Ray cluster address string, got {address!r}")
        if env_id is None and env_kwargs is not None:
            raise ValueError("env_kwargs needs env_id: without it the workers rebuild the training env")

    @property
    def num_workers(self) -> int:
        return len(self.workers)

    def close(self) -> None:
        """Stop the workers, freeing their CPUs (they also stop once this evaluator is garbage-collected)."""
        for worker in self.workers:
            ray.kill(worker)
        self.workers = []

    def worker_pids(self) -> list[int]:
        """:return: the process id of every worker (one round trip each)"""
        return ray.get([worker.pid.remote() for worker in self.workers])

    def evaluate(
        self, candidates: th.Tensor, n_episodes: int, on_step: StepHook, seed: int | None = None
    ) -> Evaluation | None:
        rows = candidates.detach().cpu().numpy()

        def call(indices: np.ndarray, seeds: np.ndarray) -> WorkerCall:
            return WorkerCall("run", (rows[indices], seeds, int(seeds[0])))

        return self._evaluate_jobs(call, len(candidates), n_episodes, on_step, seed)

    def evaluate_batch(
        self, candidates: CandidateBatch, n_episodes: int, on_step: StepHook, seed: int | None = None
    ) -> Evaluation | None:
        """
        Seeded candidates travel as their seed: the weights and the seed go into the object store once, and
        each worker rebuilds its jobs' candidates from its copy of the noise table; others travel as vectors.

        :param candidates: the update's candidates
        :param n_episodes: episodes per candidate
        :param on_step: hook called after every environment step batch (see :data:`StepHook`)
        :param seed: seed of the jobs' seeds (:func:`job_seeds`)
        :return: the evaluation, or None if ``on_step`` stopped it
        """
        if not isinstance(candidates, SeededCandidates):
            return super().evaluate_batch(candidates, n_episodes, on_step, seed=seed)
        batch = ray.put(candidates.with_table(None))

        def call(indices: np.ndarray, seeds: np.ndarray) -> WorkerCall:
            # A top-level argument of the members' calls: Ray hands it to them resolved.
            return WorkerCall("run_seeded", (batch, indices, seeds, int(seeds[0])))

        return self._evaluate_jobs(call, len(candidates), n_episodes, on_step, seed)

    def _evaluate_jobs(
        self,
        call: Callable[[np.ndarray, np.ndarray], WorkerCall],
        n_candidates: int,
        n_episodes: int,
        on_step: StepHook,
        seed: int | None,
    ) -> Evaluation | None:
        """
        Split the jobs into one contiguous block per worker, send each group's calls to its relay and gather the
        results.

        :param call: describes a worker's call, given its jobs' candidate indices and seeds
        :param n_candidates: candidates
        :param n_episodes: episodes per candidate
        :param on_step: hook called after every environment step batch
        :param seed: seed of the jobs' seeds
        :return: the evaluation, or None if ``on_step`` stopped it
        """
        start = time.perf_counter()
        n_jobs = n_candidates * n_episodes
        seeds = job_seeds(seed, n_jobs)
        blocks = [block for block in np.array_split(np.arange(n_jobs), self.num_workers) if len(block)]
        calls = [call(block % n_candidates, seeds[block]) for block in blocks]
        # The workers with jobs are the first ones: a group whose relay has none has none at all.
        groups = [group for group in self.groups if group.start < len(calls)]
        replies = [
            self.workers[group.start].relay.remote(calls[group.start], calls[group.start + 1 : group.stop])
            for group in groups
        ]
        submitted = time.perf_counter()
        relayed = [self._relayed(group, reply, blocks, n_candidates) for group, reply in zip(groups, replies)]
        results = [result for relay in relayed for result in relay.results]
        self.last_timings = {
            "submit": submitted - start,
            "wait": time.perf_counter() - submitted,
            "workers": [result.seconds for result in results],
            "relays": [{"members": len(relay.results) - 1, "seconds": relay.seconds} for relay in relayed],
        }
        returns = np.concatenate([result.episode_returns for result in results])
        lengths = np.concatenate([result.episode_lengths for result in results])
        infos = [info for result in results for info in result.infos]
        final_observations = np.concatenate([result.final_observations for result in results])
        clock = merge_clocks([result.clock for result in results])
        if not replay_episodes(on_step, clock, returns, infos, final_observations):
            return None
        return Evaluation(
            returns.reshape(n_episodes, n_candidates).T, lengths.reshape(n_episodes, n_candidates).T, clock.n_steps
        )

    def _relayed(self, group: range, reply: ray.ObjectRef, blocks: list[np.ndarray], n_candidates: int) -> RelayResult:
        """
        :param group: the group's workers
        :param reply: its relay's reply
        :param blocks: every worker's jobs
        :param n_candidates: candidates
        :return: the group's results
        :raises EvaluationError: naming the failing worker by its index among all workers, and its failing job
        """
        try:
            return ray.get(reply)
        except RayTaskError as error:
            # A relay reports its members' failures and its own jobs'; anything else failed in the relay itself.
            failure = error.cause if isinstance(error.cause, _WorkerFailure) else _WorkerFailure.of(0, error)
        except RayActorError as error:
            failure = _WorkerFailure.of(0, error)
        index = group.start + failure.position
        where = f"Ray worker {index} of {self.num_workers}"
        raise EvaluationError(failure.describe(where, blocks[index], n_candidates)) from None


def default_ray_address() -> str:
    """
    The cluster ``address=None`` joins: the one Ray's own default names (``RAY_ADDRESS``, else the address file
    ``ray_current_cluster`` that ``ray start`` leaves in Ray's temporary folder) if it accepts a connection within
    :data:`ADDRESS_PROBE_SECONDS`, otherwise ``"local"``, a new Ray on this machine (with a warning). The address
    file outlives its cluster (a crash, a reboot, processes killed without ``ray stop``), and ``ray.init`` would
    retry a cluster that is gone for minutes before failing.

    :return: the cluster's address, or ``"local"``
    """
    address = canonicalize_bootstrap_address(None)
    if address is None:
        return "local"
    host, port = parse_address(address)
    try:
        socket.create_connection((host, int(port)), timeout=ADDRESS_PROBE_SECONDS).close()
    except OSError as error:
        warnings.warn(
            f"the Ray cluster at {address} (named by RAY_ADDRESS or by the address file of an earlier `ray start`) "
            f"does not answer ({error}): starting a local Ray; `ray stop` removes a stale address file",
            stacklevel=3,
        )
        return "local"
    return address


def gym_vec_env(env_id: EnvMaker, env_kwargs: dict[str, Any] | None, n_envs: int) -> VecEnv:
    """
    A worker's envs from gymnasium: ``make_vec_env``'s ``DummyVecEnv`` of Monitor-wrapped envs, each of which
    names the seed of its episode in the errors it raises.

    :param env_id: an env id or a picklable factory, as for ``make_vec_env``
    :param env_kwargs: keyword arguments of the env (or of the factory)
    :param n_envs: number of sub-envs
    :return: the VecEnv
    """
    return make_vec_env(env_id, n_envs=n_envs, env_kwargs=env_kwargs, wrapper_class=_EpisodeLabel)


def batch_vec_env(
    env_id: str,
    n_threads: int | None,
    max_episode_steps: int | None,
    env_kwargs: dict[str, Any],
    info_keywords: tuple[str, ...],
    n_envs: int,
) -> VecEnv:
    """
    A worker's batch env: a :class:`~sb3_wp.envs.RolloutVecEnv` of the training env's constructor arguments but its
    number of sub-envs, under a ``VecMonitor`` that writes no file.

    :param env_id: the batch env's ``env_id``
    :param n_threads: its ``n_threads``
    :param max_episode_steps: its ``max_episode_steps``
    :param env_kwargs: its ``env_kwargs``
    :param info_keywords: ``info_keywords`` of the training env's ``VecMonitor``
    :param n_envs: number of sub-envs
    :return: the VecEnv
    """
    batch_env = RolloutVecEnv(env_id, n_envs, n_threads, max_episode_steps, env_kwargs)
    return VecMonitor(batch_env, info_keywords=info_keywords)


def _batch_env(env: VecEnv) -> RolloutVecEnv | None:
    """:return: ``env`` if it is a batch env, the batch env under ``env`` if that is a VecMonitor over one, else None"""
    inner = env.venv if isinstance(env, VecMonitor) else env
    return inner if isinstance(inner, RolloutVecEnv) else None


def _factory_from_spec(env: VecEnv) -> Callable[[], gym.Env]:
    """``gym.make`` of the first sub-env's spec without the Monitor that ``make_vec_env`` adds itself."""
    spec = env.get_attr("spec", indices=0)[0]
    if spec is None:
        raise ValueError(
            "RayEvaluator rebuilds the envs on its workers from their gymnasium spec, and this env has none: "
            "pass evaluator_kwargs=dict(env_id=<a picklable factory>)"
        )
    monitor = f"{Monitor.__module__}:{Monitor.__name__}"
    wrappers = tuple(wrapper for wrapper in spec.additional_wrappers if wrapper.entry_point != monitor)
    unknown = [wrapper.name for wrapper in wrappers if wrapper.kwargs is None]
    if unknown:
        raise ValueError(
            f"RayEvaluator cannot rebuild the env's wrappers {unknown} from its spec: "
            "pass evaluator_kwargs=dict(env_id=<a picklable factory>)"
        )
    return functools.partial(gym.make, dataclasses.replace(spec, additional_wrappers=wrappers))


def _check_int(name: str, value: Any, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


def _describe(error: BaseException) -> str:
    message = " ".join(str(error).split())
    return f"{type(error).__name__}: {message}" if message else type(error).__name__
