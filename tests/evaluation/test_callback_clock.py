"""SB3's callbacks keep their clock on every back-end: the open-loop path and Ray call them as the step API does."""

from pathlib import Path

import numpy as np
import pytest
import ray
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EvalCallback, EveryNTimesteps
from stable_baselines3.common.env_util import make_vec_env

from experiments.plate import PLATE_CONFIG
from experiments.swingup import ENV_KEYS, SWINGUP_CONFIG
from sb3_wp import WeightPerturbation
from sb3_wp.evaluation import OpenLoopEvaluator, VecEnvEvaluator
from sb3_wp.evaluation.ray_workers import RayEvaluator
from sb3_wp.rng import NoiseTable
from sb3_wp.zoo import train

PLATE = "sb3_wp/FlappingPlate-v0"
PLATE_STEPS = 600  # the plate's episodes all last this long
CARTPOLE = "sb3_wp/CartPoleSwingUp-v0"
CARTPOLE_STEPS = 200  # its TimeLimit; no termination
#: Env steps between evaluations, checkpoints and EveryNTimesteps' calls: none falls on an update's end.
EVAL_EVERY, SAVE_EVERY, EVERY_N = 700, 1300, 900


class ClockLog(BaseCallback):
    """``(n_calls, num_timesteps, episodes reported done)`` at every call; False at call ``stop_at`` if given."""

    def __init__(self, stop_at: int | None = None) -> None:
        super().__init__()
        self.stop_at = stop_at
        self.calls: list[tuple[int, int, int]] = []

    def _on_step(self) -> bool:
        self.calls.append((self.n_calls, self.num_timesteps, int(np.count_nonzero(self.locals["dones"]))))
        return self.n_calls != self.stop_at


