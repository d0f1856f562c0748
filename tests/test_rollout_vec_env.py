import pickle
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch as th
from conftest import run_render_script
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecNormalize

import sb3_wp.envs.rollout_vec_env as rollout_vec_env
from sb3_wp import WeightPerturbation
from sb3_wp.envs import CartPoleSwingUpEnv, RolloutVecEnv, RolloutVectorEnv, make_rollout_vec_env
from sb3_wp.envs.cartpole_swingup_v0 import DEFAULT_XML

ENV_ID = "sb3_wp/CartPoleSwingUp-v0"
N_ENVS = 5


def bang_bang_actions(n_steps: int, n_envs: int, seed: int) -> np.ndarray:
    """Random actions, with some sub-envs driven into the end stops (joint limits) again and again."""
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1.3, 1.3, size=(n_steps, n_envs, 1)).astype(np.float32)
    pushing = np.sign(np.sin(np.arange(n_steps) / 35.0))[:, None]
    actions[:, : n_envs // 2 + 1, 0] = pushing
    return actions


def single_env_trajectories(actions: np.ndarray, seed: int, env_id: str = ENV_ID, **env_kwargs) -> list[list[tuple]]:
    """The reference: one gymnasium env per sub-env, seeded ``seed + i``, reset by hand at each episode end."""
    trajectories = []
    for index in range(actions.shape[1]):
        env = gym.make(env_id, **env_kwargs)
        obs, _ = env.reset(seed=seed + index)
        steps = [(obs, None, None, None, None)]
        for action in actions[:, index]:
            obs, reward, terminated, truncated, info = env.step(action)
            # Once rl_zoo3 is imported, its patched TimeLimit adds this key to every env's info.
            info.pop("TimeLimit.truncated", None)
            steps.append((obs, reward, terminated, truncated, info))
            if terminated or truncated:
                obs, _ = env.reset()
                steps.append((obs, None, None, None, None))
        trajectories.append(steps)
    return trajectories


def batched_trajectories(venv: RolloutVecEnv, actions: np.ndarray, seed: int) -> list[list[tuple]]:
    venv.seed(seed)
    obs = venv.reset()
    trajectories = [[(obs[index], None, None, None, None)] for index in range(venv.num_envs)]
    for action in actions:
        new_obs, rewards, terminated, truncated, infos = venv.step_arrays(action)
        for index in range(venv.num_envs):
            info = {key: column[index].item() for key, column in infos.items()}
            done = terminated[index] or truncated[index]
            entry = (
                new_obs[index].copy(),
                float(rewards[index]),
                bool(terminated[index]),
                bool(truncated[index]),
                info,
            )
            trajectories[index].append(entry)
            if done:
                reset_obs, _ = venv._reset_sub_env(index)
                trajectories[index].append((reset_obs, None, None, None, None))
                new_obs[index] = reset_obs
    return trajectories


def assert_same_trajectories(batched: list[list[tuple]], single: list[list[tuple]]) -> None:
    assert len(batched) == len(single)
    for index, (ours, theirs) in enumerate(zip(batched, single, strict=True)):
        assert len(ours) == len(theirs), f"sub-env {index}: {len(ours)} vs {len(theirs)} entries"
        for step, (a, b) in enumerate(zip(ours, theirs, strict=True)):
            np.testing.assert_array_equal(a[0], b[0], err_msg=f"sub-env {index}, entry {step}: observation")
            assert a[1:] == b[1:], f"sub-env {index}, entry {step}: {a[1:]} != {b[1:]}"


def test_each_sub_env_follows_the_single_env_bit_for_bit_through_end_stops_and_resets():
    actions = bang_bang_actions(450, N_ENVS, seed=0)
    venv = RolloutVecEnv(ENV_ID, N_ENVS, n_threads=2, env_kwargs=dict(reset_noise_scale=0.2))
    batched = batched_trajectories(venv, actions, seed=11)
    single = single_env_trajectories(actions, seed=11, reset_noise_scale=0.2)
    assert_same_trajectories(batched, single)
    # The test means something only if the cart hit the stops and episodes ended on the time limit.
    positions = np.array([entry[0][0] for entry in batched[0]])
    assert np.abs(positions).max() > 2.0
    assert sum(entry[3] is True for entry in batched[0]) == 2


def test_v1_sub_envs_end_at_the_stops_as_the_single_env_does():
    actions = bang_bang_actions(450, N_ENVS, seed=1)
    venv = RolloutVecEnv("sb3_wp/CartPoleSwingUp-v1", N_ENVS, n_threads=2, env_kwargs=dict(reset_noise_scale=0.2))
    batched = batched_trajectories(venv, actions, seed=5)
    assert_same_trajectories(
        batched, single_env_trajectories(actions, 5, "sb3_wp/CartPoleSwingUp-v1", reset_noise_scale=0.2)
    )
    # Sub-env 0 is driven into the stops: its episodes end there, charged for the time left.
    stops = [entry for entry in batched[0] if entry[2] is True]
    assert stops and all(entry[4]["touching_stop"] and entry[4]["cost_stop"] > 0 for entry in stops)


@pytest.mark.parametrize("n_threads", [0, 1, 3])
def test_thread_count_does_not_change_the_trajectories(n_threads):
    actions = bang_bang_actions(120, 4, seed=1)
    reference = batched_trajectories(RolloutVecEnv(ENV_ID, 4, n_threads=2), actions, seed=0)
    assert_same_trajectories(batched_trajectories(RolloutVecEnv(ENV_ID, 4, n_threads=n_threads), actions, 0), reference)


def test_sb3_api_matches_dummy_vec_env_with_auto_reset():
    env_kwargs = dict(reset_noise_scale=0.1)
    ours = make_rollout_vec_env(ENV_ID, N_ENVS, seed=3, n_threads=2, env_kwargs=env_kwargs)
    theirs = make_vec_env(ENV_ID, n_envs=N_ENVS, seed=3, env_kwargs=env_kwargs)
    np.testing.assert_array_equal(ours.reset(), theirs.reset())
    n_dones = 0
    for action in bang_bang_actions(230, N_ENVS, seed=2):
        obs, rewards, dones, infos = ours.step(action)
        ref_obs, ref_rewards, ref_dones, ref_infos = theirs.step(action)
        np.testing.assert_array_equal(obs, ref_obs)
        np.testing.assert_array_equal(rewards, ref_rewards)
        assert rewards.dtype == ref_rewards.dtype
        np.testing.assert_array_equal(dones, ref_dones)
        for info, ref_info in zip(infos, ref_infos, strict=True):
            episode, ref_episode = info.pop("episode", None), ref_info.pop("episode", None)
            assert info.keys() == ref_info.keys()
            for key, value in ref_info.items():
                np.testing.assert_array_equal(info[key], value)
                assert type(info[key]) is type(value), key
            assert (episode is None) == (ref_episode is None)
            if episode is not None:
                n_dones += 1
                # VecMonitor sums the float32 rewards of the VecEnv, Monitor the float64 ones of the env.
                assert episode["l"] == ref_episode["l"] == 200
                assert episode["r"] == pytest.approx(ref_episode["r"], abs=1e-4)
                assert info["TimeLimit.truncated"] and "terminal_observation" in info
    assert n_dones == N_ENVS


def test_seeding_reproduces_and_distinguishes():
    actions = bang_bang_actions(40, 3, seed=4)
    venv = RolloutVecEnv(ENV_ID, 3, n_threads=2, env_kwargs=dict(reset_noise_scale=0.1))
    first = batched_trajectories(venv, actions, seed=7)
    assert_same_trajectories(batched_trajectories(venv, actions, seed=7), first)
    other = batched_trajectories(venv, actions, seed=8)
    assert not np.array_equal(first[0][0][0], other[0][0][0])
    # Sub-env i starts from seed + i, as with make_vec_env.
    np.testing.assert_array_equal(first[1][0][0], other[0][0][0])


def test_instability_truncates_the_sub_env_that_blew_up_only():
    # Beyond MuJoCo's largest allowed velocity (1e10): it warns and resets that sub-env's state.
    actions = np.zeros((12, 3, 1), dtype=np.float32)
    actions[5, 1] = 1.0
    env_kwargs = dict(force_limit=1e13)
    venv = RolloutVecEnv(ENV_ID, 3, n_threads=2, env_kwargs=env_kwargs)
    batched = batched_trajectories(venv, actions, seed=0)
    assert_same_trajectories(batched, single_env_trajectories(actions, seed=0, **env_kwargs))
    flags = [[entry[4]["physics_unstable"] for entry in steps if entry[4] is not None] for steps in batched]
    assert flags[1][5] and sum(flags[1]) == 1 and batched[1][6][3] is True
    assert not any(flags[0]) and not any(flags[2])


def test_vec_normalize_on_top_matches_and_round_trips(tmp_path):
    ours = VecNormalize(make_rollout_vec_env(ENV_ID, 3, seed=0, n_threads=2))
    theirs = VecNormalize(make_vec_env(ENV_ID, n_envs=3, seed=0))
    np.testing.assert_array_equal(ours.reset(), theirs.reset())
    for action in bang_bang_actions(220, 3, seed=5):
        obs, rewards, _, infos = ours.step(action)
        ref_obs, ref_rewards, _, ref_infos = theirs.step(action)
        np.testing.assert_array_equal(obs, ref_obs)
        np.testing.assert_array_equal(rewards, ref_rewards)
        for info, ref_info in zip(infos, ref_infos, strict=True):
            if "terminal_observation" in ref_info:
                np.testing.assert_array_equal(info["terminal_observation"], ref_info["terminal_observation"])
    ours.save(tmp_path / "vecnormalize.pkl")
    loaded = VecNormalize.load(tmp_path / "vecnormalize.pkl", make_rollout_vec_env(ENV_ID, 3, n_threads=2))
    np.testing.assert_array_equal(loaded.obs_rms.mean, ours.obs_rms.mean)


def test_pickled_env_continues_identically():
    venv = RolloutVecEnv(ENV_ID, 3, n_threads=2, env_kwargs=dict(reset_noise_scale=0.1))
    venv.seed(0)
    venv.reset()
    actions = bang_bang_actions(60, 3, seed=6)
    for action in actions[:30]:
        venv.step(action)
    clone = pickle.loads(pickle.dumps(venv))
    for action in actions[30:]:
        obs, rewards, _, _ = venv.step(action)
        clone_obs, clone_rewards, _, _ = clone.step(action)
        np.testing.assert_array_equal(obs, clone_obs)
        np.testing.assert_array_equal(rewards, clone_rewards)


def test_make_vec_uses_the_vector_entry_point_and_matches_sync_vector_env():
    kwargs = dict(num_envs=3, reset_noise_scale=0.1)
    ours = gym.make_vec(ENV_ID, vectorization_mode="vector_entry_point", n_threads=2, **kwargs)
    assert isinstance(ours, RolloutVectorEnv) and ours.vec_env.max_episode_steps == 200
    same_step = dict(autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    theirs = gym.make_vec(ENV_ID, vectorization_mode="sync", vector_kwargs=same_step, **kwargs)
    np.testing.assert_array_equal(ours.reset(seed=5)[0], theirs.reset(seed=5)[0])
    n_final = 0
    for action in bang_bang_actions(210, 3, seed=7):
        step, ref_step = ours.step(action), theirs.step(action)
        for value, ref_value in zip(step[:4], ref_step[:4], strict=True):
            np.testing.assert_array_equal(value, ref_value)
        infos, ref_infos = step[4], ref_step[4]
        assert infos.keys() == ref_infos.keys()
        for key, ref_value in ref_infos.items():
            if key == "final_obs":
                n_final += 1
                for final, ref_final in zip(infos[key], ref_value, strict=True):
                    np.testing.assert_array_equal(final, ref_final)
            elif key == "final_info":
                # Once rl_zoo3 is imported, its patched TimeLimit adds this key to every env's info.
                ref_value = {k: v for k, v in ref_value.items() if not k.endswith("TimeLimit.truncated")}
                assert infos[key].keys() == ref_value.keys()
                for info_key in ref_value:
                    np.testing.assert_array_equal(infos[key][info_key], ref_value[info_key])
            else:
                np.testing.assert_array_equal(infos[key], ref_value)
    assert n_final == 1


def test_register_envs_registers_each_id_once_with_its_vector_entry_point(monkeypatch):
    import warnings

    from sb3_wp.envs import register_envs

    ids = [env_id for env_id in gym.registry if env_id.startswith("sb3_wp/")]
    assert len(ids) == 4
    for env_id in ids:
        monkeypatch.delitem(gym.registry, env_id)
    register_envs()
    assert sorted(env_id for env_id in gym.registry if env_id.startswith("sb3_wp/")) == sorted(ids)
    entry_points = {
        "v0": "sb3_wp.envs.cartpole_swingup_v0:CartPoleSwingUpEnv",
        "v1": "sb3_wp.envs.cartpole_swingup_v1:CartPoleSwingUpV1Env",
    }
    for version, entry_point in entry_points.items():
        spec = gym.spec(f"sb3_wp/CartPoleSwingUp-{version}")
        assert spec.entry_point == entry_point
        assert spec.max_episode_steps == 200
        assert spec.vector_entry_point.func is RolloutVectorEnv and spec.vector_entry_point.args == (spec.id,)
    assert gym.spec("sb3_wp/QuadraticBowl-v0").entry_point == "sb3_wp.envs.quadratic_bowl_v0:QuadraticBowlEnv"
    specs = {env_id: gym.spec(env_id) for env_id in ids}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # gymnasium warns when an id is registered again
        register_envs()
    assert all(gym.spec(env_id) is spec for env_id, spec in specs.items())


def test_weight_perturbation_learns_the_same_weights_as_on_dummy_vec_env():
    config = dict(
        policy="BarycentricPolicy",
        learning_rate=0.5,
        noise_kwargs={"sigma": 0.3},
        n_perturbations=6,
        policy_kwargs={"low": [-2, 0, -4, -10], "high": [2, 2 * np.pi, 4, 10], "n_points": [2, 8, 2, 9]},
        seed=0,
    )
    ours = WeightPerturbation(env=make_rollout_vec_env(ENV_ID, 7, seed=0, n_threads=2), **config)
    theirs = WeightPerturbation(env=make_vec_env(ENV_ID, n_envs=7, seed=0), **config)
    ours.learn(4 * 7 * 200)
    theirs.learn(4 * 7 * 200)
    assert ours.num_timesteps == theirs.num_timesteps
    assert th.equal(ours.policy.flat_parameters(), theirs.policy.flat_parameters())
    assert not th.equal(ours.policy.flat_parameters(), th.zeros(ours.policy.n_params))
    assert len(ours.ep_info_buffer) == len(theirs.ep_info_buffer) > 0


def test_evaluate_policy_sees_monitor_episodes():
    model = WeightPerturbation("LinearPolicy", make_rollout_vec_env(ENV_ID, 2, n_threads=2), seed=0)
    returns, lengths = evaluate_policy(
        model, make_rollout_vec_env(ENV_ID, 2, n_threads=2), n_eval_episodes=2, return_episode_rewards=True
    )
    # The zero policy hangs still: -4π² (float32 sums).
    np.testing.assert_allclose(returns, -4 * np.pi**2, rtol=1e-5)
    assert lengths == [200, 200]


def test_attributes_and_methods_reach_the_sub_envs():
    venv = RolloutVecEnv(ENV_ID, 3, n_threads=0, env_kwargs=dict(force_limit=80.0))
    assert venv.get_attr("force_limit") == [80.0] * 3
    venv.set_attr("reset_noise_scale", 0.1)
    assert venv.get_attr("reset_noise_scale", indices=[2]) == [0.1]
    assert venv.env_method("initial_task_state", indices=0)[0] == 0
    assert venv.env_is_wrapped(gym.wrappers.TimeLimit) == [True] * 3


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        (dict(num_envs=0), "num_envs"),
        (dict(n_threads=-1), "n_threads"),
        (dict(max_episode_steps=0), "max_episode_steps"),
    ],
)
def test_bad_arguments_raise(kwargs, name):
    with pytest.raises(ValueError, match=name):
        RolloutVecEnv(ENV_ID, **{"num_envs": 2, **kwargs})


