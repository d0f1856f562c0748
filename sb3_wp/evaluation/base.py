"""The candidate-evaluation interface: parameter vectors in, episodic returns and env-step counts out.

The weight-perturbation update only needs the returns of a batch of candidate parameter vectors.
:class:`CandidateEvaluator` is that one small interface; the back-ends implementing it (the VecEnv
loop, open-loop rollouts in C threads, Ray workers) live beside this module and leave the update
untouched.
"""

from __future__ import annotations

import heapq
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecEnv

from sb3_wp.distributions import PerturbationDistribution
from sb3_wp.policies.base import PerturbablePolicy
from sb3_wp.rng import NoiseTable, TorchRNG

#: Called after every vector step with the number of env steps it took and the step's
#: ``dones``, ``infos``, ``rewards``, ``new_obs`` and ``jobs`` (the job each sub-env ran during the step,
#: -1 for an idle one); returning False stops the evaluation. Back-ends that simulate whole episodes at once
#: call it after the batch, once per vector step of the loop that would have run them (:func:`replay_episodes`),
#: so that SB3's callbacks count ``n_calls`` as on the step API.
StepHook = Callable[[int, dict[str, Any]], bool]


@dataclass(frozen=True)
class Evaluation:
    """
    Outcome of evaluating K candidates for ``n_episodes`` episodes each.

    :param episode_returns: undiscounted return of every episode, shape ``(K, n_episodes)``
    :param episode_lengths: length of every episode, shape ``(K, n_episodes)``
    :param n_steps: env steps taken, including those of sub-envs left idle at the end
    """

    episode_returns: np.ndarray
    episode_lengths: np.ndarray
    n_steps: int

    @property
    def returns(self) -> np.ndarray:
        """Mean return per candidate, shape ``(K,)``."""
        return self.episode_returns.mean(axis=1)


class CandidateBatch(ABC):
    """
    The candidates of one update: the weights ``w`` (first, unperturbed, with the value baseline), then
    ``w + z_i`` for the ``n_candidates`` perturbations ``z_i`` (``w - z_i`` after all ``w + z_i`` when antithetic).

    :param weights: ``w``, float64 tensor of shape ``(n_params,)``
    :param with_value: whether candidate 0 is ``w`` itself
    """

    def __init__(self, weights: th.Tensor, with_value: bool) -> None:
        self.weights = weights
        self.with_value = with_value

    @property
    @abstractmethod
    def n_candidates(self) -> int:
        """Perturbed candidates (``w`` itself not counted)."""

    def __len__(self) -> int:
        return self.n_candidates + self.with_value

    @abstractmethod
    def vectors(self, indices: np.ndarray | None = None) -> th.Tensor:
        """
        :param indices: candidates to build (None: all), indices into the batch (``w`` included)
        :return: their parameter vectors, float64 tensor of shape ``(len(indices), n_params)``
        """

    @abstractmethod
    def perturbations(self, kept: np.ndarray) -> Any:
        """
        :param kept: perturbed candidates, indices into the ``n_candidates``
        :return: their perturbations ``z``: anything with ``numpy()`` giving shape ``(len(kept), n_params)``
        """

    @abstractmethod
    def weighted_sum(self, coefficients: th.Tensor, kept: np.ndarray) -> th.Tensor:
        """
        :param coefficients: one per kept perturbation, float64 tensor of shape ``(len(kept),)``
        :param kept: perturbed candidates, indices into the ``n_candidates``
        :return: ``Σ_j coefficients_j z_kept_j``, float64 tensor of shape ``(n_params,)``
        """


class DenseCandidates(CandidateBatch):
    """
    Candidates whose perturbations are held as one array, drawn with the distribution's :meth:`sample`.

    :param weights: ``w``, float64 tensor of shape ``(n_params,)``
    :param perturbations: ``z``, float64 tensor of shape ``(n_candidates, n_params)``
    :param with_value: whether candidate 0 is ``w`` itself
    """

    def __init__(self, weights: th.Tensor, perturbations: th.Tensor, with_value: bool) -> None:
        super().__init__(weights, with_value)
        self._perturbations = perturbations

    @property
    def n_candidates(self) -> int:
        return len(self._perturbations)

    def vectors(self, indices: np.ndarray | None = None) -> th.Tensor:
        candidates = self.weights + self._perturbations
        if self.with_value:
            candidates = th.cat([self.weights.unsqueeze(0), candidates])
        return candidates if indices is None else candidates[th.as_tensor(indices)]

    def perturbations(self, kept: np.ndarray) -> th.Tensor:
        return self._perturbations[th.as_tensor(kept)]

    def weighted_sum(self, coefficients: th.Tensor, kept: np.ndarray) -> th.Tensor:
        return coefficients @ self.perturbations(kept)


