"""Gymnasium's locomotion suite as batch envs: each sub-env bitwise gymnasium's own env, and make_batch_vec_env."""

from functools import partial

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

from experiments.compare import main as compare_main
from sb3_wp import WeightPerturbation
from sb3_wp.envs import RolloutVectorEnv, make_batch_vec_env, make_rollout_vec_env
from sb3_wp.envs.locomotion import LOCOMOTION_TASKS
from sb3_wp.envs.mujoco_batch import BATCH_TASKS
from sb3_wp.zoo import CONFIG_DIR, config_entries, train

LOCOMOTION_IDS = ["Swimmer-v5", "Hopper-v5", "HalfCheetah-v5", "Walker2d-v5", "Ant-v5"]
#: Envs whose random-action episodes end by termination (a fall) as well as by the time limit.
TERMINATING_IDS = {"Hopper-v5", "Walker2d-v5", "Ant-v5"}
N_ENVS = 3


def bits(value) -> bytes:
    """A value's float64 bits: equal bits, equal number (signed zeros told apart), whatever its numeric type."""
    return np.asarray(value, dtype=np.float64).tobytes()


def reference_vec_env(env_id: str, n_envs: int, seed: int, env_kwargs: dict) -> VecMonitor:
    """SB3's DummyVecEnv over gymnasium's own env, seeded as make_vec_env seeds, with the batch env's VecMonitor."""
    kwargs = {"render_mode": "rgb_array", **env_kwargs}
    venv = DummyVecEnv([partial(gym.make, env_id, **kwargs) for _ in range(n_envs)])
    venv.seed(seed)
    return VecMonitor(venv)


def assert_same_infos(info: dict, expected: dict) -> None:
    assert list(info) == list(expected)
    for key, value in expected.items():
        if key == "episode":
            assert (bits(info[key]["r"]), info[key]["l"]) == (bits(value["r"]), value["l"])
        elif key == "terminal_observation":
            assert bits(info[key]) == bits(value)
        else:
            assert bits(info[key]) == bits(value), key


def run_side_by_side(ours, reference, n_steps: int, seed: int, dtype=np.float32) -> tuple[int, int]:
    """
    Step both vector envs with the same random actions (beyond the bounds, so that MuJoCo's clamping counts), and
    assert every returned value bitwise equal.

    :return: the terminations and truncations seen
    """
    rng = np.random.default_rng(seed)
    low, high = reference.action_space.low, reference.action_space.high
    assert bits(ours.reset()) == bits(reference.reset())
    terminations = truncations = 0
    for _ in range(n_steps):
        actions = rng.uniform(1.2 * low, 1.2 * high, (reference.num_envs, *low.shape)).astype(dtype)
        observations, rewards, dones, infos = ours.step(actions.copy())
        expected_observations, expected_rewards, expected_dones, expected_infos = reference.step(actions)
        assert bits(observations) == bits(expected_observations)
        assert rewards.dtype == expected_rewards.dtype and bits(rewards) == bits(expected_rewards)
        np.testing.assert_array_equal(dones, expected_dones)
        for info, expected in zip(ours.venv.reset_infos, reference.venv.reset_infos, strict=True):
            assert_same_infos(info, expected)
        for info, expected in zip(infos, expected_infos, strict=True):
            assert_same_infos(info, expected)
            if "terminal_observation" in expected:
                truncated = expected["TimeLimit.truncated"]
                truncations += truncated
                terminations += not truncated
    return terminations, truncations


@pytest.mark.parametrize("n_threads", [1, 2])
@pytest.mark.parametrize("env_id", LOCOMOTION_IDS)
def test_each_sub_env_is_gymnasiums_env_bit_for_bit(env_id, n_threads):
    # A short time limit, so that every sub-env also truncates and is reset several times.
    env_kwargs = {"max_episode_steps": 25}
    ours = make_batch_vec_env(env_id, N_ENVS, seed=11, n_threads=n_threads, env_kwargs=env_kwargs)
    assert ours.venv.n_threads == n_threads
    reference = reference_vec_env(env_id, N_ENVS, seed=11, env_kwargs=env_kwargs)
    terminations, truncations = run_side_by_side(ours, reference, n_steps=300, seed=n_threads)
    assert truncations > 0
    assert (terminations > 0) == (env_id in TERMINATING_IDS)


def gymnasium_env(env_id: str, max_episode_steps: int) -> gym.Env:
    """
    ``gym.make(env_id, max_episode_steps=...)`` with gymnasium's own ``TimeLimit``: importing rl_zoo3 (as the zoo
    tests do) replaces it by a subclass that neither truncates an episode terminating at the limit nor leaves
    ``info`` alone.
    """
    time_limit = next(cls for cls in gym.wrappers.TimeLimit.__mro__ if cls.__module__ == "gymnasium.wrappers.common")
    return time_limit(gym.make(env_id).env, max_episode_steps)