def test_models_with_other_constraints_are_refused(tmp_path):
    xml = (
        Path(DEFAULT_XML)
        .read_text()
        .replace('limited="true" range="-2 2"', 'limited="true" range="-2 2" frictionloss="1"')
    )
    assert "frictionloss" in xml
    (tmp_path / "cartpole.xml").write_text(xml)
    with pytest.raises(ValueError, match="friction loss"):
        RolloutVecEnv(ENV_ID, 2, env_kwargs=dict(xml_file=str(tmp_path / "cartpole.xml")))
    for env_id in ("sb3_wp/FlappingPlate-v0", "sb3_wp/QuadraticBowl-v0"):
        with pytest.raises(ValueError, match="BatchTask"):
            RolloutVecEnv(env_id, 2)


def test_limit_check_is_what_keeps_the_end_stops_exact(monkeypatch):
    # Without the slack and the velocity reach, steps that touch the stops go through mujoco.rollout with a
    # cold solver warm start, and the trajectories part from the single env's.
    monkeypatch.setattr(
        rollout_vec_env.RolloutVecEnv, "_near_limit", lambda self, states: np.zeros(states.shape[:-1], bool)
    )
    actions = bang_bang_actions(150, 2, seed=0)
    with pytest.raises(AssertionError):
        assert_same_trajectories(
            batched_trajectories(RolloutVecEnv(ENV_ID, 2, n_threads=2), actions, 0), single_env_trajectories(actions, 0)
        )