class SeededCandidates(CandidateBatch):
    """
    Candidates described by a seed: perturbation ``i < n_perturbations`` is the distribution's
    :meth:`~sb3_wp.distributions.PerturbationDistribution.transform` of row ``i`` of a noise table, at the
    ``i``-th offset drawn from ``seed``, and perturbation ``n_perturbations + i`` its negative (antithetic).

    Any process holding the same table rebuilds any candidate from its index, so the candidates travel as a
    seed and the driver's update is one pass over the rows (:meth:`weighted_sum`), no ``K × n_params`` array.

    :param weights: ``w``, float64 tensor of shape ``(n_params,)``
    :param distribution: the distribution at this update (a copy: its later updates do not change the batch)
    :param seed: the update's seed
    :param n_perturbations: distinct perturbations
    :param antithetic: whether each is also evaluated with its sign flipped
    :param with_value: whether candidate 0 is ``w`` itself
    :param table: the noise table (None while the batch travels to a worker that holds its own)
    """

    def __init__(
        self,
        weights: th.Tensor,
        distribution: PerturbationDistribution,
        seed: int,
        n_perturbations: int,
        antithetic: bool,
        with_value: bool,
        table: NoiseTable | None,
    ) -> None:
        super().__init__(weights, with_value)
        self.distribution = distribution
        self.seed = seed
        self.n_perturbations = n_perturbations
        self.antithetic = antithetic
        self.table = table

    @property
    def n_candidates(self) -> int:
        return self.n_perturbations * (2 if self.antithetic else 1)

    def with_table(self, table: NoiseTable | None) -> SeededCandidates:
        """:return: the same candidates over ``table`` (None: to send them to processes holding it)"""
        return SeededCandidates(
            self.weights, self.distribution, self.seed, self.n_perturbations, self.antithetic, self.with_value, table
        )

    def offsets(self) -> np.ndarray:
        """:return: the noise table offsets of the ``n_perturbations`` rows, shape ``(n_perturbations,)``"""
        return self._table().offsets(self.seed, self.n_perturbations, len(self.weights))

    def vectors(self, indices: np.ndarray | None = None) -> th.Tensor:
        indices = np.arange(len(self)) if indices is None else np.asarray(indices)
        perturbed = indices >= self.with_value
        vectors = self.weights.repeat(len(indices), 1)
        vectors[th.as_tensor(perturbed)] = self.weights + self.rows(indices[perturbed] - self.with_value)
        return vectors

    def perturbations(self, kept: np.ndarray) -> KeptPerturbations:
        """:return: the kept perturbations, built only if asked for (:meth:`KeptPerturbations.numpy`)"""
        return KeptPerturbations(self, np.asarray(kept))

    def rows(self, kept: np.ndarray) -> th.Tensor:
        """
        :param kept: perturbed candidates, indices into the ``n_candidates``
        :return: their perturbations, float64 tensor of shape ``(len(kept), n_params)``
        """
        kept = np.asarray(kept)
        noise = self._table().rows(self.offsets()[kept % self.n_perturbations], len(self.weights))
        signs = th.as_tensor(np.where(kept < self.n_perturbations, 1.0, -1.0)).unsqueeze(1)
        return signs * self.distribution.transform(noise)

    def weighted_sum(self, coefficients: th.Tensor, kept: np.ndarray) -> th.Tensor:
        kept = np.asarray(kept)
        # A pair's two candidates share a row: w + z and w - z weigh it with c₊ - c₋.
        row_coefficients = np.zeros(self.n_perturbations)
        signs = np.where(kept < self.n_perturbations, 1.0, -1.0)
        np.add.at(row_coefficients, kept % self.n_perturbations, signs * coefficients.numpy())
        return self.distribution.weighted_sum(row_coefficients, self._table(), self.offsets())

    def _table(self) -> NoiseTable:
        if self.table is None:
            raise RuntimeError("these seeded candidates travel without their noise table: use with_table(table)")
        return self.table


@dataclass(frozen=True)
class KeptPerturbations:
    """
    The perturbations behind a seeded update, as callbacks see them (``locals["perturbations"]``): rebuilt from
    the seed when :meth:`numpy` asks for them, so that an update whose callbacks do not look holds none.

    :param candidates: the update's candidates
    :param kept: the kept perturbed candidates, indices into the ``n_candidates``
    """

    candidates: SeededCandidates
    kept: np.ndarray

    def __len__(self) -> int:
        return len(self.kept)

    def numpy(self) -> np.ndarray:
        """:return: the perturbations, float64 array of shape ``(len(kept), n_params)``"""
        return self.candidates.rows(self.kept).numpy()