def assert_same_vector_infos(infos, expected) -> None:
    """Gymnasium's vector ``infos``: arrays over sub-envs with their ``_key`` masks, final observations and infos."""
    assert sorted(infos) == sorted(expected)
    for key, value in expected.items():
        if isinstance(value, dict):
            assert_same_vector_infos(infos[key], value)
        elif key == "final_obs":
            assert [bits(obs) for obs in infos[key] if obs is not None] == [
                bits(obs) for obs in value if obs is not None
            ]
        else:
            assert bits(infos[key]) == bits(value), key


@pytest.mark.parametrize("env_id", LOCOMOTION_IDS)
def test_float64_rewards_and_episode_ends_as_gymnasiums_vector_env(env_id):
    # The SB3 VecEnv rounds rewards to float32; gymnasium's vector API keeps the float64 reward of every step.
    ours = RolloutVectorEnv(env_id, N_ENVS, n_threads=2, max_episode_steps=25)
    reference = SyncVectorEnv([partial(gymnasium_env, env_id, 25)] * N_ENVS, autoreset_mode=AutoresetMode.SAME_STEP)
    observations, infos = ours.reset(seed=8)
    expected_observations, expected_infos = reference.reset(seed=8)
    assert bits(observations) == bits(expected_observations)
    assert_same_vector_infos(infos, expected_infos)
    rng = np.random.default_rng(4)
    low, high = reference.single_action_space.low, reference.single_action_space.high
    ends = np.zeros(2, dtype=np.int64)
    for _ in range(200):
        actions = rng.uniform(1.2 * low, 1.2 * high, (N_ENVS, *low.shape)).astype(np.float32)
        observations, rewards, terminated, truncated, infos = ours.step(actions.copy())
        expected = reference.step(actions)
        assert bits(observations) == bits(expected[0])
        assert rewards.dtype == np.float64 and bits(rewards) == bits(expected[1])
        np.testing.assert_array_equal(terminated, expected[2])
        np.testing.assert_array_equal(truncated, expected[3])
        assert_same_vector_infos(infos, expected[4])
        ends += terminated.sum(), truncated.sum()
    assert ends[1] > 0 and (ends[0] > 0) == (env_id in TERMINATING_IDS)


@pytest.mark.parametrize("env_id", LOCOMOTION_IDS)
def test_registered_time_limit_and_float64_actions(env_id):
    # Float64 actions make a float64 control cost, as in gymnasium; the registered 1000-step limit applies.
    ours = make_batch_vec_env(env_id, 2, seed=5)
    reference = reference_vec_env(env_id, 2, seed=5, env_kwargs={})
    _, truncations = run_side_by_side(ours, reference, n_steps=1001, seed=0, dtype=np.float64)
    assert truncations > 0 or env_id in TERMINATING_IDS


NON_DEFAULT_KWARGS = [
    ("Swimmer-v5", dict(exclude_current_positions_from_observation=False, forward_reward_weight=0.5)),
    ("Swimmer-v5", dict(ctrl_cost_weight=np.float64(0.01), reset_noise_scale=0.3, frame_skip=2)),
    ("HalfCheetah-v5", dict(exclude_current_positions_from_observation=False, reset_noise_scale=0.5)),
    ("Hopper-v5", dict(terminate_when_unhealthy=False, healthy_reward=-0.5, frame_skip=2)),
    ("Hopper-v5", dict(healthy_state_range=(-1.0, 1.0), healthy_angle_range=(-0.1, 0.3), ctrl_cost_weight=0.01)),
    ("Walker2d-v5", dict(healthy_z_range=(0.9, 1.5), reset_noise_scale=0.05, forward_reward_weight=2)),
    ("Ant-v5", dict(main_body="torso", include_cfrc_ext_in_observation=False, contact_force_range=(-0.5, 2.0))),
    ("Ant-v5", dict(main_body="aux_2")),
    ("Ant-v5", dict(main_body=8, reset_noise_scale=0.3)),
    ("Ant-v5", dict(exclude_current_positions_from_observation=False, terminate_when_unhealthy=False)),
    ("Ant-v5", dict(healthy_z_range=(0.3, 0.9), contact_cost_weight=1e-3, healthy_reward=2)),
]


@pytest.mark.parametrize(("env_id", "env_kwargs"), NON_DEFAULT_KWARGS)
def test_env_kwargs_are_gymnasiums(env_id, env_kwargs):
    env_kwargs = {**env_kwargs, "max_episode_steps": 50}
    ours = make_batch_vec_env(env_id, N_ENVS, seed=3, env_kwargs=env_kwargs)
    assert ours.observation_space == gym.make(env_id, **env_kwargs).observation_space
    run_side_by_side(ours, reference_vec_env(env_id, N_ENVS, seed=3, env_kwargs=env_kwargs), n_steps=120, seed=1)


