"""WP with an ARS entry's hyperparameters mapped onto its update takes ARS's V2-t step, recomputed by hand."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from rl_zoo3.utils import get_wrapper_class
from stable_baselines3.common.env_util import make_vec_env

from experiments import compare
from experiments.compare import _check_runs, train_and_evaluate, variant_hyperparams
from sb3_wp import WeightPerturbation
from sb3_wp.zoo import ConfigError, config_entries, wp_hyperparams_from_ars, zoo_config
from tests.core.test_fitness_shaping import N_PARAMS, RecordingEvaluator, bowl


def ars_step(plus, minus, deltas, learning_rate, n_top):
    """sb3-contrib ARS's update (Mania et al. 2018, V2-t): the b best pairs, returns std with ddof=1."""
    best = np.maximum(plus, minus)
    chosen = np.argsort(-best, kind="stable")[:n_top]
    spread = np.std(np.concatenate([plus[chosen], minus[chosen]]), ddof=1)
    return learning_rate / (n_top * spread) * ((plus[chosen] - minus[chosen]) @ deltas[chosen])


@pytest.mark.parametrize(("n_delta", "n_top"), [(6, 2), (6, 6), (1, 1)])
def test_mapped_update_is_the_ars_update(n_delta, n_top):
    ars = {"learning_rate": 0.02, "delta_std": 0.05, "n_delta": n_delta, "n_top": n_top, "alive_bonus_offset": 0}
    RecordingEvaluator.batches = []
    model = WeightPerturbation(
        "LinearPolicy", bowl(), evaluator_class=RecordingEvaluator, seed=3, **wp_hyperparams_from_ars(ars)
    )
    model.policy.set_flat_parameters(th.ones(N_PARAMS))
    model.learn(1)
    ((candidates, returns),) = RecordingEvaluator.batches
    deltas = (candidates[:n_delta] - 1.0) / ars["delta_std"]
    np.testing.assert_allclose(candidates[n_delta:], 1.0 - ars["delta_std"] * deltas, rtol=0, atol=1e-6)
    expected = ars_step(returns[:n_delta], returns[n_delta:], deltas, ars["learning_rate"], n_top)
    step = model.policy.flat_parameters().double().numpy() - 1.0
    np.testing.assert_allclose(step, expected, rtol=1e-4, atol=1e-6)


def test_an_alive_bonus_offset_shifts_the_training_rewards_outside_the_monitor():
    ars = {"learning_rate": 0.02, "delta_std": 0.05, "n_delta": 2, "alive_bonus_offset": -1.5}
    wrapper = get_wrapper_class(wp_hyperparams_from_ars(ars))
    plain = make_vec_env("Pendulum-v1", n_envs=1, seed=4)
    shifted = make_vec_env("Pendulum-v1", n_envs=1, seed=4, wrapper_class=wrapper)
    plain.reset(), shifted.reset()
    action = np.array([[0.5]], dtype=np.float32)
    plain_return = 0.0
    for _ in range(200):
        _, plain_reward, _, _ = plain.step(action)
        _, shifted_reward, done, infos = shifted.step(action)
        np.testing.assert_allclose(shifted_reward, plain_reward - 1.5, rtol=0, atol=1e-5)
        plain_return += float(plain_reward[0])
    assert done[0]
    # The Monitor inside the offset records the env's own return: evaluations and rollout/ep_rew_mean are unshifted.
    assert infos[0]["episode"]["r"] == pytest.approx(plain_return, abs=1e-5)


def test_no_offset_no_wrapper():
    assert "env_wrapper" not in wp_hyperparams_from_ars({"learning_rate": 0.1, "delta_std": 0.1, "n_delta": 4})


@pytest.mark.parametrize(
    ("change", "named"),
    [
        ({"learning_rate": "lin_0.02"}, "learning_rate"),
        ({"delta_std": 0.0}, "delta_std"),
        ({"n_delta": None}, "n_delta"),
        ({"n_delta": 2.5}, "n_delta"),
        ({"n_top": 9}, "n_top"),
        ({"n_top": 1.5}, "n_top"),
        ({"zero_policy": False}, "zero_policy"),
        ({"alive_bonus_offset": "-1"}, "alive_bonus_offset"),
    ],
)
def test_ars_values_without_a_counterpart_are_refused_by_name(change, named):
    ars = {"learning_rate": 0.02, "delta_std": 0.03, "n_delta": 8, "n_top": 4, **change}
    with pytest.raises(ConfigError, match=named):
        wp_hyperparams_from_ars(ars)


def test_wp_ars_on_an_env_without_an_ars_entry_fails_before_training():
    gym.register("sb3_wp_test/NoArsEntry-v0", entry_point="gymnasium.envs.classic_control:PendulumEnv")
    try:
        with pytest.raises(ConfigError, match="wp-ars"):
            _check_runs("sb3_wp_test/NoArsEntry-v0", ["wp-ars"])
    finally:
        del gym.registry["sb3_wp_test/NoArsEntry-v0"]


@pytest.mark.parametrize(("n_delta", "n_envs"), [(1, 2), (3, 6), (4, None), (40, None)])
def test_wp_ars_runs_no_sub_env_without_a_candidate(monkeypatch, n_delta, n_envs):
    # WP's entry runs 8 sub-envs; ARS's update, n_delta pairs.
    entries = {
        "ars": {"learning_rate": 0.02, "delta_std": 0.01, "n_delta": n_delta, "alive_bonus_offset": 0},
        "wp": {"policy": "LinearPolicy", "n_envs": 8, "vec_env": "batch"},
    }
    monkeypatch.setattr(compare, "zoo_config", lambda algo, env_id: algo)
    monkeypatch.setattr(compare, "config_entries", lambda algo: {"Swimmer-v5": entries[algo]})
    assert compare.ars_entry_for_wp("Swimmer-v5").get("n_envs") == n_envs


def test_wp_ars_trains_the_wp_entry_with_the_ars_entrys_update(tmp_path):
    env_id = "sb3_wp/QuadraticBowl-v0"
    algo, overrides = variant_hyperparams("wp-ars", env_id)
    ars = config_entries(zoo_config("ars", env_id))[env_id]
    assert algo == "wp"
    assert overrides["noise_kwargs"] == {"sigma": ars["delta_std"]}
    assert overrides["n_perturbations"] == ars["n_delta"]
    run = train_and_evaluate(env_id, "wp-ars", 0, 60, 30, 1, str(tmp_path))
    assert run["steps"][-1] >= 60
    (saved,) = tmp_path.rglob(f"{env_id.replace('/', '-')}.zip")
    model = WeightPerturbation.load(saved)
    # The entry leaves learning_rate and alive_bonus_offset to sb3-contrib: 0.02 and 0.
    assert model.n_perturbations == ars["n_delta"] and model.antithetic and model.fitness_shaping == "std"
    assert model.distribution.noise_scale == ars["delta_std"]
    assert model.lr_schedule(1.0) == pytest.approx(2 * 0.02 / ars["delta_std"] * np.sqrt(3 / 4))
