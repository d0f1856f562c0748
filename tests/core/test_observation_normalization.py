"""Observation normalisation frozen during an update and refreshed between updates (ARS V2)."""

import numpy as np
import pytest
import torch as th
import yaml
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from sb3_wp import WeightPerturbation
from sb3_wp.algorithm import PAPER_UPDATE
from sb3_wp.zoo import train


def pendulum(n_envs=5):
    return make_vec_env("Pendulum-v1", n_envs=n_envs, seed=0)


def normalized_model(env=None, **kwargs):
    # The paper's update, 5 candidates (4 + the value rollout) per update, with the normalisation on.
    kwargs = {
        **PAPER_UPDATE,
        "normalize_observations": True,
        "n_perturbations": 4,
        "learning_rate": 0.05,
        "seed": 0,
        **kwargs,
    }
    return WeightPerturbation("LinearPolicy", env or pendulum(), **kwargs)


class StatisticsSpy(BaseCallback):
    """
    Per update (5 candidates on 5 sub-envs: 1 000 steps), the statistics in force at every vector step;
    and every observation the steps returned.
    """

    def __init__(self):
        super().__init__()
        self.seen_per_update, self.observations = [[]], []

    def _on_step(self):
        policy = self.model.policy
        self.seen_per_update[-1].append((policy.observation_mean.clone(), policy.observation_var.clone()))
        self.observations.append(np.array(self.locals["new_obs"], dtype=np.float64))
        return True

    def _on_rollout_end(self):
        self.seen_per_update.append([])


def test_every_candidate_of_an_update_sees_the_same_statistics():
    model, spy = normalized_model(), StatisticsSpy()
    model.learn(5 * 5 * 200, callback=spy)
    per_update = [steps for steps in spy.seen_per_update if steps]
    assert len(per_update) == model._n_updates >= 4
    for steps in per_update:
        first_mean, first_var = steps[0]
        assert all(th.equal(mean, first_mean) and th.equal(var, first_var) for mean, var in steps)
    # ... and they are refreshed between updates.
    assert not th.equal(per_update[0][0][0], per_update[1][0][0])


