import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

from sb3_wp import WeightPerturbation
from sb3_wp.algorithm import PAPER_UPDATE, update_episodes
from sb3_wp.distributions import NOISE_REGISTRY

DRIFT_ENV = "tests/Drift-v0"  # tests/conftest.py registers it
POLICIES = ["LinearPolicy", "MlpPolicy"]


def make_bowl(n_envs=1, n_params=3, vec_env_cls=DummyVecEnv, seed=0, **env_kwargs):
    return make_vec_env(
        "sb3_wp/QuadraticBowl-v0",
        n_envs=n_envs,
        seed=seed,
        env_kwargs=dict(n_params=n_params, **env_kwargs),
        vec_env_cls=vec_env_cls,
    )


def make_pendulum(n_envs=1, vec_env_cls=DummyVecEnv, seed=0):
    return make_vec_env("Pendulum-v1", n_envs=n_envs, seed=seed, vec_env_cls=vec_env_cls)


@pytest.mark.parametrize("policy", POLICIES)
@pytest.mark.parametrize("noise", sorted(NOISE_REGISTRY))
@pytest.mark.parametrize("n_envs", [1, 2, 3])
def test_every_policy_noise_and_env_count(policy, noise, n_envs, steps_taken):
    env = make_pendulum(n_envs)
    policy_kwargs = dict(net_arch=[8]) if policy == "MlpPolicy" else None
    model = WeightPerturbation(
        policy, env, n_perturbations=3, noise=noise, learning_rate=0.01, policy_kwargs=policy_kwargs, seed=1
    )
    before = model.policy.parameters_to_vector()
    model.learn(1_000)
    after = model.policy.parameters_to_vector()
    assert np.all(np.isfinite(after))
    assert not np.array_equal(before, after)
    # Every step the library counted is a step the env really took, idle sub-envs included.
    assert model.num_timesteps == steps_taken(env)
    assert model.num_timesteps >= 1_000
    action, _ = model.predict(env.observation_space.sample())
    assert action.shape == env.action_space.shape
    actions, _ = model.predict(np.stack([env.observation_space.sample()] * 5))
    assert actions.shape == (5, *env.action_space.shape)


def test_learn_stops_at_first_update_boundary_after_budget():
    # Bowl episodes are one step; 5 candidates (4 + value) on 1 env = 5 steps per update.
    model = WeightPerturbation("LinearPolicy", make_bowl(1), n_perturbations=4, seed=0, **PAPER_UPDATE)
    model.learn(23)
    assert model.num_timesteps == 25
    assert model._n_updates == 5


def test_idle_subenvs_are_counted(steps_taken):
    # 5 one-step jobs on 3 envs: two vector steps, the second with one sub-env idle.
    env = make_bowl(3)
    model = WeightPerturbation("LinearPolicy", env, n_perturbations=4, seed=0, **PAPER_UPDATE)
    model.learn(1)
    assert model.num_timesteps == 6 == steps_taken(env)


def test_subenvs_take_next_candidates_and_returns_match_naive_loop():
    """Batched evaluation on 3 sub-envs, with episodes of different lengths, equals a naive loop."""
    env = make_vec_env(DRIFT_ENV, n_envs=3)
    model = WeightPerturbation("MlpPolicy", env, policy_kwargs=dict(net_arch=[4]), seed=3)
    generator = th.Generator().manual_seed(0)
    candidates = model.policy.flat_parameters().double() + th.randn(7, model.policy.n_params, generator=generator)
    result = model.evaluate_candidates(candidates, n_episodes=2)
    assert result.episode_returns.shape == (7, 2)
    assert len(np.unique(result.episode_lengths)) > 1

    reference_env = gym.make(DRIFT_ENV)
    for index, candidate in enumerate(candidates):
        model.policy.set_flat_parameters(candidate)
        obs, _ = reference_env.reset()
        total, length, done = 0.0, 0, False
        while not done:
            action, _ = model.predict(obs)
            obs, reward, terminated, truncated, _ = reference_env.step(action)
            total, length, done = total + reward, length + 1, terminated or truncated
        np.testing.assert_allclose(result.episode_returns[index], total, rtol=1e-5)
        np.testing.assert_array_equal(result.episode_lengths[index], length)
    assert result.n_steps == model.num_timesteps


