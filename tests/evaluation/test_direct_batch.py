"""The candidate evaluator driving a batch env directly gives what stepping it through the VecEnv API gives."""

import copy
import csv
from unittest import mock

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnvWrapper, VecMonitor, VecNormalize

from experiments.swingup import ENV_ID, SWINGUP_CONFIG
from sb3_wp import WeightPerturbation
from sb3_wp.demo import ENV_KEYS
from sb3_wp.envs import RolloutVecEnv, make_batch_vec_env
from sb3_wp.envs.batch_vec_env import MONITOR_FILE
from sb3_wp.evaluation import VecEnvEvaluator

#: The cart-pole's packaged entry for two updates (its episodes all end at the time limit), and a linear policy on
#: 4 Hoppers, whose episodes end early at different steps, more candidates than sub-envs.
TASKS = {
    "cartpole": dict(
        env_id=ENV_ID,
        n_envs=SWINGUP_CONFIG["n_envs"],
        budget=2 * SWINGUP_CONFIG["n_envs"] * 200,
        info_keywords=("touching_stop",),
        wp={key: value for key, value in SWINGUP_CONFIG.items() if key not in ENV_KEYS},
    ),
    "hopper": dict(
        env_id="Hopper-v5",
        n_envs=4,
        budget=1_500,
        info_keywords=("x_position",),
        wp=dict(
            policy="LinearPolicy",
            n_perturbations=3,
            antithetic=True,
            normalize_observations=True,
            baseline="value",
            learning_rate=0.02,
            noise_kwargs={"sigma": 0.5},
        ),
    ),
}


class Passthrough(VecEnvWrapper):
    """A wrapper that changes nothing: the evaluator steps what it wraps through the VecEnv API."""

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        return self.venv.step_wait()


class Recorder(BaseCallback):
    """Keeps a copy of the hook's locals at every step; stops the run at step ``stop_at`` if given."""

    def __init__(self, stop_at: int | None = None) -> None:
        super().__init__()
        self.steps: list[dict] = []
        self.stop_at = stop_at

    def _on_step(self) -> bool:
        keys = ("dones", "rewards", "new_obs", "jobs", "infos")
        self.steps.append(copy.deepcopy({key: self.locals[key] for key in keys}))
        return self.stop_at is None or len(self.steps) < self.stop_at