def clock_of(model: WeightPerturbation, eval_env, total_timesteps: int, folder: Path) -> dict:
    """Train with a clock log, ``EveryNTimesteps``, ``EvalCallback`` and ``CheckpointCallback``: when each fired."""
    # Per vector step, as rl_zoo3 turns --eval-freq and --save-freq into SB3's call counts.
    n_envs = model.get_env().num_envs
    log, every = ClockLog(), ClockLog()
    evaluation = EvalCallback(
        eval_env, eval_freq=EVAL_EVERY // n_envs, n_eval_episodes=1, log_path=str(folder / "eval"), verbose=0
    )
    checkpoints = CheckpointCallback(save_freq=SAVE_EVERY // n_envs, save_path=str(folder / "saved"), name_prefix="wp")
    model.learn(total_timesteps, callback=[log, EveryNTimesteps(EVERY_N, every), evaluation, checkpoints])
    return {
        "calls": log.calls,
        "every": [num_timesteps for _, num_timesteps, _ in every.calls],
        "evaluations": list(evaluation.evaluations_timesteps),
        "checkpoints": sorted(path.name for path in (folder / "saved").glob("wp_*_steps.zip")),
        "episodes": [(info["l"], info["r"]) for info in model.ep_info_buffer],
    }


def plate_model(n_envs: int, evaluator: str | None = None, **overrides) -> WeightPerturbation:
    """The plate's entry, noise-free (so that the step API's returns are the open-loop path's)."""
    config = {key: value for key, value in PLATE_CONFIG.items() if key not in ("n_envs", "n_timesteps")}
    env = make_vec_env(PLATE, n_envs=n_envs, seed=0, env_kwargs={"noise_std": 0.0})
    return WeightPerturbation(env=env, seed=0, evaluator=evaluator, **{**config, **overrides})


def plate_eval_env():
    return make_vec_env(PLATE, n_envs=1, seed=1, env_kwargs={"noise_std": 0.0})


def assert_same_clock(clock: dict, reference: dict, same_order: bool = True) -> None:
    """
    :param same_order: whether the episodes end in the reference's order (Ray's workers run contiguous blocks of
        jobs: the episodes ending at one step are others than the local loop's, as many)
    """
    assert clock["calls"] == reference["calls"]
    for key in ("every", "evaluations", "checkpoints"):
        assert clock[key] == reference[key], key
    # The same episodes booked; returns agree to the VecEnv's float32 rewards.
    episodes, expected = np.array(clock["episodes"]), np.array(reference["episodes"])
    if not same_order:
        episodes, expected = np.sort(episodes, axis=0), np.sort(expected, axis=0)
    np.testing.assert_array_equal(episodes[:, 0], expected[:, 0])
    np.testing.assert_allclose(episodes[:, 1], expected[:, 1], rtol=1e-5)


@pytest.mark.parametrize("n_envs", [1, 5])
def test_the_open_loop_path_fires_callbacks_at_the_env_steps_of_the_step_api(n_envs, tmp_path):
    # 5 episodes of 600 steps per update (4 perturbations and the value rollout): they fill 1 or 5 sub-envs.
    total_timesteps = 2 * 5 * PLATE_STEPS
    fast, slow = plate_model(n_envs), plate_model(n_envs, "vec_env")
    clock = clock_of(fast, plate_eval_env(), total_timesteps, tmp_path / "fast")
    reference = clock_of(slow, plate_eval_env(), total_timesteps, tmp_path / "slow")
    assert isinstance(fast.evaluator, OpenLoopEvaluator) and isinstance(slow.evaluator, VecEnvEvaluator)
    assert_same_clock(clock, reference)
    # Fired inside the updates, not at their ends only.
    assert reference["evaluations"] == list(range(EVAL_EVERY, total_timesteps + 1, EVAL_EVERY))
    assert len(reference["calls"]) == total_timesteps // n_envs


def test_where_the_episodes_leave_sub_envs_idle_the_open_loop_path_counts_the_running_ones():
    # 5 episodes on 2 sub-envs: the step API idles one sub-env for the last episode and counts its steps.
    model = plate_model(2)
    candidates = model.policy.flat_parameters().repeat(5, 1)
    calls = {}
    for evaluator_class in (OpenLoopEvaluator, VecEnvEvaluator):
        log = []

        def hook(n_env_steps, step_locals, log=log):
            log.append((n_env_steps, step_locals["jobs"].tolist(), (step_locals["dones"] & (step_locals["jobs"] >= 0))))
            return True

        evaluation = evaluator_class(model.get_env(), model.policy).evaluate(candidates, 1, hook)
        calls[evaluator_class] = log
        assert evaluation.n_steps == sum(n for n, _, _ in log)
    fast, slow = calls[OpenLoopEvaluator], calls[VecEnvEvaluator]
    assert len(fast) == len(slow) == 3 * PLATE_STEPS
    # The same jobs on the same sub-envs at every step, each ending at the same step; the open-loop path counts
    # the steps of the sub-envs running one.
    assert [jobs for _, jobs, _ in fast] == [jobs for _, jobs, _ in slow]
    assert [done.tolist() for _, _, done in fast] == [done.tolist() for _, _, done in slow]
    assert [n for n, _, _ in fast] == [sum(job >= 0 for job in jobs) for _, jobs, _ in slow]
    assert [n for n, _, _ in slow] == [2] * len(slow)


def test_a_stop_inside_an_open_loop_update_stops_where_the_step_api_stops(tmp_path):
    stop_at = 5 * PLATE_STEPS + 2 * PLATE_STEPS + 17  # inside the third episode of the second update
    runs = {}
    for evaluator in (None, "vec_env"):
        model = plate_model(1, evaluator)
        model.learn(5 * PLATE_STEPS)
        after_one = model.policy.flat_parameters()
        log = ClockLog(stop_at=stop_at - model.num_timesteps)
        model.learn(10 * 5 * PLATE_STEPS, callback=log, reset_num_timesteps=False)
        # Nothing of the interrupted update is applied.
        assert model._n_updates == 1 and th.equal(model.policy.flat_parameters(), after_one)
        runs[evaluator] = (model.num_timesteps, len(model.get_env().envs[0].get_episode_rewards()), log.calls)
    assert runs[None] == runs["vec_env"]
    assert runs[None][:2] == (stop_at, 5 + 2)


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture
def seeded_local_loop(monkeypatch):
    """The local evaluators read their candidates from a table equal to the Ray evaluator's (one seed per update)."""
    table = NoiseTable()
    for evaluator in (VecEnvEvaluator, OpenLoopEvaluator):
        monkeypatch.setattr(evaluator, "noise_table", table)


def test_ray_fires_callbacks_at_the_env_steps_of_the_local_loop(local_ray, seeded_local_loop, tmp_path):
    # 8 jobs per update (7 perturbations and the value rollout) on 4 sub-envs, or on 2 workers with 2 each.
    config = {key: value for key, value in SWINGUP_CONFIG.items() if key not in ENV_KEYS}
    config["n_perturbations"] = 7
    total_timesteps = 2 * 8 * CARTPOLE_STEPS
    clocks = {}
    for evaluator in (None, "ray"):
        env = make_vec_env(CARTPOLE, n_envs=4, seed=0)
        kwargs = {"num_workers": 2} if evaluator else None
        model = WeightPerturbation(env=env, seed=0, evaluator=evaluator, evaluator_kwargs=kwargs, **config)
        eval_env = make_vec_env(CARTPOLE, n_envs=1, seed=1)
        clocks[evaluator] = clock_of(model, eval_env, total_timesteps, tmp_path / str(evaluator))
        if evaluator:
            assert isinstance(model.evaluator, RayEvaluator) and model.evaluator.num_workers == 2
            model.evaluator.close()
    assert_same_clock(clocks["ray"], clocks[None], same_order=False)
    assert len(clocks[None]["evaluations"]) == total_timesteps // EVAL_EVERY


def test_ray_with_the_open_loop_path_on_its_workers_fires_callbacks_as_the_local_loop(
    local_ray, seeded_local_loop, tmp_path
):
    # 4 plate episodes per update on 2 sub-envs, or on 2 workers with one each, simulated there in one call.
    total_timesteps = 2 * 4 * PLATE_STEPS
    clocks = {}
    for evaluator in ("vec_env", "ray"):
        kwargs = {"num_workers": 2} if evaluator == "ray" else None
        model = plate_model(2, evaluator, n_perturbations=3, evaluator_kwargs=kwargs)
        clocks[evaluator] = clock_of(model, plate_eval_env(), total_timesteps, tmp_path / evaluator)
        if evaluator == "ray":
            model.evaluator.close()
    assert_same_clock(clocks["ray"], clocks["vec_env"], same_order=False)


def test_sb3_wp_train_evaluates_the_plate_every_eval_freq_steps(tmp_path):
    budget, eval_freq, save_freq = 2 * 5 * PLATE_STEPS, 1_500, 2_000
    timesteps = {}
    # The entry as it stands (the open-loop path), and the step API for reference.
    for name, params in (("entry", []), ("vec_env", ["-params", "evaluator:'vec_env'"])):
        logs = tmp_path / name
        code = train(
            ["--env", PLATE, "-f", str(logs), "-n", str(budget), "--seed", "0", "--verbose", "0",
             "--eval-freq", str(eval_freq), "--eval-episodes", "1", "--save-freq", str(save_freq), *params]
        )  # fmt: skip
        assert code == 0
        run = logs / "wp" / "sb3_wp-FlappingPlate-v0_1"
        timesteps[name] = np.load(run / "evaluations.npz")["timesteps"].tolist()
        saved = sorted(int(path.stem.split("_")[-2]) for path in run.glob("rl_model_*_steps.zip"))
        assert saved == list(range(save_freq, budget + 1, save_freq))
    assert timesteps["entry"] == timesteps["vec_env"] == list(range(eval_freq, budget + 1, eval_freq))