def test_the_step_hook_sees_each_steps_jobs_and_keeps_them():
    """The ``jobs`` of every step, kept by reference, equal a naive replay of the queue; they give the lengths."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Keep(BaseCallback):
        def __init__(self):
            super().__init__()
            self.steps = []

        def _on_step(self):
            self.steps.append((self.locals["jobs"], self.locals["dones"].copy()))
            return True

    env = make_vec_env(DRIFT_ENV, n_envs=3)
    model = WeightPerturbation("MlpPolicy", env, policy_kwargs=dict(net_arch=[4]), seed=3)
    candidates = model.policy.flat_parameters().double() + th.randn(
        7, model.policy.n_params, generator=th.Generator().manual_seed(0)
    )
    keep = Keep()
    keep.init_callback(model)
    result = model.evaluate_candidates(candidates, n_episodes=2, callback=keep)
    n_jobs, queue = 14, list(range(3, 14))
    expected, lengths = np.arange(3), np.zeros(n_jobs, dtype=int)
    for jobs, dones in keep.steps:
        np.testing.assert_array_equal(jobs, expected)
        lengths[expected[expected >= 0]] += 1
        expected = expected.copy()
        for env_index in np.flatnonzero(dones):
            expected[env_index] = queue.pop(0) if queue else -1
    # Job j is episode j // 7 of candidate j % 7.
    np.testing.assert_array_equal(lengths.reshape(2, 7).T, result.episode_lengths)


@pytest.mark.parametrize("baseline", ["value", "moving_average", "none"])
@pytest.mark.parametrize("antithetic", [False, True])
def test_update_is_paper_equation_one(baseline, antithetic):
    """The applied update equals η·mean((R(w+z) − b) z) recomputed from the callback's locals."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Record(BaseCallback):
        def __init__(self):
            super().__init__()
            self.records = []

        def _on_step(self):
            return True

        def _on_rollout_end(self):
            self.records.append({k: self.locals[k] for k in ("weights", "perturbations", "returns", "baseline")})

    env = make_bowl(2, n_params=4)
    model = WeightPerturbation(
        "LinearPolicy",
        env,
        learning_rate=3.0,
        n_perturbations=5,
        baseline=baseline,
        antithetic=antithetic,
        fitness_shaping="none",
        seed=2,
    )
    model.policy.load_from_vector(np.ones(4))
    recorder = Record()
    model.learn(60, callback=recorder)
    bowl = env.envs[0].unwrapped
    for record, following in zip(recorder.records[:-1], recorder.records[1:]):
        w, z = record["weights"].numpy(), record["perturbations"].numpy()
        assert len(z) == 5 * (2 if antithetic else 1)
        if antithetic:
            np.testing.assert_array_equal(z[:5], -z[5:])
        # Independent reference: the bowl's own cost at each candidate.
        expected_returns = np.array([-bowl.cost(np.clip(w + zi, -10, 10)) for zi in z])
        np.testing.assert_allclose(record["returns"], expected_returns, rtol=1e-5, atol=1e-5)
        if baseline == "value":
            assert record["baseline"] == pytest.approx(-bowl.cost(w), rel=1e-5, abs=1e-6)
        if baseline == "none":
            assert record["baseline"] == 0.0
        expected_w = w + 3.0 * np.mean((record["returns"] - record["baseline"])[:, None] * z, axis=0)
        np.testing.assert_allclose(following["weights"].numpy(), expected_w, rtol=1e-5, atol=1e-6)


def test_moving_average_baseline_uses_past_updates_only():
    from stable_baselines3.common.callbacks import BaseCallback

    class Record(BaseCallback):
        def __init__(self):
            super().__init__()
            self.means, self.baselines = [], []

        def _on_step(self):
            return True

        def _on_rollout_end(self):
            self.means.append(float(np.mean(self.locals["returns"])))
            self.baselines.append(self.locals["baseline"])

    model = WeightPerturbation(
        "LinearPolicy", make_bowl(1), baseline="moving_average", baseline_momentum=0.5, n_perturbations=3, seed=0
    )
    model.policy.load_from_vector(np.ones(3))
    recorder = Record()
    model.learn(30, callback=recorder)
    expected = recorder.means[0]
    for mean, baseline in zip(recorder.means, recorder.baselines):
        assert baseline == pytest.approx(expected)
        expected = 0.5 * expected + 0.5 * mean