@pytest.mark.parametrize(
    "env_id", ["sb3_wp/CartPoleSwingUp-v0", "sb3_wp/CartPoleSwingUp-v1", "sb3_wp/FlappingPlate-v0"]
)
def test_the_projects_envs_through_the_same_entry(env_id):
    ours = make_batch_vec_env(env_id, 2, seed=4)
    run_side_by_side(ours, reference_vec_env(env_id, 2, seed=4, env_kwargs={}), n_steps=250, seed=2)


def test_seeding_and_monitor_file_as_make_vec_env(tmp_path):
    ours = make_batch_vec_env("Hopper-v5", 2, seed=7, start_index=3, monitor_dir=str(tmp_path / "logs"))
    theirs = make_vec_env("Hopper-v5", 2, seed=7, start_index=3)
    assert bits(ours.action_space.sample()) == bits(theirs.action_space.sample())
    assert bits(ours.reset()) == bits(theirs.reset())
    lengths = []
    rng = np.random.default_rng(0)
    for _ in range(100):
        _, _, _, infos = ours.step(rng.uniform(-1, 1, (2, 3)).astype(np.float32))
        lengths += [info["episode"]["l"] for info in infos if "episode" in info]
    log = pd.read_csv(tmp_path / "logs" / "batch.monitor.csv", skiprows=1)
    assert lengths and log["l"].tolist() == lengths


def test_vec_env_kwargs_reach_the_batch_env():
    # The time limit given to the batch env instead of gym.make: the same episodes.
    ours = make_batch_vec_env("Swimmer-v5", 2, seed=1, vec_env_kwargs={"max_episode_steps": 7})
    reference = reference_vec_env("Swimmer-v5", 2, seed=1, env_kwargs={"max_episode_steps": 7})
    assert run_side_by_side(ours, reference, n_steps=29, seed=0) == (0, 8)


@pytest.mark.parametrize(
    ("env_kwargs", "named"),
    [
        ({"healthy_reward_weight": 1.0}, "'healthy_reward_weight'"),
        ({"healthy_z_range": 0.7}, "healthy_z_range"),
        ({"healthy_state_range": (-1.0, "1")}, "healthy_state_range"),
        ({"ctrl_cost_weight": "0.1"}, "ctrl_cost_weight"),
        ({"healthy_reward": True}, "healthy_reward"),
        ({"terminate_when_unhealthy": "yes"}, "terminate_when_unhealthy"),
        ({"exclude_current_positions_from_observation": 0}, "exclude_current_positions_from_observation"),
        ({"frame_skip": 0}, "frame_skip"),
        ({"frame_skip": 2.0}, "frame_skip"),
    ],
)
def test_bad_env_kwargs_are_refused_by_name_before_anything_is_built(tmp_path, env_kwargs, named):
    with pytest.raises(ValueError, match=f"env_kwargs: .*{named}"):
        make_batch_vec_env("Hopper-v5", 2, env_kwargs=env_kwargs, monitor_dir=str(tmp_path / "logs"))
    assert not (tmp_path / "logs").exists()


def test_ant_main_body_must_be_a_body_of_the_model():
    with pytest.raises(ValueError, match=r"main_body must be a body index in \[0, 14\) or a body name.*'head'"):
        make_batch_vec_env("Ant-v5", env_kwargs={"main_body": "head"})
    with pytest.raises(ValueError, match=r"main_body.*14"):
        make_batch_vec_env("Ant-v5", env_kwargs={"main_body": 14})


@pytest.mark.parametrize("env_id", ["Humanoid-v5", "Hopper-v4", "InvertedPendulum-v5", "CartPole-v1"])
def test_gymnasium_envs_without_a_batch_task_are_refused_by_name(tmp_path, env_id):
    with pytest.raises(ValueError, match=f"no batch task reproduces gymnasium's '{env_id}'; .*Swimmer-v5"):
        make_batch_vec_env(env_id, monitor_dir=str(tmp_path / "logs"))
    assert not (tmp_path / "logs").exists()


def test_bad_env_id_and_start_index():
    with pytest.raises(ValueError, match="env_id must be a registered env id, got 'Hopper-v99'"):
        make_batch_vec_env("Hopper-v99")
    with pytest.raises(ValueError, match="start_index must be an integer >= 0, got -1"):
        make_batch_vec_env("Hopper-v5", start_index=-1)