RENDER_SCRIPT = """
import numpy as np, gymnasium as gym, sb3_wp
from sb3_wp.envs import RolloutVecEnv
venv = RolloutVecEnv("sb3_wp/CartPoleSwingUp-v0", 2, env_kwargs=dict(render_mode="rgb_array", width=96, height=64))
venv.reset()
single = gym.make("sb3_wp/CartPoleSwingUp-v0", render_mode="rgb_array", width=96, height=64)
single.reset(seed=0)
for _ in range(30):
    venv.step(np.ones((2, 1), dtype=np.float32))
    single.step(np.ones(1, dtype=np.float32))
frames = venv.get_images()
assert np.array_equal(frames[1], single.render()), "frame differs from the single env's"
assert frames[1].std() > 1.0
print("ok")
"""


def test_rendering_shows_the_batch_state():
    run_render_script(RENDER_SCRIPT)


def test_a_seeded_reset_through_env_method_restarts_that_sub_env_as_the_single_env():
    venv = RolloutVecEnv(ENV_ID, 3, n_threads=2, env_kwargs=dict(reset_noise_scale=0.2))
    venv.seed(0)
    venv.reset()
    actions = bang_bang_actions(30, 3, seed=2)
    for action in actions[:10]:
        venv.step_arrays(action)
    ((obs, _),) = venv.env_method("reset", seed=42, indices=1)
    single = gym.make(ENV_ID, reset_noise_scale=0.2)
    expected, _ = single.reset(seed=42)
    np.testing.assert_array_equal(obs, expected)
    for action in actions[10:]:
        observations, rewards, *_ = venv.step_arrays(action)
        expected, reward, *_ = single.step(action[1])
        np.testing.assert_array_equal(observations[1], expected)
        assert rewards[1] == reward