def sample_candidates(
    distribution: PerturbationDistribution,
    weights: th.Tensor,
    n_perturbations: int,
    antithetic: bool,
    with_value: bool,
    rng: TorchRNG,
    noise_table: NoiseTable | None,
) -> CandidateBatch:
    """
    Draw the candidates of one update from ``rng``: without a noise table, the distribution's :meth:`sample`
    (``n_perturbations × n_params`` draws); with one, a single seed (:class:`SeededCandidates`).

    :param distribution: the perturbation distribution
    :param weights: ``w``, float64 tensor of shape ``(n_params,)``
    :param n_perturbations: distinct perturbations
    :param antithetic: whether each is also evaluated with its sign flipped
    :param with_value: whether candidate 0 is ``w`` itself
    :param rng: the algorithm's random source
    :param noise_table: the evaluator's :attr:`CandidateEvaluator.noise_table`
    :return: the candidates
    """
    if noise_table is not None:
        seed = rng.draw_seed()
        snapshot = distribution.snapshot()
        return SeededCandidates(weights, snapshot, seed, n_perturbations, antithetic, with_value, noise_table)
    perturbations = distribution.sample(n_perturbations, rng.generator)
    if antithetic:
        perturbations = th.cat([perturbations, -perturbations])
    return DenseCandidates(weights, perturbations, with_value)


class CandidateEvaluator(ABC):
    """
    Evaluates candidate parameter vectors of a policy in an environment.

    :param env: the environment
    :param policy: the policy whose parameter vectors the candidates are
    """

    #: Whether ``on_step``'s ``new_obs`` and ``rewards`` are those of every vector step (the observations the
    #: policies act on), rather than replayed from whole episodes, which give each episode's final observation
    #: and return only (:func:`replay_episodes`). Either way ``on_step`` is called once per vector step.
    reports_every_step: ClassVar[bool] = True
    #: Where an update's candidates come from (:func:`sample_candidates`): None, the distribution's own draws; a
    #: :class:`~sb3_wp.rng.NoiseTable`, one seed per update. :class:`~sb3_wp.evaluation.ray_workers.RayEvaluator`
    #: sets one; setting an equal one on another evaluator gives its candidates, and so its weights.
    noise_table: NoiseTable | None = None

    def __init__(self, env: VecEnv, policy: PerturbablePolicy) -> None:
        self.env = env
        self.policy = policy

    @classmethod
    def check_arguments(cls, **kwargs: Any) -> None:
        """
        Refuse bad values of the constructor's arguments besides the env and the policy, before any work starts
        (:class:`~sb3_wp.WeightPerturbation` calls it at its construction); a subclass with such arguments checks
        them here and calls it from its ``__init__``.

        :param kwargs: the arguments, by name (those not given take their defaults)
        :raises ValueError: naming the argument and what it accepts
        """
        return None

    @abstractmethod
    def evaluate(
        self, candidates: th.Tensor, n_episodes: int, on_step: StepHook, seed: int | None = None
    ) -> Evaluation | None:
        """
        :param candidates: parameter vectors, shape ``(K, n_params)``
        :param n_episodes: episodes per candidate
        :param on_step: hook called after every environment step batch (see :data:`StepHook`)
        :param seed: if given, the environment is seeded with it before the evaluation starts, which
            makes the evaluation a function of ``(candidates, seed)``
        :return: the evaluation, or None if ``on_step`` stopped it
        """

    def evaluate_batch(
        self, candidates: CandidateBatch, n_episodes: int, on_step: StepHook, seed: int | None = None
    ) -> Evaluation | None:
        """
        :meth:`evaluate` of an update's candidates, built here as vectors of the policy's dtype and device
        (a back-end that can build them where it runs them overrides this).

        :param candidates: the update's candidates
        :param n_episodes: episodes per candidate
        :param on_step: hook called after every environment step batch (see :data:`StepHook`)
        :param seed: as for :meth:`evaluate`
        :return: the evaluation, or None if ``on_step`` stopped it
        """
        vectors = candidates.vectors().to(device=self.policy.device, dtype=self.policy.dtype)
        return self.evaluate(vectors, n_episodes, on_step, seed=seed)