def test_gymnasiums_registrations_are_left_alone():
    for env_id in LOCOMOTION_IDS:
        spec = gym.spec(env_id)
        assert spec.entry_point.startswith("gymnasium.envs.mujoco.") and spec.vector_entry_point is None
        assert BATCH_TASKS[env_id] is LOCOMOTION_TASKS[env_id]
        assert LOCOMOTION_TASKS[env_id].env_id == env_id


@pytest.mark.parametrize("env_id", ["Swimmer-v5", "Hopper-v5", "HalfCheetah-v5", "Walker2d-v5"])
def test_packaged_locomotion_entry_trains_on_the_batch_env_with_dummy_vec_envs_weights(tmp_path, env_id):
    # The packaged entry says vec_env: batch; dummy is rl_zoo3's DummyVecEnv over gymnasium's env.
    assert config_entries(CONFIG_DIR / "wp.yml")[env_id]["vec_env"] == "batch"
    weights = {}
    for vec_env in ("batch", "dummy"):
        folder = tmp_path / vec_env
        code = train(
            ["--env", env_id, "-f", str(folder), "-n", "3000", "--seed", "2", "--eval-freq", "-1", "--verbose", "0",
             "-params", f"vec_env:'{vec_env}'", "n_envs:3", "--env-kwargs", "max_episode_steps:100"]
        )  # fmt: skip
        assert code == 0
        run = folder / "wp" / f"{env_id}_1"
        weights[vec_env] = WeightPerturbation.load(run / f"{env_id}.zip").policy.flat_parameters().numpy()
        monitor_files = {path.name for path in run.glob("*monitor.csv")}
        assert monitor_files == (
            {"batch.monitor.csv"} if vec_env == "batch" else {"0.monitor.csv", "1.monitor.csv", "2.monitor.csv"}
        )
    assert np.array_equal(weights["batch"], weights["dummy"])
    assert np.abs(weights["batch"]).max() > 0


def test_zoo_vec_env_must_be_dummy_or_batch(tmp_path, capsys):
    assert train(["--env", "Swimmer-v5", "-f", str(tmp_path), "-n", "100", "-params", "vec_env:'subproc'"]) == 2
    assert (
        "vec_env must be 'dummy' or 'batch' ('rollout' is an older name of it), got 'subproc'"
        in capsys.readouterr().err
    )


@pytest.mark.parametrize("env_id", sorted(TERMINATING_IDS))
def test_healthy_at_the_bounds_and_on_non_finite_states_as_gymnasiums(env_id):
    # States no random episode reaches: exactly on each bound of the healthy ranges, and non-finite entries.
    env = gym.make(env_id).unwrapped
    task = LOCOMOTION_TASKS[env_id](env.model)
    parameters = task.parameters
    rng = np.random.default_rng(0)
    qpos = np.tile(env.init_qpos, (40, 1))
    qvel = np.zeros((40, env.model.nv))
    column = {"healthy_z_range": 2 if env_id == "Ant-v5" else 1, "healthy_angle_range": 2}
    row = 0
    for name, (low, high) in ((n, parameters[n]) for n in parameters if n in column):
        for value in (low, high, np.nextafter(low, np.inf), np.nextafter(high, -np.inf)):
            qpos[row, column[name]] = value
            row += 1
    for value in (np.nan, np.inf, -np.inf, 100.0, -100.0, np.nextafter(100.0, 0)):
        qpos[row, rng.integers(env.model.nq)] = value
        qvel[row + 1, rng.integers(env.model.nv)] = value
        row += 2
    expected = []
    for state_qpos, state_qvel in zip(qpos, qvel, strict=True):
        env.data.qpos[:], env.data.qvel[:] = state_qpos, state_qvel
        expected.append(bool(env.is_healthy))
    np.testing.assert_array_equal(task.is_healthy({"qpos": qpos, "qvel": qvel}), expected)
    assert 0 < sum(expected) < len(expected)


def test_compare_trains_the_wp_entry_on_the_batch_env_and_the_ars_offset_on_dummy_vec_env(tmp_path):
    # ARS's alive bonus offset wraps each sub-env (a gymnasium wrapper), which only DummyVecEnv has.
    out = tmp_path / "compare"
    argv = ["--env", "Hopper-v5", "--algos", "wp", "wp-ars", "--seeds", "1", "--budget", "2000", "--n-evals", "1"]
    assert compare_main([*argv, "--eval-episodes", "1", "--out", str(out)]) == 0
    runs = out / "runs"
    assert {path.name for path in (runs / "wp").rglob("*monitor.csv")} == {"batch.monitor.csv"}
    assert {path.name for path in (runs / "wp-ars").rglob("*monitor.csv")} == {
        f"{rank}.monitor.csv" for rank in range(8)
    }


def test_make_rollout_vec_env_is_the_older_name():
    assert make_rollout_vec_env is make_batch_vec_env