def cartpole_variant(tmp_path: Path, old: str, new: str) -> str:
    """The cart-pole's XML with one piece of text replaced: a model the single env and the batch both load."""
    xml = Path(DEFAULT_XML).read_text()
    assert old in xml
    path = tmp_path / f"variant_{abs(hash(new))}.xml"
    path.write_text(xml.replace(old, new))
    return str(path)


SLIDER_LIMIT = 'limited="true" range="-2 2"'


def limit_active(model: mujoco.MjModel, qpos: np.ndarray, qvel: np.ndarray) -> bool:
    """The reference: whether MuJoCo's forward pass at this state has an active constraint (the end stop)."""
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = qpos, qvel
    mujoco.mj_forward(model, data)
    return data.nefc > 0


LIMITS = {
    "stops": (SLIDER_LIMIT, SLIDER_LIMIT),
    "off-centre stops": (SLIDER_LIMIT, 'limited="true" range="-1.5 2.5"'),
    "stops with a margin": (SLIDER_LIMIT, SLIDER_LIMIT + ' margin="0.3"'),
    "stops and a limited hinge": (
        'type="hinge" axis="0 -1 0"',
        'type="hinge" axis="0 -1 0" limited="true" range="-2 5"',
    ),
}


@pytest.mark.parametrize(("frame_skip", "limits"), [(1, "stops"), (3, "stops"), *((2, limits) for limits in LIMITS)])
def test_every_step_that_meets_a_limit_is_redone_and_no_other(tmp_path, frame_skip, limits):
    """
    Exact only if each control step during which a joint limit is active (at the start or the end of any of
    its physics steps) runs on the sub-env's own MjData; fast only if the others go through mujoco.rollout.
    """
    n_envs, n_steps = 4, 240
    actions = bang_bang_actions(n_steps, n_envs, seed=3)
    actions[:, -1] = 0.0  # the last sub-env hangs still at the centre of the track
    xml = cartpole_variant(tmp_path, *LIMITS[limits])
    env_kwargs = dict(frame_skip=frame_skip, reset_noise_scale=0.1, xml_file=xml)
    venv = RolloutVecEnv(ENV_ID, n_envs, max_episode_steps=10_000, env_kwargs=env_kwargs)
    venv.seed(4)
    venv.reset()
    model = venv.model
    single = [gym.make(ENV_ID, max_episode_steps=10_000, **env_kwargs) for _ in range(n_envs)]
    for index, env in enumerate(single):
        env.reset(seed=4 + index)
    redone_steps = needed_steps = 0
    for action in actions:
        venv.step_arrays(action)
        for index, env in enumerate(single):
            data = env.unwrapped.data
            data.ctrl[:] = np.clip(action[index], -1, 1)
            states = [(data.qpos.copy(), data.qvel.copy())]
            for _ in range(frame_skip):
                mujoco.mj_step(model, data)
                states.append((data.qpos.copy(), data.qvel.copy()))
            np.testing.assert_array_equal(venv._states[index, 1:3], data.qpos, err_msg=f"sub-env {index}")
            needed = any(limit_active(model, qpos, qvel) for qpos, qvel in states)
            needed_steps += needed
            redone_steps += venv._data_current[index]
            if needed:
                assert venv._data_current[index], "a step that met a limit went through mujoco.rollout"
        assert not venv._data_current[-1], "a sub-env far from the limits was stepped on its own MjData"
        # The flag for the next step is the verdict on the state the batch now holds.
        np.testing.assert_array_equal(venv._start_near_limit, venv._near_limit(venv._states))
    assert needed_steps > 10 and redone_steps < 3 * needed_steps


