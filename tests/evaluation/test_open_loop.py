import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from sb3_wp import WeightPerturbation
from sb3_wp.algorithm import PAPER_UPDATE
from sb3_wp.envs import FlappingPlateEnv
from sb3_wp.evaluation import OpenLoopEvaluator, VecEnvEvaluator, make_evaluator
from sb3_wp.policies import LinearPolicy, SplinePolicy, smoothed_square_wave

ENV_ID = "sb3_wp/FlappingPlate-v0"


def plate_env(noise_std: float, n_envs: int = 1):
    return make_vec_env(ENV_ID, n_envs=n_envs, env_kwargs=dict(noise_std=noise_std))


def candidates(n: int) -> th.Tensor:
    rng = np.random.default_rng(0)
    start = np.array(smoothed_square_wave())
    return th.as_tensor(start + 0.3 * rng.standard_normal((n, 5)), dtype=th.float32)


class Recorder:
    def __init__(self, stop_after: int | None = None) -> None:
        self.calls: list[tuple[int, dict]] = []
        self.stop_after = stop_after

    def __call__(self, n_env_steps: int, step_locals: dict) -> bool:
        self.calls.append((n_env_steps, step_locals))
        return self.stop_after is None or len(self.calls) < self.stop_after


def step_api_returns(batch: th.Tensor, n_episodes: int, noise_std: float, seed: int) -> np.ndarray:
    """Episodes run one after another through ``env.step`` and ``policy.predict``, in the evaluators' job order."""
    env = FlappingPlateEnv(noise_std=noise_std)
    policy = SplinePolicy(env.observation_space, env.action_space)
    returns = np.zeros((len(batch), n_episodes))
    for job in range(len(batch) * n_episodes):
        policy.set_flat_parameters(batch[job % len(batch)])
        obs, _ = env.reset(seed=seed if job == 0 else None)
        terminated = False
        while not terminated:
            action, _ = policy.predict(obs, deterministic=True)
            obs, reward, terminated, _, _ = env.step(action)
            returns[job % len(batch), job // len(batch)] += reward
    return returns


@pytest.mark.parametrize("noise_std", [0.0, 0.07])
def test_fast_path_returns_equal_the_step_api(noise_std):
    env = plate_env(noise_std)
    policy = SplinePolicy(env.observation_space, env.action_space)
    batch = candidates(3)
    fast = OpenLoopEvaluator(env, policy).evaluate(batch, 2, Recorder(), seed=7)
    # The fast path draws its random numbers in the order of back-to-back episodes, so it agrees
    # with the step API with the noise on as well.
    np.testing.assert_allclose(fast.episode_returns, step_api_returns(batch, 2, noise_std, 7), rtol=0, atol=1e-9)
    assert np.unique(fast.returns).size == 3
    # SB3's VecEnvs store rewards as float32: through VecEnvEvaluator the returns agree to that precision.
    slow = VecEnvEvaluator(env, policy).evaluate(batch, 2, Recorder(), seed=7)
    np.testing.assert_allclose(fast.episode_returns, slow.episode_returns, rtol=1e-6)
    assert np.array_equal(fast.episode_lengths, slow.episode_lengths)
    assert fast.n_steps == slow.n_steps == 3 * 2 * 600


def test_on_step_is_called_at_every_step_of_the_step_api_with_each_episode_at_its_last():
    env = plate_env(0.0)
    policy = SplinePolicy(env.observation_space, env.action_space)
    fast, slow = Recorder(), Recorder()
    evaluation = OpenLoopEvaluator(env, policy).evaluate(candidates(2), 3, fast, seed=0)
    VecEnvEvaluator(env, policy).evaluate(candidates(2), 3, slow, seed=0)
    assert [n for n, _ in fast.calls] == [n for n, _ in slow.calls] == [1] * 6 * 600
    ends = [step for step, (_, step_locals) in enumerate(fast.calls) if step_locals["dones"][0]]
    assert ends == [step for step, (_, step_locals) in enumerate(slow.calls) if step_locals["dones"][0]]
    episode_returns = [fast.calls[step][1]["infos"][0]["episode"]["r"] for step in ends]
    # Job order is episode-major, as in VecEnvEvaluator; the entries are the Monitor's, rounded as it rounds them.
    np.testing.assert_array_equal(np.reshape(episode_returns, (3, 2)).T, np.round(evaluation.episode_returns, 6))
    for step in ends:
        step_locals = fast.calls[step][1]
        assert step_locals["new_obs"].shape == (1, 3) and np.isfinite(step_locals["new_obs"]).all()
        assert round(step_locals["rewards"][0], 6) == step_locals["infos"][0]["episode"]["r"]
        assert step_locals["jobs"].tolist() == slow.calls[step][1]["jobs"].tolist()
    # The steps in between were not simulated one by one: nothing to report, no observation.
    quiet = fast.calls[0][1]
    assert quiet["infos"] == [{}] and quiet["rewards"].tolist() == [0.0] and np.isnan(quiet["new_obs"]).all()


def test_a_callback_returning_false_stops_the_evaluation():
    env = plate_env(0.0)
    policy = SplinePolicy(env.observation_space, env.action_space)
    recorder = Recorder(stop_after=2)
    assert OpenLoopEvaluator(env, policy).evaluate(candidates(3), 1, recorder) is None
    assert len(recorder.calls) == 2


def test_make_evaluator_picks_the_fast_path_only_where_it_applies():
    env = plate_env(0.0)
    spline = SplinePolicy(env.observation_space, env.action_space)
    assert isinstance(make_evaluator(env, spline), OpenLoopEvaluator)
    assert isinstance(make_evaluator(env, LinearPolicy(env.observation_space, env.action_space)), VecEnvEvaluator)
    assert isinstance(make_evaluator(VecNormalize(env), spline), VecEnvEvaluator)
    drift = DummyVecEnv([lambda: gym.make("tests/Drift-v0")])
    assert isinstance(make_evaluator(drift, SplinePolicy(drift.observation_space, drift.action_space)), VecEnvEvaluator)
    with pytest.raises(ValueError, match="open-loop"):
        OpenLoopEvaluator(env, LinearPolicy(env.observation_space, env.action_space))


def test_wp_learns_the_same_through_both_paths():
    models = []
    for evaluator_class in (None, VecEnvEvaluator):
        model = WeightPerturbation(
            "SplinePolicy",
            plate_env(0.0),
            learning_rate=2.0,
            noise_kwargs=dict(sigma=0.05),
            n_perturbations=2,
            evaluator_class=evaluator_class,
            policy_kwargs=dict(initial_parameters=smoothed_square_wave()),
            seed=3,
            **PAPER_UPDATE,
        )
        model.learn(2 * 3 * 600)
        models.append(model)
    fast, slow = models
    assert isinstance(fast.evaluator, OpenLoopEvaluator) and isinstance(slow.evaluator, VecEnvEvaluator)
    assert fast.num_timesteps == slow.num_timesteps == 2 * 3 * 600
    assert not th.equal(fast.policy.flat_parameters(), th.tensor(smoothed_square_wave()))
    th.testing.assert_close(fast.policy.flat_parameters(), slow.policy.flat_parameters(), rtol=0, atol=1e-6)
    assert [info["r"] for info in fast.ep_info_buffer] == pytest.approx([info["r"] for info in slow.ep_info_buffer])


def test_the_former_import_paths_still_work():
    import sb3_wp.evaluation.open_loop
    import sb3_wp.evaluation.vec_env
    from sb3_wp.open_loop import OpenLoopEvaluator as FormerOpenLoop

    assert FormerOpenLoop is sb3_wp.evaluation.open_loop.OpenLoopEvaluator
    assert VecEnvEvaluator is sb3_wp.evaluation.vec_env.VecEnvEvaluator
