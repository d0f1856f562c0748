"""Fitness shaping and top-b directions: the update on known returns, recomputed by hand."""

from typing import ClassVar

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_wp import WeightPerturbation
from sb3_wp.algorithm import PAPER_UPDATE
from sb3_wp.evaluation import VecEnvEvaluator

N_PARAMS, N_PERTURBATIONS, LEARNING_RATE = 4, 6, 0.3


class RecordingEvaluator(VecEnvEvaluator):
    """The VecEnv loop, keeping every batch of candidates and the returns it measured."""

    batches: ClassVar[list] = []

    def evaluate(self, candidates, n_episodes, on_step, seed=None):
        evaluation = super().evaluate(candidates, n_episodes, on_step, seed)
        RecordingEvaluator.batches.append((candidates.double().numpy().copy(), evaluation.returns.copy()))
        return evaluation


def bowl(reward_scale=1.0, noise_std=0.1):
    wrapper = (
        None if reward_scale == 1.0 else (lambda env: gym.wrappers.TransformReward(env, lambda r: reward_scale * r))
    )
    return make_vec_env(
        "sb3_wp/QuadraticBowl-v0",
        n_envs=3,
        seed=0,
        env_kwargs=dict(n_params=N_PARAMS, noise_std=noise_std),
        wrapper_class=wrapper,
    )


def one_update(**kwargs):
    RecordingEvaluator.batches = []
    model = WeightPerturbation(
        "LinearPolicy",
        bowl(),
        n_perturbations=N_PERTURBATIONS,
        learning_rate=LEARNING_RATE,
        evaluator_class=RecordingEvaluator,
        seed=1,
        # The paper's update but for the options under test: the recomputations below start from Eq. 1.
        **{**PAPER_UPDATE, **kwargs},
    )
    model.policy.set_flat_parameters(th.ones(N_PARAMS))
    model.learn(1)
    ((candidates, returns),) = RecordingEvaluator.batches
    step = model.policy.flat_parameters().double().numpy() - 1.0
    return candidates, returns, step


def naive_centered_ranks(values):
    ranks = [
        sum(other < value for other in values) + 0.5 * (sum(other == value for other in values) - 1) for value in values
    ]
    return np.array([rank / (len(values) - 1) - 0.5 for rank in ranks])


def test_std_shaping_divides_eq1_by_the_returns_std():
    candidates, returns, step = one_update(fitness_shaping="std")
    value, candidate_returns = returns[0], returns[1:]
    perturbations = candidates[1:] - candidates[0]
    spread = np.sqrt(np.mean((candidate_returns - np.mean(candidate_returns)) ** 2))
    expected = LEARNING_RATE * sum((r - value) / spread * z for r, z in zip(candidate_returns, perturbations))
    np.testing.assert_allclose(step, expected / N_PERTURBATIONS, rtol=0, atol=1e-6)


def test_centered_ranks_weigh_the_perturbations_by_rank_alone():
    candidates, returns, step = one_update(fitness_shaping="centered_ranks", baseline="none")
    perturbations = candidates - np.ones(N_PARAMS)
    weights = naive_centered_ranks(list(returns))
    expected = LEARNING_RATE * sum(weight * z for weight, z in zip(weights, perturbations)) / N_PERTURBATIONS
    np.testing.assert_allclose(step, expected, rtol=0, atol=1e-6)


@pytest.mark.parametrize("fitness_shaping", ["none", "std"])
def test_top_b_updates_on_the_b_best_pairs(fitness_shaping):
    n_top = 2
    candidates, returns, step = one_update(antithetic=True, n_top=n_top, fitness_shaping=fitness_shaping)
    value, candidate_returns = returns[0], returns[1:]
    plus, minus = candidate_returns[:N_PERTURBATIONS], candidate_returns[N_PERTURBATIONS:]
    perturbations = candidates[1 : N_PERTURBATIONS + 1] - candidates[0]
    ranking = sorted(range(N_PERTURBATIONS), key=lambda pair: max(plus[pair], minus[pair]), reverse=True)
    chosen = ranking[:n_top]
    assert min(max(plus[i], minus[i]) for i in chosen) >= max(max(plus[i], minus[i]) for i in ranking[n_top:])
    spread = np.std(np.concatenate([plus[chosen], minus[chosen]])) if fitness_shaping == "std" else 1.0
    expected = sum(((plus[i] - value) - (minus[i] - value)) / spread * perturbations[i] for i in chosen)
    np.testing.assert_allclose(step, LEARNING_RATE * expected / (2 * n_top), rtol=0, atol=1e-6)


@pytest.mark.parametrize("fitness_shaping", ["std", "centered_ranks"])
def test_shaped_updates_do_not_depend_on_the_reward_scale(fitness_shaping):
    # A power of two scales every return exactly, so shaping that is scale-free gives the same bits.
    def trained(reward_scale):
        model = WeightPerturbation(
            "LinearPolicy", bowl(reward_scale), fitness_shaping=fitness_shaping, learning_rate=0.05, seed=0
        )
        model.policy.set_flat_parameters(th.ones(N_PARAMS))
        model.learn(90)
        return model.policy.parameters_to_vector()

    np.testing.assert_array_equal(trained(1.0), trained(1024.0))


def test_unshaped_updates_do_depend_on_the_reward_scale():
    def trained(reward_scale):
        model = WeightPerturbation("LinearPolicy", bowl(reward_scale), learning_rate=0.05, seed=0, **PAPER_UPDATE)
        model.policy.set_flat_parameters(th.ones(N_PARAMS))
        model.learn(90)
        return model.policy.parameters_to_vector()

    assert not np.array_equal(trained(1.0), trained(1024.0))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(fitness_shaping="rank"), "fitness_shaping must be one of"),
        (dict(antithetic=False, n_top=2), "n_top selects antithetic pairs"),
        (dict(antithetic=True, n_top=0), "n_top must be an integer >= 1"),
        (dict(antithetic=True, n_top=7), "n_top must be at most n_perturbations = 6"),
        (dict(antithetic=True, n_top=2.0), "n_top must be an integer"),
    ],
)
def test_bad_values_are_rejected_by_name(kwargs, match):
    with pytest.raises(ValueError, match=match):
        WeightPerturbation("LinearPolicy", bowl(), n_perturbations=N_PERTURBATIONS, **kwargs)


@pytest.mark.parametrize(
    "options",
    [
        dict(fitness_shaping="std", antithetic=True, n_top=3),
        dict(fitness_shaping="centered_ranks", baseline="none"),
        dict(fitness_shaping="std", baseline="moving_average"),
    ],
)
def test_resume_with_the_options_on_is_bitwise(tmp_path, options):
    kwargs = dict(n_perturbations=N_PERTURBATIONS, learning_rate=0.05, seed=2, **options)
    steps_per_update = WeightPerturbation("LinearPolicy", bowl(), **kwargs).learn(1).num_timesteps
    straight = WeightPerturbation("LinearPolicy", bowl(), **kwargs)
    straight.learn(10 * steps_per_update)
    first = WeightPerturbation("LinearPolicy", bowl(), **kwargs)
    first.learn(4 * steps_per_update)
    first.save(tmp_path / "half.zip")
    resumed = WeightPerturbation.load(tmp_path / "half.zip", env=bowl())
    resumed.learn(6 * steps_per_update, reset_num_timesteps=False)
    assert resumed.num_timesteps == straight.num_timesteps
    np.testing.assert_array_equal(resumed.policy.parameters_to_vector(), straight.policy.parameters_to_vector())