def test_stops_off_centre_and_a_start_next_to_one_stay_exact(tmp_path):
    """Asymmetric stops, the cart starting a millimetre from one: the first step after every reset is redone."""
    xml = cartpole_variant(tmp_path, SLIDER_LIMIT, 'limited="true" range="-0.001 1.5"')
    actions = bang_bang_actions(120, 3, seed=5)
    venv = RolloutVecEnv(ENV_ID, 3, max_episode_steps=25, env_kwargs=dict(xml_file=xml))
    batched = batched_trajectories(venv, actions, seed=6)
    assert_same_trajectories(batched, single_env_trajectories(actions, 6, max_episode_steps=25, xml_file=xml))
    assert sum(entry[3] is True for entry in batched[0]) == 4


def test_a_model_without_joint_limits_goes_through_mujoco_rollout_only(tmp_path):
    xml = cartpole_variant(tmp_path, SLIDER_LIMIT, 'limited="false" range="-2 2"')
    actions = bang_bang_actions(150, 3, seed=6)
    venv = RolloutVecEnv(ENV_ID, 3, env_kwargs=dict(xml_file=xml))
    batched = batched_trajectories(venv, actions, seed=1)
    assert_same_trajectories(batched, single_env_trajectories(actions, 1, xml_file=xml))
    assert np.abs([entry[0][0] for entry in batched[0]]).max() > 2.0, "no stop holds the cart"
    assert not venv._data_current.any()


