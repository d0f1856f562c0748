import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_wp import WeightPerturbation
from sb3_wp.distributions import NOISE_REGISTRY, GaussianPerturbation
from sb3_wp.policies import LinearPolicy, MlpPolicy


def pendulum(n_envs=2):
    return make_vec_env("Pendulum-v1", n_envs=n_envs, seed=0)


@pytest.mark.parametrize("noise", sorted(NOISE_REGISTRY))
def test_save_load_predictions_identical_and_training_continues(tmp_path, noise):
    model = WeightPerturbation("MlpPolicy", pendulum(), noise=noise, policy_kwargs=dict(net_arch=[8]), seed=0)
    model.learn(1_000)
    obs = np.random.default_rng(0).uniform(-1, 1, size=(16, 3)).astype(np.float32)
    expected, _ = model.predict(obs)
    model.save(tmp_path / "model.zip")

    loaded = WeightPerturbation.load(tmp_path / "model.zip", env=pendulum())
    actions, _ = loaded.predict(obs)
    np.testing.assert_array_equal(actions, expected)
    np.testing.assert_array_equal(loaded.policy.parameters_to_vector(), model.policy.parameters_to_vector())
    assert loaded.num_timesteps == model.num_timesteps
    assert type(loaded.distribution) is type(model.distribution)
    loaded.learn(500, reset_num_timesteps=False)
    assert loaded.num_timesteps >= model.num_timesteps + 500


@pytest.mark.parametrize("noise", sorted(NOISE_REGISTRY))
@pytest.mark.parametrize("noise_std", [0.0, 0.3])
@pytest.mark.parametrize("baseline", ["value", "moving_average"])
def test_resume_is_bitwise_identical_to_uninterrupted_run(tmp_path, noise, noise_std, baseline):
    def bowl():
        return make_vec_env(
            "sb3_wp/QuadraticBowl-v0", n_envs=2, seed=0, env_kwargs=dict(n_params=5, noise_std=noise_std)
        )

    # The moving average is state carried across updates: a resume must restore it, not restart it.
    n_perturbations = 5 if baseline == "value" else 6
    kwargs = dict(
        noise=noise,
        n_perturbations=n_perturbations,
        baseline=baseline,
        antithetic=False,
        fitness_shaping="none",
        learning_rate=2.0,
        seed=3,
    )
    # 6 candidates on 2 envs: 6 env steps per update, so 60 and 60 + 42 are update boundaries.
    straight = WeightPerturbation("LinearPolicy", bowl(), **kwargs)
    straight.learn(102)

    first = WeightPerturbation("LinearPolicy", bowl(), **kwargs)
    first.learn(60)
    first.save(tmp_path / "half.zip")
    resumed = WeightPerturbation.load(tmp_path / "half.zip", env=bowl())
    resumed.learn(42, reset_num_timesteps=False)

    assert resumed.num_timesteps == straight.num_timesteps == 102
    np.testing.assert_array_equal(resumed.policy.parameters_to_vector(), straight.policy.parameters_to_vector())
    assert resumed._moving_average_return == straight._moving_average_return


def test_distribution_instance_with_schedule_round_trips(tmp_path):
    noise = GaussianPerturbation(sigma=lambda progress: 0.05 + 0.1 * progress)
    model = WeightPerturbation("LinearPolicy", pendulum(), noise=noise, seed=0)
    model.learn(800)
    model.save(tmp_path / "model.zip")
    loaded = WeightPerturbation.load(tmp_path / "model.zip")
    assert loaded.distribution.sigma == pytest.approx(model.distribution.sigma)
    assert loaded.distribution.progress_remaining == pytest.approx(model.distribution.progress_remaining)


@pytest.mark.parametrize(
    "policy_class, kwargs",
    [(LinearPolicy, {}), (LinearPolicy, dict(bias=True, squash_output=True)), (MlpPolicy, dict(net_arch=[5, 3]))],
)
def test_policy_save_load_round_trip(tmp_path, policy_class, kwargs):
    env = pendulum(1)
    policy = policy_class(env.observation_space, env.action_space, **kwargs)
    policy.set_flat_parameters(th.randn(policy.n_params))
    policy.save(tmp_path / "policy.pth")
    loaded = policy_class.load(tmp_path / "policy.pth")
    obs = np.random.default_rng(1).uniform(-1, 1, size=(10, 3)).astype(np.float32)
    np.testing.assert_array_equal(loaded.predict(obs)[0], policy.predict(obs)[0])
    np.testing.assert_array_equal(loaded.parameters_to_vector(), policy.parameters_to_vector())


def test_load_without_env_predicts(tmp_path):
    model = WeightPerturbation("LinearPolicy", pendulum(), seed=0)
    model.learn(500)
    model.save(tmp_path / "model.zip")
    loaded = WeightPerturbation.load(tmp_path / "model.zip")
    obs = np.zeros((1, 3), dtype=np.float32)
    np.testing.assert_array_equal(loaded.predict(obs)[0], model.predict(obs)[0])
    with pytest.raises(ValueError, match="no env"):
        loaded.evaluate_candidates(loaded.policy.flat_parameters()[None])
