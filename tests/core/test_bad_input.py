"""Bad input is rejected at construction with a message naming the parameter; faults mid-training lose nothing."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

from sb3_wp import WeightPerturbation
from sb3_wp.algorithm import PAPER_UPDATE, NonFiniteReturnError
from sb3_wp.envs import QuadraticBowlEnv


def bowl():
    return make_vec_env("sb3_wp/QuadraticBowl-v0", n_envs=1, env_kwargs=dict(n_params=3))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(noise="uniform"), "noise must be one of"),
        (dict(noise=3), "noise must be one of"),
        (dict(baseline="mean"), "baseline must be one of"),
        (dict(noise_kwargs=dict(sigma=0.0)), "sigma must be a positive"),
        (dict(noise_kwargs=dict(sigma=-1.0)), "sigma must be a positive"),
        (dict(noise_kwargs=dict(sigma=float("nan"))), "sigma must be a positive"),
        (dict(noise_kwargs=dict(sigma=float("inf"))), "sigma must be a positive"),
        (dict(noise="shell", noise_kwargs=dict(radius=0.0)), "radius must be a positive"),
        (dict(noise="shell", noise_kwargs=dict(radius=float("nan"))), "radius must be a positive"),
        (dict(noise_kwargs=dict(radius=1.0)), r"noise_kwargs \['radius'\] not accepted"),
        (dict(noise_kwargs=[0.1]), "noise_kwargs must be a dict"),
        (dict(n_perturbations=0), "n_perturbations must be an integer >= 1"),
        (dict(n_perturbations=2.5), "n_perturbations must be an integer >= 1"),
        (dict(n_eval_episodes=0), "n_eval_episodes must be an integer >= 1"),
        (dict(learning_rate=0.0), "learning_rate must be a positive"),
        (dict(learning_rate=-0.1), "learning_rate must be a positive"),
        (dict(learning_rate=float("nan")), "learning_rate must be a positive"),
        (dict(learning_rate=lambda _: -1.0), r"learning_rate\(1.0\) must be a positive"),
        (dict(baseline_momentum=1.0), "baseline_momentum must be a number in"),
        (dict(antithetic="yes"), "antithetic must be a bool"),
        (dict(policy_kwargs=dict(net_arch=[4])), r"policy_kwargs \['net_arch'\] not accepted by LinearPolicy"),
    ],
)
def test_bad_constructor_arguments(kwargs, match):
    # Anchored: the message starts with the parameter's name.
    with pytest.raises(ValueError, match=f"^{match}"):
        WeightPerturbation("LinearPolicy", bowl(), **kwargs)


def test_bad_sigma_schedule_is_caught_at_construction():
    with pytest.raises(ValueError, match="sigma"):
        WeightPerturbation("LinearPolicy", bowl(), noise_kwargs=dict(sigma=lambda _: 0.0))


@pytest.mark.parametrize(
    "evaluator_kwargs, message",
    [
        (dict(num_workers=0), "num_workers must be an integer >= 1, got 0"),
        (dict(num_workers="two"), "num_workers must be an integer >= 1, got 'two'"),
        (dict(envs_per_worker=1.5), "envs_per_worker must be an integer >= 1, got 1.5"),
        (dict(max_restarts=-1), "max_restarts must be an integer >= 0, got -1"),
        (dict(address=6379), "address must be None, 'auto' or a Ray cluster address string, got 6379"),
        (dict(env_kwargs={}), "env_kwargs needs env_id: without it the workers rebuild the training env"),
    ],
)
def test_bad_evaluator_kwargs_values_are_refused_at_construction(evaluator_kwargs, message):
    ray = pytest.importorskip("ray")
    was_running = ray.is_initialized()
    with pytest.raises(ValueError) as error:
        WeightPerturbation("LinearPolicy", bowl(), evaluator="ray", evaluator_kwargs=evaluator_kwargs)
    assert str(error.value) == message
    # Refused before any work: no Ray started for it.
    assert ray.is_initialized() == was_running


def test_unknown_policy():
    with pytest.raises(ValueError, match="Policy"):
        WeightPerturbation("CnnPolicy", bowl())


def test_unsupported_action_space():
    class MultiBinaryEnv(gym.Env):
        observation_space = gym.spaces.Box(-1, 1, (2,))
        action_space = gym.spaces.MultiBinary(3)

    with pytest.raises(ValueError, match="action spaces"):
        WeightPerturbation("LinearPolicy", MultiBinaryEnv())


def test_unsupported_observation_space():
    class DiscreteObsEnv(gym.Env):
        observation_space = gym.spaces.Discrete(3)
        action_space = gym.spaces.Box(-1, 1, (2,))

    with pytest.raises(ValueError, match="Box observation_space"):
        WeightPerturbation("LinearPolicy", DiscreteObsEnv())


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(n_params=0), "n_params must be an integer >= 1"),
        (dict(n_params=2.0), "n_params must be an integer >= 1"),
        (dict(matrix=np.ones((2, 3))), "matrix must be square"),
        (dict(matrix=np.array([[1.0, 2.0], [0.0, 1.0]])), "matrix must be symmetric"),
        (dict(matrix=np.array([[1.0, 0.0], [0.0, -1.0]])), "matrix must be positive semi-definite"),
        (dict(matrix=np.array([[1.0, np.nan], [np.nan, 1.0]])), "matrix must be finite"),
        (dict(matrix="diagonal"), "matrix must be"),
        (dict(noise_std=-1.0), "noise_std must be"),
        (dict(action_bound=0.0), "action_bound must be"),
        (dict(render_mode="human"), "render_mode must be"),
    ],
)
def test_bad_bowl_arguments(kwargs, match):
    kwargs = dict(n_params=2) | kwargs
    with pytest.raises(ValueError, match=f"^{match}"):
        QuadraticBowlEnv(**kwargs)


class NaNAfter(gym.Wrapper):
    """Returns a NaN reward from the given env step on (a simulator blowing up)."""

    def __init__(self, env, after: int):
        super().__init__(env)
        self.after, self.count = after, 0

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        self.count += 1
        return obs, (np.nan if self.count > self.after else reward), terminated, truncated, info


def test_nan_return_raises_names_candidate_and_keeps_last_good_weights(tmp_path):
    env = make_vec_env(lambda: NaNAfter(QuadraticBowlEnv(n_params=3), after=12), n_envs=1)
    model = WeightPerturbation("LinearPolicy", env, n_perturbations=3, seed=0, **PAPER_UPDATE)
    model.policy.load_from_vector(np.ones(3))
    with pytest.raises(NonFiniteReturnError, match=r"update 4; the update was not applied") as error:
        model.learn(1_000)
    assert "the unperturbed weights" in str(error.value)
    weights = model.policy.parameters_to_vector()
    assert np.all(np.isfinite(weights))
    assert model._n_updates == 3
    model.save(tmp_path / "after_nan.zip")
    np.testing.assert_array_equal(
        WeightPerturbation.load(tmp_path / "after_nan.zip").policy.parameters_to_vector(), weights
    )


def test_nan_in_a_perturbed_candidate_is_named():
    env = make_vec_env(lambda: NaNAfter(QuadraticBowlEnv(n_params=3), after=2), n_envs=1)
    model = WeightPerturbation("LinearPolicy", env, n_perturbations=3, seed=0, **PAPER_UPDATE)
    with pytest.raises(NonFiniteReturnError, match="candidate 2 returned nan during update 1"):
        model.learn(100)


def test_keyboard_interrupt_leaves_a_consistent_saveable_model(tmp_path):
    class Interrupt(BaseCallback):
        def _on_step(self):
            if self.n_calls == 7:
                raise KeyboardInterrupt
            return True

    model = WeightPerturbation("LinearPolicy", make_vec_env("Pendulum-v1", n_envs=2, seed=0), seed=0)
    model.learn(400)
    weights = model.policy.parameters_to_vector()
    with pytest.raises(KeyboardInterrupt):
        model.learn(10_000, callback=Interrupt(), reset_num_timesteps=False)
    np.testing.assert_array_equal(model.policy.parameters_to_vector(), weights)
    model.save(tmp_path / "interrupted.zip")
    loaded = WeightPerturbation.load(tmp_path / "interrupted.zip", env=make_vec_env("Pendulum-v1", n_envs=2))
    np.testing.assert_array_equal(loaded.policy.parameters_to_vector(), weights)
    loaded.learn(400, reset_num_timesteps=False)
    assert np.all(np.isfinite(loaded.policy.parameters_to_vector()))


@pytest.mark.parametrize("rows, width", [(3, -1), (3, +1), (0, 0), (None, 0), (2, "extra axis")])
def test_candidates_of_another_shape_than_the_policys_are_refused_before_any_step(rows, width):
    model = WeightPerturbation("LinearPolicy", bowl(), seed=0)
    n_params = model.policy.n_params
    shape = (n_params,) if rows is None else (rows, n_params, 1) if width == "extra axis" else (rows, n_params + width)
    with pytest.raises(ValueError) as error:
        model.evaluate_candidates(th.zeros(shape))
    assert str(error.value) == (
        f"candidates must have shape (K, {n_params}) with K >= 1 (one parameter vector of the policy per row), "
        f"got {shape}"
    )
    assert model.num_timesteps == 0 and model.evaluator is None