CONSTRAINTS = {
    "contacts": ('<geom contype="0" conaffinity="0"/>', '<geom contype="1" conaffinity="1"/>'),
    "friction loss": (SLIDER_LIMIT, SLIDER_LIMIT + ' frictionloss="1"'),
    "equality constraints": (
        "</worldbody>",
        '</worldbody><equality><joint joint1="slider" joint2="hinge"/></equality>',
    ),
    "tendon limits": (
        "</worldbody>",
        '</worldbody><tendon><fixed limited="true" range="-1 1"><joint joint="slider" coef="1"/></fixed></tendon>',
    ),
    "ball-joint limits": (
        '<body name="pole">',
        '<body name="bob" pos="0 0 1"><joint type="ball" limited="true" range="0 1"/>'
        '<inertial pos="0 0 0" mass="0.1" diaginertia="1e-3 1e-3 1e-3"/></body><body name="pole">',
    ),
}


@pytest.mark.parametrize("source", CONSTRAINTS)
def test_each_other_constraint_is_refused_by_name(tmp_path, source):
    xml = cartpole_variant(tmp_path, *CONSTRAINTS[source])
    with pytest.raises(ValueError) as error:
        RolloutVecEnv(ENV_ID, 2, env_kwargs=dict(xml_file=xml))
    assert str(error.value) == (
        f"RolloutVecEnv steps models whose only constraints are slide and hinge joint limits; {ENV_ID!r} has "
        f"{source}, for which mujoco.rollout cannot carry the solver's warm start between control steps"
    )


def test_several_constraints_are_listed_together_and_inert_geoms_are_accepted(tmp_path):
    xml = Path(cartpole_variant(tmp_path, *CONSTRAINTS["friction loss"])).read_text()
    (tmp_path / "both.xml").write_text(xml.replace(*CONSTRAINTS["equality constraints"]))
    with pytest.raises(ValueError, match=f"; {ENV_ID!r} has friction loss, equality constraints, for which"):
        RolloutVecEnv(ENV_ID, 2, env_kwargs=dict(xml_file=str(tmp_path / "both.xml")))
    # Geoms that can collide with nothing, or with contacts switched off, make no constraint.
    one_sided = cartpole_variant(tmp_path, '<geom contype="0" conaffinity="0"/>', '<geom contype="1" conaffinity="0"/>')
    no_contacts = Path(cartpole_variant(tmp_path, *CONSTRAINTS["contacts"])).read_text()
    switched_off = no_contacts.replace(
        'gravity="0 0 -9.81"/>', 'gravity="0 0 -9.81"><flag contact="disable"/></option>'
    )
    (tmp_path / "off.xml").write_text(switched_off)
    for xml in (one_sided, str(tmp_path / "off.xml")):
        assert RolloutVecEnv(ENV_ID, 2, env_kwargs=dict(xml_file=xml)).num_envs == 2


class OptionsRecordingCartPole(CartPoleSwingUpEnv):
    """The cart-pole, remembering the options of its last reset (the project's envs take none)."""

    def reset(self, *, seed=None, options=None):
        self.last_options = options
        return super().reset(seed=seed, options=options)


@pytest.fixture
def options_env_id(monkeypatch):
    env_id = "sb3_wp/OptionsRecordingCartPole-v0"
    monkeypatch.setitem(
        gym.registry,
        env_id,
        gym.envs.registration.EnvSpec(env_id, entry_point=OptionsRecordingCartPole, max_episode_steps=200),
    )
    return env_id