def test_the_statistics_are_those_of_every_state_visited():
    model, spy = normalized_model(), StatisticsSpy()
    model.learn(4 * 5 * 200, callback=spy)
    visited = np.concatenate(spy.observations)
    policy = model.policy
    # The identity prior weighs 1e-4 observations against thousands: invisible at this tolerance.
    np.testing.assert_allclose(policy.observation_mean.numpy(), visited.mean(axis=0), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(policy.observation_var.numpy(), visited.var(axis=0), rtol=1e-6)
    assert float(policy.observation_count) == pytest.approx(len(visited) + 1e-4)


def test_predict_after_load_normalises_identically(tmp_path):
    model = normalized_model()
    model.learn(3 * 5 * 200)
    model.save(tmp_path / "model.zip")
    loaded = WeightPerturbation.load(tmp_path / "model.zip")
    obs = np.random.default_rng(0).uniform(-1, 1, size=(16, 3)).astype(np.float32)
    np.testing.assert_array_equal(loaded.predict(obs)[0], model.predict(obs)[0])
    # The action by hand: W (o - μ) / sqrt(v + 1e-8), clipped to the action bounds.
    mean, var = model.policy.observation_mean.numpy(), model.policy.observation_var.numpy()
    weight = model.policy.linear.weight.detach().double().numpy()
    expected = np.clip((obs - mean) / np.sqrt(var + 1e-8) @ weight.T, -2.0, 2.0)
    np.testing.assert_allclose(loaded.predict(obs)[0], expected, rtol=1e-5, atol=1e-5)
    assert not np.allclose(mean, 0.0)


def test_resume_with_normalisation_is_bitwise(tmp_path):
    straight = normalized_model()
    straight.learn(6 * 5 * 200)
    first = normalized_model()
    first.learn(2 * 5 * 200)
    first.save(tmp_path / "half.zip")
    resumed = WeightPerturbation.load(tmp_path / "half.zip", env=pendulum())
    resumed.learn(4 * 5 * 200, reset_num_timesteps=False)
    assert resumed.num_timesteps == straight.num_timesteps
    np.testing.assert_array_equal(resumed.policy.parameters_to_vector(), straight.policy.parameters_to_vector())
    np.testing.assert_array_equal(resumed.policy.observation_var.numpy(), straight.policy.observation_var.numpy())


def test_double_normalisation_and_raw_coordinate_policies_are_refused():
    with pytest.raises(ValueError, match="normalise the observations twice"):
        normalized_model(VecNormalize(pendulum(), norm_obs=True))
    normalized_model(VecNormalize(pendulum(), norm_obs=False, norm_reward=True))
    with pytest.raises(ValueError, match="normalize_observations=True needs a policy that takes"):
        WeightPerturbation(
            "BarycentricPolicy",
            pendulum(),
            normalize_observations=True,
            policy_kwargs=dict(low=[-1, -1, -8], high=[1, 1, 8], n_points=[2, 2, 2]),
        )
    with pytest.raises(ValueError, match="normalize_observations must be a bool"):
        normalized_model(normalize_observations="yes")
    with pytest.raises(ValueError, match="normalize_observations=True on a VecNormalize"):
        normalized_model().set_env(VecNormalize(pendulum()))
    assert not WeightPerturbation("LinearPolicy", pendulum()).policy.normalize_observations


def test_zoo_yaml_turns_it_on(tmp_path):
    entry = {"n_envs": 3, "n_timesteps": 3000, "policy": "LinearPolicy", "normalize_observations": True}
    config = tmp_path / "wp.yml"
    config.write_text(yaml.safe_dump({"Pendulum-v1": entry}))
    code = train(
        ["--env", "Pendulum-v1", "-conf", str(config), "-f", str(tmp_path / "logs"), "--seed", "0",
         "--eval-freq", "-1", "--verbose", "0"]
    )  # fmt: skip
    assert code == 0
    model = WeightPerturbation.load(tmp_path / "logs" / "wp" / "Pendulum-v1_1" / "Pendulum-v1.zip")
    assert model.normalize_observations and float(model.policy.observation_count) > 1000


def test_evaluators_that_replay_whole_episodes_are_refused():
    from sb3_wp.evaluation import VecEnvEvaluator, resolve_evaluator

    assert not resolve_evaluator("open_loop").reports_every_step
    assert not resolve_evaluator("ray").reports_every_step
    assert resolve_evaluator("vec_env").reports_every_step

    class EpisodesOnly(VecEnvEvaluator):
        reports_every_step = False

    model = normalized_model(evaluator=EpisodesOnly)
    with pytest.raises(ValueError, match="EpisodesOnly replays whole episodes, with their final observations only"):
        model.learn(1)
    assert model.num_timesteps == 0


def test_the_batched_forward_normalises_to_the_same_bits_as_predict():
    # batched_actions normalises in numpy, predict in torch: the same float32 operations in the same order.
    model = normalized_model()
    model.learn(2 * 5 * 200)
    assert not np.allclose(model.policy.observation_mean.numpy(), 0.0)
    obs = np.random.default_rng(1).uniform(-8, 8, size=(32, 3)).astype(np.float32)
    params = model.policy.flat_parameters().expand(len(obs), -1)
    np.testing.assert_array_equal(model.policy.batched_actions(obs, params), model.predict(obs)[0])


def test_the_batched_forward_follows_every_change_of_the_statistics():
    # The numpy forward keeps its float32 statistics between calls; predict (torch) reads the buffers each time.
    model = normalized_model()
    policy = model.policy
    obs = np.random.default_rng(2).uniform(-8, 8, size=(16, 3)).astype(np.float32)
    params = th.randn(policy.n_params, generator=th.Generator().manual_seed(0))
    policy.load_from_vector(params.numpy())
    stacked = params.expand(len(obs), -1)

    def check():
        np.testing.assert_array_equal(policy.batched_actions(obs, stacked), model.predict(obs)[0])

    check()
    # A new tensor, at version 0 as the one it replaces.
    policy.observation_mean = th.full((3,), -2.0, dtype=th.float64)
    check()
    statistics = policy.observation_statistics()
    statistics.mean, statistics.var = np.array([0.5, -1.0, 2.0]), np.array([4.0, 0.25, 9.0])
    policy.set_observation_statistics(statistics)
    check()
    state = {key: value.clone() for key, value in policy.state_dict().items()}
    state["observation_mean"] += 3.0
    policy.load_state_dict(state)
    check()
    with th.no_grad():
        policy.observation_var.mul_(2.0)
    check()


def test_visited_states_give_the_moments_of_what_was_added():
    from sb3_wp.algorithm import VisitedStates

    states = VisitedStates(obs_dim=2)
    assert states.moments()[0] == 0
    states.add(np.array([[3.0, -2.0]]))
    count, mean, var = states.moments()
    assert count == 1 and mean.tolist() == [3.0, -2.0] and var.tolist() == [0.0, 0.0]
    # float32 observations are summed in float64: near 1e4 a float32 sum of squares would lose the variance.
    rng = np.random.default_rng(0)
    batch = (1e4 + rng.standard_normal((1000, 2))).astype(np.float32)
    states = VisitedStates(obs_dim=2)
    states.add(batch[:, None, :])  # any observation shape is flattened
    count, mean, var = states.moments()
    exact = batch.astype(np.float64)
    assert count == 1000
    np.testing.assert_allclose(mean, exact.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(var, exact.var(axis=0), rtol=1e-6)


def test_set_env_gives_the_next_update_an_evaluator_on_the_new_env():
    model = normalized_model(n_perturbations=2)
    model.learn(400)
    new_env = pendulum()
    model.set_env(new_env)
    model.learn(400, reset_num_timesteps=False)
    assert model.env is new_env and model.evaluator.env is new_env


def test_double_normalisation_is_refused_with_the_whole_message():
    with pytest.raises(ValueError) as error:
        normalized_model(VecNormalize(pendulum()))
    assert str(error.value) == (
        "normalize_observations=True on a VecNormalize with norm_obs=True would normalise the observations "
        "twice: use one of them (VecNormalize(norm_obs=False, norm_reward=...) is fine)"
    )
