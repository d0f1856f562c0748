"""SB3's own callbacks, the progress bar and TensorBoard logging work with WeightPerturbation as with PPO."""

import numpy as np
import pytest
from stable_baselines3.common.callbacks import (
    BaseCallback,
    CallbackList,
    CheckpointCallback,
    EvalCallback,
    EveryNTimesteps,
    StopTrainingOnMaxEpisodes,
    StopTrainingOnNoModelImprovement,
    StopTrainingOnRewardThreshold,
)
from stable_baselines3.common.env_util import make_vec_env

from sb3_wp import WeightPerturbation
from sb3_wp.algorithm import PAPER_UPDATE
from sb3_wp.distributions import DEFAULT_SIGMA


def pendulum(n_envs=2):
    return make_vec_env("Pendulum-v1", n_envs=n_envs, seed=0)


class CountingCallback(BaseCallback):
    def __init__(self, stop_at_call: int | None = None):
        super().__init__()
        self.stop_at_call = stop_at_call
        self.events = []

    def _on_training_start(self):
        self.events.append("training_start")

    def _on_rollout_start(self):
        self.events.append("rollout_start")

    def _on_step(self):
        self.events.append("step")
        return self.stop_at_call is None or self.n_calls < self.stop_at_call

    def _on_rollout_end(self):
        self.events.append("rollout_end")
        assert {"perturbations", "returns", "baseline", "update"} <= set(self.locals)

    def _on_training_end(self):
        self.events.append("training_end")


def test_callback_false_stops_training_at_once(steps_taken):
    env = pendulum(2)
    model = WeightPerturbation("LinearPolicy", env, n_perturbations=4, seed=0)
    callback = CountingCallback(stop_at_call=5)
    weights_before = model.policy.parameters_to_vector()
    model.learn(1_000_000, callback=callback)
    assert callback.n_calls == 5
    assert model.num_timesteps == 5 * env.num_envs == steps_taken(env)
    # The interrupted update was not applied.
    np.testing.assert_array_equal(model.policy.parameters_to_vector(), weights_before)
    assert callback.events[-1] == "training_end"


def test_callback_order_and_n_calls():
    model = WeightPerturbation("LinearPolicy", pendulum(1), n_perturbations=2, seed=0, **PAPER_UPDATE)
    callback = CountingCallback()
    model.learn(600, callback=callback)
    events = callback.events
    assert events[0] == "training_start" and events[-1] == "training_end"
    # 3 candidates × 200-step episodes on one env: 600 steps, one update.
    assert events[1:-1] == ["rollout_start"] + ["step"] * 600 + ["rollout_end"]
    assert callback.n_calls == 600 == model.num_timesteps


def test_function_callback():
    calls = []

    def callback(local_vars, global_vars):
        calls.append(local_vars["self"].num_timesteps)
        return len(calls) < 3

    model = WeightPerturbation("LinearPolicy", pendulum(2), seed=0)
    model.learn(10_000, callback=callback)
    assert calls == [2, 4, 6]


def test_checkpoint_callback(tmp_path):
    model = WeightPerturbation("LinearPolicy", pendulum(2), n_perturbations=1, seed=0)
    model.learn(1_200, callback=CheckpointCallback(save_freq=200, save_path=str(tmp_path), name_prefix="wp"))
    saved = sorted(tmp_path.glob("wp_*_steps.zip"))
    assert len(saved) == 3
    WeightPerturbation.load(saved[-1])


def test_eval_callback_and_stop_on_reward_threshold(tmp_path):
    stop = StopTrainingOnRewardThreshold(reward_threshold=-1e9, verbose=0)
    eval_callback = EvalCallback(
        pendulum(1), callback_on_new_best=stop, eval_freq=100, n_eval_episodes=2, best_model_save_path=str(tmp_path)
    )
    model = WeightPerturbation("LinearPolicy", pendulum(2), seed=0)
    model.learn(100_000, callback=eval_callback)
    assert model.num_timesteps == 200
    assert (tmp_path / "best_model.zip").exists()
    assert np.isfinite(eval_callback.last_mean_reward)


def test_stop_on_no_model_improvement():
    stop = StopTrainingOnNoModelImprovement(max_no_improvement_evals=1, min_evals=1)
    eval_callback = EvalCallback(pendulum(1), callback_after_eval=stop, eval_freq=200, n_eval_episodes=1)
    model = WeightPerturbation("LinearPolicy", pendulum(1), learning_rate=1e-12, seed=0)
    model.learn(100_000, callback=eval_callback)
    assert model.num_timesteps < 100_000


def test_stop_on_max_episodes():
    model = WeightPerturbation("LinearPolicy", pendulum(2), n_perturbations=8, seed=0)
    model.learn(100_000, callback=StopTrainingOnMaxEpisodes(max_episodes=2))
    # Two episodes per sub-env: 2 × 200 steps of each of the 2 envs.
    assert model.num_timesteps == 800


def test_every_n_timesteps_and_callback_list():
    inner = CountingCallback()
    model = WeightPerturbation("LinearPolicy", pendulum(2), seed=0, **PAPER_UPDATE)
    model.learn(1_800, callback=CallbackList([EveryNTimesteps(n_steps=400, callback=inner), CountingCallback()]))
    assert model.num_timesteps == 2_000  # 9 episodes of 200 steps on 2 envs: 5 rounds
    assert inner.n_calls == 5


def test_progress_bar(capsys):
    model = WeightPerturbation("LinearPolicy", pendulum(2), seed=0)
    model.learn(1_000, progress_bar=True)
    assert model.num_timesteps >= 1_000
    captured = capsys.readouterr()
    # SB3's rich bar, advanced by every env step the algorithm counted, against the requested budget.
    bar = captured.out + captured.err
    assert f"{model.num_timesteps:,}/1,000" in bar
    assert "100%" in bar


def test_tensorboard_scalars(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = WeightPerturbation("LinearPolicy", pendulum(2), tensorboard_log=str(tmp_path), seed=0)
    model.learn(3_000)
    run_dir = tmp_path / "WeightPerturbation_1"
    assert run_dir.is_dir()
    accumulator = EventAccumulator(str(run_dir))
    accumulator.Reload()
    tags = set(accumulator.Tags()["scalars"])
    expected = {
        "rollout/ep_rew_mean",
        "rollout/ep_len_mean",
        "train/learning_rate",
        "train/noise_scale",
        "train/baseline",
        "train/return_std",
        "train/update_norm",
        "time/fps",
    }
    assert expected <= tags
    lengths = [event.value for event in accumulator.Scalars("rollout/ep_len_mean")]
    assert lengths and all(length == pytest.approx(200) for length in lengths)
    noise_scale = [event.value for event in accumulator.Scalars("train/noise_scale")]
    assert noise_scale == pytest.approx([DEFAULT_SIGMA] * len(noise_scale))
    # A second run in the same folder gets the next index, as SB3 numbers them.
    WeightPerturbation("LinearPolicy", pendulum(2), tensorboard_log=str(tmp_path), seed=0).learn(600)
    assert (tmp_path / "WeightPerturbation_2").is_dir()