def test_reset_options_reach_the_sub_envs_through_every_entry(options_env_id):
    venv = RolloutVecEnv(options_env_id, 3)
    venv.set_options([{"a": 1}, {}, {"c": 3}])
    venv.reset()
    assert venv.get_attr("last_options") == [{"a": 1}, None, {"c": 3}]
    venv.reset()  # SB3: options apply to the next reset only
    assert venv.get_attr("last_options") == [None] * 3
    venv.env_method("reset", seed=1, options={"d": 4}, indices=[1])
    assert venv.get_attr("last_options") == [None, {"d": 4}, None]
    vector = RolloutVectorEnv(options_env_id, 2)
    vector.reset(seed=0, options={"e": 5})
    assert vector.vec_env.get_attr("last_options") == [{"e": 5}] * 2


def test_indices_select_the_sub_envs_of_set_attr_env_method_and_env_is_wrapped():
    venv = RolloutVecEnv(ENV_ID, 3)
    venv.set_attr("angle_cost_weight", 5.0, indices=[1])
    assert venv.get_attr("angle_cost_weight") == [1.0, 5.0, 1.0]
    arguments = (0.5, np.pi + 0.1, 0.3, 0)
    ((reward, *_),) = venv.env_method("task_terms", *arguments, indices=[1])
    assert reward == CartPoleSwingUpEnv(angle_cost_weight=5.0).task_terms(*arguments)[0]
    ((keyword_reward, *_),) = venv.env_method("task_terms", *arguments[:2], control=0.3, upright_steps=0, indices=2)
    assert keyword_reward == CartPoleSwingUpEnv().task_terms(*arguments)[0]
    assert venv.env_is_wrapped(gym.wrappers.TimeLimit, indices=[0, 2]) == [True, True]
    # A reset's seed may be given by position too, as _reset_sub_env takes it (a noisy start tells seeds apart).
    noisy = RolloutVecEnv(ENV_ID, 2, env_kwargs=dict(reset_noise_scale=0.2))
    ((by_position, _),) = noisy.env_method("reset", 9, indices=[0])
    np.testing.assert_array_equal(by_position, gym.make(ENV_ID, reset_noise_scale=0.2).reset(seed=9)[0])


def test_the_constructor_keeps_what_it_is_given():
    venv = RolloutVecEnv(ENV_ID, 1, n_threads=3, max_episode_steps=1, env_kwargs=dict(render_mode="rgb_array"))
    assert (venv.env_id, venv.num_envs, venv.n_threads, venv.pool_threads, venv.render_mode) == (
        ENV_ID,
        1,
        3,
        3,
        "rgb_array",
    )
    venv.reset()
    *_, truncated, _ = venv.step_arrays(np.zeros((1, 1), np.float32))
    assert truncated.tolist() == [True], "one-step episodes"
    assert [RolloutVecEnv(ENV_ID, 2, n_threads=n).pool_threads for n in (None, 0, 1, 2)] == [0, 0, 0, 2]
    assert RolloutVecEnv(ENV_ID, 2).n_threads == 0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(num_envs=True), "num_envs must be an integer >= 1, got True"),
        (dict(num_envs=2.0), "num_envs must be an integer >= 1, got 2.0"),
        (dict(num_envs=0), "num_envs must be an integer >= 1, got 0"),
        (dict(n_threads=False), "n_threads must be None or an integer >= 0, got False"),
        (dict(n_threads=2.0), "n_threads must be None or an integer >= 0, got 2.0"),
        (dict(max_episode_steps=True), "max_episode_steps must be None or an integer >= 1, got True"),
        (dict(max_episode_steps=5.0), "max_episode_steps must be None or an integer >= 1, got 5.0"),
        (
            dict(env_id="Pendulum-v1"),
            (
                "env_id must name a MuJoCo env whose task implements sb3_wp.envs.mujoco_batch.BatchTask, "
                "got 'Pendulum-v1' (PendulumEnv)"
            ),
        ),
    ],
)
def test_bad_arguments_are_refused_with_their_exact_message(kwargs, message):
    with pytest.raises(ValueError) as error:
        RolloutVecEnv(**{"env_id": ENV_ID, "num_envs": 2, **kwargs})
    assert str(error.value) == message