def assert_same(a, b, where="") -> None:
    """Equal values of equal types, arrays and numpy scalars bit for bit, episode times left out."""
    assert type(a) is type(b), where
    if isinstance(a, dict):
        assert list(a) == list(b), where
        for key in a:
            if key != "t":
                assert_same(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for index, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{where}[{index}]")
    elif isinstance(a, (np.ndarray, np.generic)):
        assert a.dtype == b.dtype and np.shape(a) == np.shape(b), where
        assert np.asarray(a).tobytes() == np.asarray(b).tobytes(), where
    else:
        assert a == b, where


def monitor_rows(folder) -> list[dict]:
    """:return: the rows of the VecMonitor's log file, without the time column"""
    with open(folder / f"{MONITOR_FILE}.monitor.csv") as file:
        next(file)
        return [{key: value for key, value in row.items() if key != "t"} for row in csv.DictReader(file)]


def monitor_state(monitor: VecMonitor) -> dict:
    return dict(
        returns=monitor.episode_returns.copy(), lengths=monitor.episode_lengths.copy(), count=monitor.episode_count
    )


def train(task: str, direct: bool, folder, stop_at: int | None = None) -> dict:
    """:return: one training run's weights, episode buffer, hook locals, monitor rows and monitor state"""
    spec = TASKS[task]
    monitor = make_batch_vec_env(
        spec["env_id"],
        spec["n_envs"],
        seed=0,
        n_threads=1,
        monitor_dir=str(folder),
        monitor_kwargs={"info_keywords": spec["info_keywords"]},
    )
    env = monitor if direct else Passthrough(monitor)
    model = WeightPerturbation(env=env, seed=0, **spec["wp"])
    recorder = Recorder(stop_at)
    with mock.patch.object(VecMonitor, "step_wait", autospec=True, side_effect=VecMonitor.step_wait) as step_wait:
        model.learn(spec["budget"], callback=recorder)
    # The direct path does not go through the VecMonitor's step.
    assert (step_wait.call_count == 0) == direct
    result = dict(
        weights={name: tensor.clone() for name, tensor in model.policy.state_dict().items()},
        num_timesteps=model.num_timesteps,
        episodes=list(model.ep_info_buffer),
        steps=recorder.steps,
        monitor=monitor_state(monitor),
    )
    monitor.close()
    result["rows"] = monitor_rows(folder)
    return result


def assert_same_runs(direct: dict, through_api: dict) -> None:
    assert direct["weights"].keys() == through_api["weights"].keys()
    for name, tensor in direct["weights"].items():
        assert th.equal(tensor, through_api["weights"][name]), name
    for key in ("num_timesteps", "episodes", "monitor", "rows", "steps"):
        assert_same(direct[key], through_api[key], key)


@pytest.mark.parametrize("task", sorted(TASKS))
def test_training_on_the_batch_directly_equals_training_through_the_vec_env_api(task, tmp_path):
    direct = train(task, True, tmp_path / "direct")
    through_api = train(task, False, tmp_path / "api")
    assert_same_runs(direct, through_api)
    # The runs saw episodes end, with their entries in the hook's infos and in the log.
    ended = [step for step in direct["steps"] if step["dones"].any()]
    assert ended and len(direct["rows"]) == direct["monitor"]["count"] > 0
    for step in ended:
        for done, info in zip(step["dones"], step["infos"], strict=True):
            assert ("episode" in info) == done
            assert set(info) >= {"terminal_observation", "TimeLimit.truncated", "episode"} if done else info == {}
    if task == "hopper":
        # Episodes ended early, at different steps.
        assert any(0 < step["dones"].sum() < len(step["dones"]) for step in ended)
        assert any(not step["infos"][np.flatnonzero(step["dones"])[0]]["TimeLimit.truncated"] for step in ended)


@pytest.mark.parametrize("stop_at", [1, 150])
def test_a_callback_stopping_mid_update_leaves_the_same_state(stop_at, tmp_path):
    direct = train("hopper", True, tmp_path / "direct", stop_at)
    through_api = train("hopper", False, tmp_path / "api", stop_at)
    assert len(direct["steps"]) == stop_at
    assert_same_runs(direct, through_api)
    # Episodes under way when it stopped: the monitor's running sums and lengths are those of its own step.
    assert direct["monitor"]["lengths"].min() > 0


def evaluate(env, job_seeds):
    """:return: a direct or VecEnv-API evaluation of 5 candidates × 2 episodes on ``env``, and the hook's locals"""
    evaluator = VecEnvEvaluator(env, WeightPerturbation("LinearPolicy", env, seed=0).policy)
    n_params = evaluator.policy.n_params
    candidates = th.from_numpy(np.random.default_rng(1).normal(0.0, 0.5, (5, n_params))).float()
    steps = []

    def on_step(n_env_steps, step_locals):
        steps.append(copy.deepcopy({**step_locals, "n_env_steps": n_env_steps}))
        return True

    evaluation = evaluator.evaluate(candidates, 2, on_step, seed=3, job_seeds=job_seeds)
    return evaluation, steps


@pytest.mark.parametrize("monitored", [True, False])
@pytest.mark.parametrize("job_seeds", [None, np.arange(100, 110)])
def test_evaluation_directly_equals_evaluation_through_the_vec_env_api(monitored, job_seeds, tmp_path):
    results = {}
    for direct in (True, False):
        folder = tmp_path / str(direct)
        if monitored:
            env = make_batch_vec_env("Hopper-v5", 4, n_threads=1, monitor_dir=str(folder))
        else:
            env = RolloutVecEnv("Hopper-v5", 4, n_threads=1)
        with mock.patch.object(RolloutVecEnv, "step_wait", autospec=True, side_effect=RolloutVecEnv.step_wait) as step:
            evaluation, steps = evaluate(env if direct else Passthrough(env), job_seeds)
        assert (step.call_count == 0) == direct
        results[direct] = dict(
            returns=evaluation.episode_returns,
            lengths=evaluation.episode_lengths,
            n_steps=evaluation.n_steps,
            steps=steps,
            monitor=monitor_state(env) if monitored else None,
        )
        env.close()
        results[direct]["rows"] = monitor_rows(folder) if monitored else None
    assert_same(results[True], results[False])
    assert len(set(results[True]["lengths"].ravel().tolist())) > 1


@pytest.mark.parametrize(
    "wrap", [Passthrough, lambda env: VecNormalize(env, norm_reward=False)], ids=["wrapper", "VecNormalize"]
)
def test_other_wrappers_keep_the_vec_env_api(wrap):
    env = wrap(make_batch_vec_env("Hopper-v5", 2, n_threads=1))
    with mock.patch.object(VecMonitor, "step_wait", autospec=True, side_effect=VecMonitor.step_wait) as step_wait:
        evaluate(env, None)
    assert step_wait.call_count > 0