@dataclass(frozen=True)
class StepClock:
    """
    The vector steps of an evaluation: the env steps each took, and where and when each episode ended.

    A sub-env runs its jobs back to back from the first vector step, in the order in which they end.

    :param step_counts: env steps of every vector step, shape ``(T,)``
    :param end_steps: vector step (counted from 1) at which each job's episode ended, shape ``(J,)``
    :param env_indices: sub-env each job ran on, shape ``(J,)``
    :param n_envs: sub-envs stepped side by side
    """

    step_counts: np.ndarray
    end_steps: np.ndarray
    env_indices: np.ndarray
    n_envs: int

    @property
    def n_steps(self) -> int:
        """Env steps of all vector steps."""
        return int(self.step_counts.sum())


def queue_clock(episode_lengths: np.ndarray, n_envs: int, count_idle: bool) -> StepClock:
    """
    The clock of :class:`~sb3_wp.evaluation.VecEnvEvaluator`'s loop running episodes of these lengths on
    ``n_envs`` sub-envs: job ``j < n_envs`` starts on sub-env ``j``, and a sub-env whose episode ends takes
    the next pending job (sub-envs ending at the same step in index order).

    :param episode_lengths: length of every job's episode, shape ``(J,)``
    :param n_envs: sub-envs
    :param count_idle: whether the sub-envs left without a job count their steps, as the loop counts them
        (every vector step then takes ``n_envs`` env steps), or only the sub-envs running a job do (a back-end
        that simulates the jobs alone, whose env steps are the episodes' lengths)
    :return: the clock
    """
    lengths = np.asarray(episode_lengths, dtype=np.int64)
    n_jobs = len(lengths)
    end_steps = np.empty(n_jobs, dtype=np.int64)
    env_indices = np.empty(n_jobs, dtype=np.int64)
    job_of_env = list(range(min(n_envs, n_jobs)))
    # (end step, sub-env): popped in the loop's order, sub-envs ending at one step in index order.
    running = [(int(lengths[job]), job) for job in job_of_env]
    heapq.heapify(running)
    next_job = len(running)
    while running:
        end_step, env_index = heapq.heappop(running)
        job = job_of_env[env_index]
        end_steps[job], env_indices[job] = end_step, env_index
        if next_job < n_jobs:
            job_of_env[env_index] = next_job
            heapq.heappush(running, (end_step + int(lengths[next_job]), env_index))
            next_job += 1
    n_vector_steps = int(end_steps.max(initial=0))
    if count_idle:
        step_counts = np.full(n_vector_steps, n_envs, dtype=np.int64)
    else:
        last_ends = np.zeros(n_envs, dtype=np.int64)
        np.maximum.at(last_ends, env_indices, end_steps)
        # Sub-envs still running a job at step s: those whose last episode ends at s or later.
        steps = np.arange(1, n_vector_steps + 1)
        step_counts = n_envs - np.searchsorted(np.sort(last_ends), steps, side="left")
    return StepClock(step_counts, end_steps, env_indices, n_envs)


def merge_clocks(clocks: Sequence[StepClock]) -> StepClock:
    """
    The clock of back-ends that ran side by side from the same start, each its own block of jobs (Ray's workers):
    one VecEnv with all their sub-envs in order, whose vector step ``t`` takes the env steps of step ``t`` of
    every clock still running.

    :param clocks: the back-ends' clocks, in the order of their blocks of jobs
    :return: the clock of all the jobs, in that order
    """
    step_counts = np.zeros(max(len(clock.step_counts) for clock in clocks), dtype=np.int64)
    env_offset = 0
    env_indices = []
    for clock in clocks:
        step_counts[: len(clock.step_counts)] += clock.step_counts
        env_indices.append(clock.env_indices + env_offset)
        env_offset += clock.n_envs
    end_steps = np.concatenate([clock.end_steps for clock in clocks])
    return StepClock(step_counts, end_steps, np.concatenate(env_indices), env_offset)