def test_make_rollout_vec_env_defaults_seeding_and_monitor_file(tmp_path):
    import pandas as pd

    assert make_rollout_vec_env(ENV_ID).num_envs == 1
    assert make_rollout_vec_env(ENV_ID, 2, n_threads=2).venv.n_threads == 2
    reference = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    reference.seed(5)
    np.testing.assert_array_equal(make_rollout_vec_env(ENV_ID, 2, seed=5).action_space.sample(), reference.sample())
    monitor_dir = tmp_path / "logs" / "monitor"
    for _ in range(2):  # a second run into the same folder is no error
        venv = make_rollout_vec_env(
            ENV_ID, 2, monitor_dir=str(monitor_dir), monitor_kwargs=dict(info_keywords=("is_success",))
        )
    venv.reset()
    for _ in range(200):
        venv.step(np.zeros((2, 1), np.float32))
    venv.close()
    log = pd.read_csv(monitor_dir / "rollout.monitor.csv", skiprows=1)
    assert list(log.columns) == ["r", "l", "t", "is_success"] and log["l"].tolist() == [200, 200]


def test_rollout_vector_env_keeps_what_it_is_given_and_seeds_as_gymnasium():
    vector = RolloutVectorEnv(ENV_ID, 1, n_threads=2, max_episode_steps=7, render_mode="rgb_array")
    assert (vector.vec_env.n_threads, vector.vec_env.max_episode_steps, vector.render_mode) == (2, 7, "rgb_array")
    assert vector.observation_space == gym.vector.utils.batch_space(vector.single_observation_space, 1)
    assert vector.action_space.shape == (1, 1) and vector.metadata == {
        **gym.make(ENV_ID).unwrapped.metadata,
        "autoreset_mode": gym.vector.AutoresetMode.SAME_STEP,
    }
    vector.reset()  # no seed
    ends = [vector.step(np.zeros((1, 1), np.float32))[3][0] for _ in range(14)]
    assert [step for step, end in enumerate(ends, 1) if end] == [7, 14]
    vector = RolloutVectorEnv(ENV_ID, 2, reset_noise_scale=0.3)
    assert vector.observation_space.shape == (2, 4) and vector.action_space.shape == (2, 1)
    observations, _ = vector.reset(seed=[11, None])
    with pytest.raises(ValueError, match=r"^seed must be None, an int or a list of 2 seeds, got 3 seeds$"):
        vector.reset(seed=[1, 2, 3])
    np.testing.assert_array_equal(observations[0], gym.make(ENV_ID, reset_noise_scale=0.3).reset(seed=11)[0])
    vector.reset(seed=8)
    reference = gym.vector.utils.batch_space(vector.single_action_space, 2)
    reference.seed(8)
    np.testing.assert_array_equal(vector.action_space.sample(), reference.sample())
    single = vector.single_action_space.sample()
    vector.single_action_space.seed(8)
    np.testing.assert_array_equal(vector.single_action_space.sample(), single)


def test_positions_and_velocities_read_qpos_and_qvel_out_of_a_state():
    from sb3_wp.envs import FlappingPlateEnv
    from sb3_wp.envs.mujoco_batch import ROLLOUT_STATE_SPEC as STATE_SPEC
    from sb3_wp.envs.mujoco_batch import positions, state_size, velocities

    model = FlappingPlateEnv().model  # its servo's filter adds an activation after qvel in the state
    assert model.na > 0
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    states = np.empty((2, 3, state_size(model)))
    expected_qpos, expected_qvel = rng.normal(size=(2, 3, model.nq)), rng.normal(size=(2, 3, model.nv))
    for index in np.ndindex(2, 3):
        data.qpos[:], data.qvel[:], data.act[:] = expected_qpos[index], expected_qvel[index], rng.normal(size=model.na)
        mujoco.mj_getState(model, data, states[index], STATE_SPEC)
    np.testing.assert_array_equal(positions(model, states), expected_qpos)
    np.testing.assert_array_equal(velocities(model, states), expected_qvel)


def test_without_a_renderer_images_are_none_and_synced_data_shows_the_batch_state():
    venv = RolloutVecEnv(ENV_ID, 2, n_threads=2)
    venv.reset()
    for _ in range(5):
        venv.step_arrays(np.full((2, 1), 0.5, np.float32))
    assert not venv._data_current.any(), "the steps went through mujoco.rollout"
    assert venv.get_images() == [None, None]
    env = venv._synced(1).unwrapped
    np.testing.assert_array_equal(env.data.qpos, venv._states[1, 1:3])
    np.testing.assert_array_equal(env.data.qvel, venv._states[1, 3:5])
    # mj_forward ran: the cart's body sits where the batch state puts it.
    assert env.data.body("cart").xpos[0] == venv._states[1, 1]
    vector = RolloutVectorEnv(ENV_ID, 2)
    vector.reset(seed=0)
    assert vector.render() == (None, None)
    assert venv._pool is not None
    venv.close()
    assert venv._pool is None and venv._pool_data == []
    venv.close()  # closing twice is harmless