def test_mean_update_is_proportional_to_gradient_monte_carlo():
    """E[Δw] = η σ² ∇R on the bowl (linear regime): Monte Carlo over many independent updates."""
    n_params, sigma, learning_rate = 4, 0.01, 1.0
    matrix = np.diag([1.0, 2.0, 3.0, 4.0])
    model = WeightPerturbation(
        "LinearPolicy",
        make_bowl(8, n_params=n_params, matrix=matrix),
        learning_rate=learning_rate,
        noise_kwargs=dict(sigma=sigma),
        n_perturbations=511,
        seed=4,
        **PAPER_UPDATE,
    )
    w = np.array([1.0, -0.5, 0.25, 2.0])
    updates = []
    for _ in range(40):
        model.policy.load_from_vector(w)
        model.learn(1)
        updates.append(model.policy.parameters_to_vector().astype(np.float64) - w)
    mean_update = np.mean(updates, axis=0)
    expected = learning_rate * sigma**2 * (-2.0 * matrix @ w)
    cosine = mean_update @ expected / np.linalg.norm(mean_update) / np.linalg.norm(expected)
    assert cosine > 0.99
    assert np.linalg.norm(mean_update) == pytest.approx(np.linalg.norm(expected), rel=0.05)


def test_wp_cuts_bowl_cost_by_90_percent():
    env = make_bowl(4, n_params=10)
    model = WeightPerturbation(
        "LinearPolicy", env, learning_rate=10.0, noise_kwargs=dict(sigma=0.1), seed=0, **PAPER_UPDATE
    )
    model.policy.load_from_vector(np.ones(10))
    bowl = env.envs[0].unwrapped
    start = bowl.cost(model.policy.parameters_to_vector())
    model.learn(3_000)
    assert bowl.cost(model.policy.parameters_to_vector()) <= 0.1 * start


@pytest.mark.parametrize("vec_env_cls", [DummyVecEnv, SubprocVecEnv])
def test_vec_env_kinds_and_vecnormalize(vec_env_cls, steps_taken):
    env = make_pendulum(2, vec_env_cls=vec_env_cls)
    norm_env = VecNormalize(env, norm_reward=False)
    model = WeightPerturbation("LinearPolicy", norm_env, n_perturbations=2, learning_rate=0.01, seed=0)
    model.learn(900)
    assert model.num_timesteps == steps_taken(env)
    assert norm_env.obs_rms.count > 900
    env.close()


def test_same_seed_same_weights_bitwise():
    def run(seed):
        model = WeightPerturbation(
            "MlpPolicy", make_pendulum(2), policy_kwargs=dict(net_arch=[8]), n_perturbations=3, seed=seed
        )
        model.learn(1_500)
        return model.policy.parameters_to_vector()

    first, second, other = run(7), run(7), run(8)
    np.testing.assert_array_equal(first, second)
    assert not np.array_equal(first, other)


def test_noisy_env_same_seed_same_weights_bitwise():
    def run():
        model = WeightPerturbation("LinearPolicy", make_bowl(3, noise_std=0.5), n_perturbations=4, seed=11)
        model.learn(200)
        return model.policy.parameters_to_vector()

    np.testing.assert_array_equal(run(), run())


def test_learning_rate_schedule_is_followed():
    rates = []

    from stable_baselines3.common.callbacks import BaseCallback

    class Record(BaseCallback):
        def _on_step(self):
            return True

        def _on_rollout_end(self):
            rates.append((self.model._current_progress_remaining, self.locals["learning_rate"]))

    model = WeightPerturbation(
        "LinearPolicy", make_bowl(1), learning_rate=lambda p: 2.0 * p + 0.1, seed=0, **PAPER_UPDATE
    )
    model.learn(90, callback=Record())
    assert len(rates) == 10
    for progress, rate in rates:
        assert rate == pytest.approx(2.0 * progress + 0.1)
    assert rates[0][1] > rates[-1][1]