class EpisodeRecorder:
    """
    A :data:`StepHook` that records what :func:`replay_episodes` needs of the steps it sees: their clock, and
    every job's final ``info`` and observation (``info["terminal_observation"]`` where the VecEnv gives one).

    :param n_jobs: jobs of the evaluation
    :param observation_shape: shape of one observation
    """

    def __init__(self, n_jobs: int, observation_shape: tuple[int, ...]) -> None:
        self.infos: list[dict[str, Any]] = [{} for _ in range(n_jobs)]
        self.final_observations = np.zeros((n_jobs, *observation_shape))
        self._step_counts: list[int] = []
        self._end_steps = np.zeros(n_jobs, dtype=np.int64)
        self._env_indices = np.zeros(n_jobs, dtype=np.int64)
        self._n_envs = 0

    def __call__(self, n_env_steps: int, step_locals: dict[str, Any]) -> bool:
        self._step_counts.append(n_env_steps)
        dones = step_locals["dones"]
        self._n_envs = len(dones)
        if not np.count_nonzero(dones):
            return True
        for env_index in np.flatnonzero(dones):
            job = step_locals["jobs"][env_index]
            if job >= 0:
                info = step_locals["infos"][env_index]
                self.infos[job] = info
                self.final_observations[job] = info.get("terminal_observation", step_locals["new_obs"][env_index])
                self._end_steps[job], self._env_indices[job] = len(self._step_counts), env_index
        return True

    def clock(self) -> StepClock:
        """:return: the clock of the steps seen so far"""
        return StepClock(
            np.array(self._step_counts, dtype=np.int64), self._end_steps.copy(), self._env_indices.copy(), self._n_envs
        )


def replay_episodes(
    on_step: StepHook,
    clock: StepClock,
    episode_returns: np.ndarray,
    infos: list[dict[str, Any]],
    final_observations: np.ndarray,
) -> bool:
    """
    Report episodes simulated as a batch to ``on_step`` as the step API reports them: once per vector step
    of ``clock``, with that step's env steps and ``clock.n_envs``-wide locals. An episode is reported once,
    at its last step: ``dones`` True at its sub-env, its ``info`` (with a Monitor-style ``"episode"`` entry),
    its return as that step's reward and its final observation as ``new_obs``. Elsewhere ``dones`` is False,
    rewards 0, ``infos`` empty and ``new_obs`` NaN (the steps in between were not simulated one by one); the
    episodes of sub-envs left idle are not reported. ``jobs`` is the job each sub-env runs (-1: none). Between
    the steps at which episodes end, the locals are the same read-only arrays: no allocation per step.

    :param on_step: the hook
    :param clock: the vector steps, and where and when each job's episode ended
    :param episode_returns: return of every job, shape ``(J,)``
    :param infos: final ``info`` of every job (with a Monitor-style ``"episode"`` entry)
    :param final_observations: final observation of every job, shape ``(J, *obs_shape)``
    :return: False if ``on_step`` stopped at some step, True otherwise
    """
    n_envs = clock.n_envs
    order = np.lexsort((clock.env_indices, clock.end_steps))
    jobs_of_env: list[list[int]] = [[] for _ in range(n_envs)]
    ending_at: dict[int, list[int]] = {}
    for job in order.tolist():
        jobs_of_env[clock.env_indices[job]].append(job)
        ending_at.setdefault(int(clock.end_steps[job]), []).append(job)
    next_of_env = [iter(env_jobs) for env_jobs in jobs_of_env]
    jobs = _read_only(np.array([next(env_jobs, -1) for env_jobs in next_of_env]))
    no_dones = _read_only(np.zeros(n_envs, dtype=bool))
    no_rewards = _read_only(np.zeros(n_envs))
    unknown_obs = _read_only(np.full((n_envs, *final_observations.shape[1:]), np.nan))
    no_infos = [{} for _ in range(n_envs)]
    quiet = {"dones": no_dones, "infos": no_infos, "rewards": no_rewards, "new_obs": unknown_obs, "jobs": jobs}
    for step, n_env_steps in enumerate(clock.step_counts.tolist(), start=1):
        ending = ending_at.get(step)
        if ending is None:
            if not on_step(n_env_steps, quiet):
                return False
            continue
        env_indices = clock.env_indices[ending]
        dones = np.zeros(n_envs, dtype=bool)
        dones[env_indices] = True
        rewards = np.zeros(n_envs)
        rewards[env_indices] = episode_returns[ending]
        new_obs = unknown_obs.copy()
        new_obs[env_indices] = final_observations[ending]
        step_infos: list[dict[str, Any]] = [{} for _ in range(n_envs)]
        for job, env_index in zip(ending, env_indices.tolist(), strict=True):
            step_infos[env_index] = infos[job]
        step_locals = {"dones": dones, "infos": step_infos, "rewards": rewards, "new_obs": new_obs, "jobs": jobs}
        if not on_step(n_env_steps, step_locals):
            return False
        jobs = jobs.copy()
        jobs[env_indices] = [next(next_of_env[env_index], -1) for env_index in env_indices.tolist()]
        quiet["jobs"] = _read_only(jobs)
    return True


def _read_only(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array