@pytest.mark.parametrize(
    ("noise", "noise_kwargs", "scale"),
    [
        ("gaussian", dict(sigma=lambda p: 0.01 + p**2), lambda z: float(z.pow(2).mean().sqrt())),
        ("shell", dict(radius=lambda p: 0.1 + 3.0 * p), lambda z: float(z.norm(dim=1).mean())),
    ],
    ids=["gaussian-sigma", "shell-radius"],
)
def test_noise_schedule_follows_the_steps_taken(noise, noise_kwargs, scale, steps_taken):
    # The reference progress of every update is recomputed from the env steps really taken before it
    # (StepCounter), and the drawn perturbations are measured directly, not read from the distribution.
    from stable_baselines3.common.callbacks import BaseCallback

    total = 600
    schedule = next(iter(noise_kwargs.values()))
    seen = []

    class Record(BaseCallback):
        def _on_step(self):
            return True

        def _on_rollout_start(self):
            self.steps_before = steps_taken(self.training_env)

        def _on_rollout_end(self):
            seen.append((self.steps_before, scale(self.locals["perturbations"])))

    env = make_bowl(1, n_params=400)
    model = WeightPerturbation(
        "LinearPolicy", env, noise=noise, noise_kwargs=noise_kwargs, n_perturbations=4, seed=0, **PAPER_UPDATE
    )
    model.learn(total, callback=Record())
    assert len(seen) == total // 5
    for steps_before, measured in seen:
        # 4 x 400 draws: the RMS of a Gaussian is within 5 % of sigma; a shell's norm is the radius exactly.
        assert measured == pytest.approx(schedule(1.0 - steps_before / total), rel=0.05)
    assert seen[0][1] > 5 * seen[-1][1]


def _bowl_envs(n_envs):
    return make_vec_env("sb3_wp/QuadraticBowl-v0", n_envs=n_envs, seed=0, env_kwargs=dict(n_params=3))


@pytest.mark.parametrize(
    ("kwargs", "n_episodes"),
    [
        (dict(n_perturbations=1, antithetic=False, baseline="none"), 1),
        (dict(n_perturbations=1, antithetic=True, baseline="none"), 2),
        (dict(n_perturbations=1, antithetic=False, baseline="value"), 2),
        (dict(n_perturbations=1, antithetic=False, baseline="none", n_eval_episodes=3), 3),
    ],
)
def test_sub_envs_without_a_candidate_are_named_in_a_warning(kwargs, n_episodes):
    model = WeightPerturbation("LinearPolicy", _bowl_envs(4), seed=0, **kwargs)
    with pytest.warns(UserWarning, match=rf"runs {n_episodes} episodes on 4 sub-envs: {4 - n_episodes} sub-envs"):
        model.learn(1)


@pytest.mark.parametrize("n_perturbations", [1, 3])
@pytest.mark.parametrize("antithetic", [False, True])
@pytest.mark.parametrize("baseline", ["value", "moving_average", "none"])
@pytest.mark.parametrize("n_eval_episodes", [1, 2])
def test_the_update_episodes_are_the_episodes_one_update_runs(n_perturbations, antithetic, baseline, n_eval_episodes):
    kwargs = dict(
        n_perturbations=n_perturbations, antithetic=antithetic, baseline=baseline, n_eval_episodes=n_eval_episodes
    )
    env = _bowl_envs(1)
    model = WeightPerturbation("LinearPolicy", env, seed=0, **kwargs)
    model.learn(1)
    # The episodes the sub-env's SB3 Monitor saw end during the one update.
    (episodes,) = env.env_method("get_episode_rewards")
    assert model._n_updates == 1
    assert model.n_update_episodes == update_episodes(**kwargs) == len(episodes)


def test_no_warning_when_every_sub_env_runs_a_candidate():
    model = WeightPerturbation("LinearPolicy", _bowl_envs(4), n_perturbations=2, antithetic=True, seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        model.learn(1)
