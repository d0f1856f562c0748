import os
import pickle
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch as th
from gymnasium.envs.mujoco import MujocoEnv
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecNormalize

from sb3_wp import WeightPerturbation
from sb3_wp.envs import CartPoleSwingUpEnv, RolloutVecEnv, RolloutVectorEnv, make_rollout_vec_env
from sb3_wp.envs.cartpole_swingup_v0 import DEFAULT_XML
from sb3_wp.envs.mujoco_batch import (
    BATCH_TASKS,
    INSTABILITY_WARNINGS,
    PhysicsStep,
    TaskStep,
    data_fields,
    instability_count,
)
from sb3_wp.envs.rollout_vec_env import POOL_WORK, _changed_rows, _instability_counts, default_threads, physics_work
from sb3_wp.evaluation import VecEnvEvaluator

ENV_ID = "sb3_wp/CartPoleSwingUp-v0"
N_ENVS = 5
PLATE_ID = "sb3_wp/FlappingPlate-v0"
#: A short plate trial: 2 heave periods of 100 control steps, the window opening after the first.
PLATE_KWARGS = dict(n_periods=2, warmup_periods=1)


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
        new_obs, rewards, terminated, truncated, infos, masks = venv.step_arrays(action)
        for index in range(venv.num_envs):
            present = [key for key in infos if key not in masks or masks[key][index]]
            info = {key: infos[key][index].item() for key in present}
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


@pytest.mark.parametrize("n_threads", [1, 2])
def test_each_sub_env_follows_the_single_env_bit_for_bit_through_end_stops_and_resets(n_threads):
    actions = bang_bang_actions(450, N_ENVS, seed=0)
    venv = RolloutVecEnv(ENV_ID, N_ENVS, n_threads=n_threads, env_kwargs=dict(reset_noise_scale=0.2))
    batched = batched_trajectories(venv, actions, seed=11)
    single = single_env_trajectories(actions, seed=11, reset_noise_scale=0.2)
    assert_same_trajectories(batched, single)
    # The test means something only if the cart hit the stops and episodes ended on the time limit.
    positions = np.array([entry[0][0] for entry in batched[0]])
    assert np.abs(positions).max() > 2.0
    assert sum(entry[3] is True for entry in batched[0]) == 2


@pytest.mark.parametrize("n_threads", [1, 2])
def test_v1_sub_envs_end_at_the_stops_as_the_single_env_does(n_threads):
    actions = bang_bang_actions(450, N_ENVS, seed=1)
    venv = RolloutVecEnv(
        "sb3_wp/CartPoleSwingUp-v1", N_ENVS, n_threads=n_threads, env_kwargs=dict(reset_noise_scale=0.2)
    )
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


def test_seeding_reproduces_and_distinguishes():
    actions = bang_bang_actions(40, 3, seed=4)
    venv = RolloutVecEnv(ENV_ID, 3, n_threads=2, env_kwargs=dict(reset_noise_scale=0.1))
    first = batched_trajectories(venv, actions, seed=7)
    assert_same_trajectories(batched_trajectories(venv, actions, seed=7), first)
    other = batched_trajectories(venv, actions, seed=8)
    assert not np.array_equal(first[0][0][0], other[0][0][0])
    # Sub-env i starts from seed + i, as with make_vec_env.
    np.testing.assert_array_equal(first[1][0][0], other[0][0][0])


@pytest.mark.parametrize("n_threads", [1, 2])
def test_instability_truncates_the_sub_env_that_blew_up_only(n_threads):
    # Beyond MuJoCo's largest allowed velocity (1e10): it warns and resets that sub-env's state at the second of
    # the control step's three physics steps, and the third runs on. The second blow-up, in the next episode, is
    # seen only if a reset clears the warning counters.
    actions = np.zeros((16, 3, 1), dtype=np.float32)
    actions[[5, 11], 1] = 1.0
    env_kwargs = dict(force_limit=1e13, frame_skip=3)
    venv = RolloutVecEnv(ENV_ID, 3, n_threads=n_threads, env_kwargs=env_kwargs)
    batched = batched_trajectories(venv, actions, seed=0)
    assert_same_trajectories(batched, single_env_trajectories(actions, seed=0, **env_kwargs))
    flags = [[entry[4]["physics_unstable"] for entry in steps if entry[4] is not None] for steps in batched]
    assert flags[1][5] and flags[1][11] and sum(flags[1]) == 2 and batched[1][6][3] is True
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


@pytest.mark.parametrize(
    ("env_id", "env_kwargs", "time_limit"),
    [(ENV_ID, dict(reset_noise_scale=0.1), 200), (PLATE_ID, PLATE_KWARGS, None)],
)
def test_make_vec_uses_the_vector_entry_point_and_matches_sync_vector_env(env_id, env_kwargs, time_limit):
    kwargs = dict(num_envs=3, **env_kwargs)
    ours = gym.make_vec(env_id, vectorization_mode="vector_entry_point", n_threads=2, **kwargs)
    assert isinstance(ours, RolloutVectorEnv) and ours.vec_env.max_episode_steps == time_limit
    same_step = dict(autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    theirs = gym.make_vec(env_id, vectorization_mode="sync", vector_kwargs=same_step, **kwargs)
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
    plate = gym.spec("sb3_wp/FlappingPlate-v0")
    assert plate.vector_entry_point.func is RolloutVectorEnv and plate.vector_entry_point.args == (plate.id,)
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


def test_ppo_on_the_plate_learns_the_same_weights_as_on_dummy_vec_env():
    from stable_baselines3 import PPO

    config = dict(n_steps=50, batch_size=50, n_epochs=2, seed=0, device="cpu")
    env_kwargs = dict(PLATE_KWARGS, noise_std=0.2)
    # Each built and trained in turn: PPO draws from torch's global generator, which its seed resets.
    ours = PPO("MlpPolicy", make_rollout_vec_env(PLATE_ID, 4, seed=0, n_threads=2, env_kwargs=env_kwargs), **config)
    ours.learn(4 * 50 * 5)
    theirs = PPO("MlpPolicy", make_vec_env(PLATE_ID, n_envs=4, seed=0, env_kwargs=env_kwargs), **config)
    theirs.learn(4 * 50 * 5)
    ours_parameters, theirs_parameters = ours.policy.parameters_to_vector(), theirs.policy.parameters_to_vector()
    np.testing.assert_array_equal(ours_parameters, theirs_parameters)
    assert len(ours.ep_info_buffer) == len(theirs.ep_info_buffer) == 4
    assert [info["r"] for info in ours.ep_info_buffer] == pytest.approx([info["r"] for info in theirs.ep_info_buffer])
    assert all(info["r"] > 0 for info in ours.ep_info_buffer), "the plate turned and the episodes were scored"


def test_open_loop_plate_policies_keep_their_fast_path_on_the_batch_env():
    from sb3_wp.evaluation import OpenLoopEvaluator, VecEnvEvaluator, make_evaluator
    from sb3_wp.policies import SplinePolicy, smoothed_square_wave

    # Without measurement noise: the closed loop draws each sub-env's from its own generator, the open loop all
    # episodes' from sub-env 0's.
    env_kwargs = dict(PLATE_KWARGS, noise_std=0.0)
    batch_env = RolloutVecEnv(PLATE_ID, 3, env_kwargs=env_kwargs)
    policy = SplinePolicy(batch_env.observation_space, batch_env.action_space)
    rng = np.random.default_rng(0)
    candidates = th.as_tensor(np.array(smoothed_square_wave()) + 0.3 * rng.standard_normal((3, 5)), dtype=th.float32)
    evaluator = make_evaluator(batch_env, policy)
    assert isinstance(evaluator, OpenLoopEvaluator)
    fast = evaluator.evaluate(candidates, 2, lambda n_env_steps, step_locals: True, seed=7)
    reference = OpenLoopEvaluator(make_vec_env(PLATE_ID, n_envs=3, env_kwargs=env_kwargs), policy)
    np.testing.assert_array_equal(
        fast.episode_returns, reference.evaluate(candidates, 2, lambda *_: True, seed=7).episode_returns
    )
    # Closed loop through the batch: the same episodes, rewards stored as float32 as in every SB3 VecEnv.
    stepped = VecEnvEvaluator(batch_env, policy).evaluate(candidates, 2, lambda *_: True, seed=7)
    np.testing.assert_allclose(stepped.episode_returns, fast.episode_returns, rtol=1e-6)
    assert np.unique(fast.episode_returns).size == 6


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


def test_rendering_shows_the_batch_state(run_render_script):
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


def test_stops_off_centre_and_a_start_next_to_one_stay_exact(tmp_path):
    """Asymmetric stops, the cart starting a millimetre from one: the stop is active from the first step on."""
    xml = cartpole_variant(tmp_path, SLIDER_LIMIT, 'limited="true" range="-0.001 1.5"')
    actions = bang_bang_actions(120, 3, seed=5)
    venv = RolloutVecEnv(ENV_ID, 3, max_episode_steps=25, env_kwargs=dict(xml_file=xml))
    batched = batched_trajectories(venv, actions, seed=6)
    assert_same_trajectories(batched, single_env_trajectories(actions, 6, max_episode_steps=25, xml_file=xml))
    assert sum(entry[3] is True for entry in batched[0]) == 4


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
}


def active_constraints(model: mujoco.MjModel, observations: np.ndarray) -> int:
    """The reference: MuJoCo's own count of active constraint rows at cart-pole states ``(x, θ, ẋ, θ̇)``."""
    data = mujoco.MjData(model)
    count = 0
    for observation in observations:
        data.qpos[:2], data.qvel[:2] = observation[:2], observation[2:]
        mujoco.mj_forward(model, data)
        count += data.nefc
    return count


@pytest.mark.parametrize("n_threads", [1, 2])
@pytest.mark.parametrize("source", CONSTRAINTS)
def test_every_kind_of_constraint_is_stepped_as_the_single_env_steps_it(tmp_path, source, n_threads):
    """The solver's warm start is part of each batch row: contacts, friction loss, equalities, limits alike."""
    xml = cartpole_variant(tmp_path, *CONSTRAINTS[source])
    actions = bang_bang_actions(260, 3, seed=7)
    venv = RolloutVecEnv(ENV_ID, 3, n_threads=n_threads, env_kwargs=dict(xml_file=xml, reset_noise_scale=0.2))
    batched = batched_trajectories(venv, actions, seed=2)
    assert_same_trajectories(batched, single_env_trajectories(actions, 2, xml_file=xml, reset_noise_scale=0.2))
    # The test means something only if the constraint was active, beyond the end stops of the plain cart-pole.
    plain = RolloutVecEnv(ENV_ID, 1).model
    states = np.array([entry[0][:4] for entry in batched[0]])
    assert active_constraints(venv.model, states) > active_constraints(plain, states) + 50


BOX_XML = """
<mujoco model="falling_box">
  <option timestep="0.005"/>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 0.1"/>
    <body name="box" pos="0 0 0.3">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <joint name="pitch" type="hinge" axis="0 1 0" frictionloss="0.02"/>
      <geom type="box" size="0.1 0.1 0.1" mass="1"/>
    </body>
  </worldbody>
  <actuator><motor joint="x" gear="20" ctrllimited="true" ctrlrange="-1 1"/></actuator>
</mujoco>
"""


class FallingBoxEnv(MujocoEnv):
    """
    A box dropped onto a plane and pushed along it (contacts, friction loss), its task written once for arrays as
    the project's envs write theirs; its single step is gymnasium's ``do_simulation`` (``mj_rnePostConstraint``
    after the physics), and its task reads ``xpos`` and ``cfrc_ext``, which the batch must give as that leaves them.
    With ``record_substeps`` it also reads the heights at every physics step (the batch then steps by rollouts);
    ``push`` is the motor's force (N) at action 1.
    """

    metadata = {"render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"], "render_fps": 50}  # noqa: RUF012
    step_fields = ("qpos", "qvel", "xpos", "cfrc_ext")

    def __init__(self, xml_file: str, record_substeps: bool = False, push: float = 20.0, **kwargs):
        observation_space = gym.spaces.Box(-np.inf, np.inf, (12,), np.float64)
        super().__init__(xml_file, 4, observation_space=observation_space, **kwargs)
        self.model.actuator_gear[0, 0] = push
        self.substep_fields = ("qpos",) if record_substeps else ()

    def step(self, action):
        actions = np.asarray(action)[None]
        before = data_fields(self.data, self.step_fields)
        controls = self.batch_controls(actions)
        instabilities = instability_count(self.data)
        qpos = np.empty((1, self.frame_skip, self.model.nq))
        if self.substep_fields:
            self.data.ctrl[:] = controls[0]
            for frame in range(self.frame_skip):
                mujoco.mj_step(self.model, self.data)
                qpos[0, frame] = self.data.qpos
            mujoco.mj_rnePostConstraint(self.model, self.data)
        else:
            self.do_simulation(controls[0], self.frame_skip)
        unstable = np.array([instability_count(self.data) > instabilities])
        after = data_fields(self.data, self.step_fields)
        substeps = {"qpos": qpos} if self.substep_fields else {}
        step = PhysicsStep(actions, controls, before, after, substeps, unstable, [self.np_random])
        result = self.batch_task_step(step, np.zeros((1, 0)))
        info = {key: values[0].item() for key, values in result.infos.items()}
        return self._get_obs(), result.rewards[0].item(), bool(result.terminated[0]), False, info

    def reset_model(self):
        noise = self.np_random.uniform(-0.1, 0.1, size=self.model.nq + self.model.nv)
        self.set_state(self.init_qpos + noise[: self.model.nq], self.init_qvel + noise[self.model.nq :])
        return self._get_obs()

    def _get_obs(self):
        return self.batch_observations(data_fields(self.data, self.step_fields), np.zeros((1, 0)))[0]

    def initial_task_state(self):
        return np.zeros(0)

    def batch_controls(self, actions):
        return np.asarray(actions, dtype=np.float64).reshape(len(actions), self.model.nu)

    def batch_observations(self, physics, task_state):
        return np.concatenate([physics["qpos"], physics["qvel"], physics["cfrc_ext"][:, 1]], axis=1)

    def batch_task_step(self, step, task_state):
        velocity = (step.after["xpos"][:, 1, 0] - step.before["xpos"][:, 1, 0]) / self.dt
        contact_cost = 1e-3 * np.sum(np.square(step.after["cfrc_ext"][:, 1]), axis=1)
        infos = {"x_velocity": velocity, "contact_cost": contact_cost, "physics_unstable": step.unstable}
        if self.substep_fields:
            infos["lowest"] = step.substeps["qpos"][:, :, 1].min(axis=1)
        ends = np.zeros(len(velocity), dtype=bool)
        return TaskStep(velocity - contact_cost, ends, ends, infos, task_state)


@pytest.fixture
def box_env_id(tmp_path, monkeypatch):
    env_id = "sb3_wp/FallingBox-v0"
    (tmp_path / "box.xml").write_text(BOX_XML)
    spec = gym.envs.registration.EnvSpec(
        env_id, entry_point=FallingBoxEnv, max_episode_steps=60, kwargs=dict(xml_file=str(tmp_path / "box.xml"))
    )
    monkeypatch.setitem(gym.registry, env_id, spec)
    return env_id


@pytest.mark.parametrize("record_substeps", [False, True])
@pytest.mark.parametrize("n_threads", [1, 2])
def test_a_box_in_contact_with_its_post_constraint_forces_follows_the_single_env(
    box_env_id, n_threads, record_substeps
):
    actions = np.random.default_rng(0).uniform(-1, 1, size=(130, 3, 1)).astype(np.float32)
    env_kwargs = dict(record_substeps=record_substeps)
    venv = RolloutVecEnv(box_env_id, 3, n_threads=n_threads, env_kwargs=env_kwargs)
    assert venv.batch.persistent, "cfrc_ext needs each simulation's MjData"
    batched = batched_trajectories(venv, actions, seed=4)
    assert_same_trajectories(batched, single_env_trajectories(actions, 4, box_env_id, **env_kwargs))
    # The box landed (contact forces on it) and episodes ended on the time limit.
    assert np.abs([entry[0][6:] for entry in batched[0]]).max() > 1.0
    assert sum(entry[3] is True for entry in batched[0]) == 2


def test_a_blow_up_within_a_rollout_is_stepped_on_to_the_end_of_the_control_step(box_env_id):
    """
    MuJoCo resets a simulation that blows up and steps on; a rollout stops it there, so the rest of its control
    step is stepped again (the box then falls from its reset height for the remaining physics steps).
    """
    actions = np.zeros((12, 2, 1), dtype=np.float32)
    actions[4, 1] = 1.0
    env_kwargs = dict(record_substeps=True, push=1e13)
    batched = batched_trajectories(RolloutVecEnv(box_env_id, 2, env_kwargs=env_kwargs), actions, seed=0)
    assert_same_trajectories(batched, single_env_trajectories(actions, 0, box_env_id, **env_kwargs))
    assert [entry[4]["physics_unstable"] for entry in batched[1][1:]] == [False] * 4 + [True] + [False] * 7


@pytest.mark.parametrize("n_threads", [1, 2])
def test_plate_sub_envs_follow_the_single_env_through_friction_loss_and_the_trial_end(n_threads):
    assert RolloutVecEnv(PLATE_ID, 1, env_kwargs=PLATE_KWARGS).model.dof_frictionloss.max() > 0
    actions = np.random.default_rng(1).uniform(-1.2, 1.2, size=(450, 3, 1)).astype(np.float32)
    venv = RolloutVecEnv(PLATE_ID, 3, n_threads=n_threads, env_kwargs=PLATE_KWARGS)
    batched = batched_trajectories(venv, actions, seed=8)
    assert_same_trajectories(batched, single_env_trajectories(actions, 8, PLATE_ID, **PLATE_KWARGS))
    ends = [entry for entry in batched[0] if entry[2] is True]
    assert len(ends) == 2 and all(entry[1] > 0 and "measurement_factor" in entry[4] for entry in ends)
    assert sum("efficiency" in entry[4] for entry in batched[0] if entry[4] is not None) == 2


def test_what_a_step_returned_outlives_the_resets_that_follow_it():
    venv = RolloutVecEnv(PLATE_ID, 2, env_kwargs=PLATE_KWARGS)
    venv.reset()
    *_, infos, _ = venv.step_arrays(np.ones((2, 1), np.float32))
    spin_rates = infos["spin_rate"].copy()
    venv.env_method("reset", seed=3, indices=[0])
    np.testing.assert_array_equal(infos["spin_rate"], spin_rates)
    assert venv.physics["qvel"][0, 1] != spin_rates[0], "the reset gave sub-env 0 another spin"


@pytest.mark.parametrize("env_id", [ENV_ID, PLATE_ID, "box"])
def test_sb3_api_matches_dummy_vec_env_with_auto_reset(env_id, request):
    if env_id == "box":
        env_id = request.getfixturevalue("box_env_id")
    env_kwargs = {ENV_ID: dict(reset_noise_scale=0.1), PLATE_ID: PLATE_KWARGS}.get(env_id, {})
    ours = make_rollout_vec_env(env_id, N_ENVS, seed=3, n_threads=2, env_kwargs=env_kwargs)
    theirs = make_vec_env(env_id, n_envs=N_ENVS, seed=3, env_kwargs=env_kwargs)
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
                assert episode["l"] == ref_episode["l"]
                assert episode["r"] == pytest.approx(ref_episode["r"], abs=1e-4)
                assert "terminal_observation" in info
    assert n_dones >= N_ENVS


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
    arguments = (np.array([0.5]), np.array([np.pi + 0.1]), np.array([0.3]), np.array([0]), np.array([[0.4, 0.5]]))
    ((reward, *_),) = venv.env_method("task_terms", *arguments, indices=[1])
    assert reward == CartPoleSwingUpEnv(angle_cost_weight=5.0).task_terms(*arguments)[0]
    ((keyword_reward, *_),) = venv.env_method(
        "task_terms", *arguments[:3], upright_steps=arguments[3], cart_substeps=arguments[4], indices=2
    )
    assert keyword_reward == CartPoleSwingUpEnv().task_terms(*arguments)[0] != reward
    assert venv.env_is_wrapped(gym.wrappers.TimeLimit, indices=[0, 2]) == [True, True]
    # A reset's seed may be given by position too, as _reset_sub_env takes it (a noisy start tells seeds apart).
    noisy = RolloutVecEnv(ENV_ID, 2, env_kwargs=dict(reset_noise_scale=0.2))
    ((by_position, _),) = noisy.env_method("reset", 9, indices=[0])
    np.testing.assert_array_equal(by_position, gym.make(ENV_ID, reset_noise_scale=0.2).reset(seed=9)[0])


def test_the_constructor_keeps_what_it_is_given():
    venv = RolloutVecEnv(ENV_ID, 1, n_threads=3, max_episode_steps=1, env_kwargs=dict(render_mode="rgb_array"))
    assert (venv.env_id, venv.num_envs, venv.n_threads, venv.render_mode) == (ENV_ID, 1, 3, "rgb_array")
    venv.reset()
    *_, truncated, _, _ = venv.step_arrays(np.zeros((1, 1), np.float32))
    assert truncated.tolist() == [True], "one-step episodes"
    # 0 and 1 both mean the calling thread (mujoco.batch.Batch's nthread=0 would mean every core).
    assert [RolloutVecEnv(ENV_ID, 2, n_threads=n).batch.nthread for n in (0, 1, 2)] == [1, 1, 2]
    assert not RolloutVecEnv(ENV_ID, 2).batch.persistent, "no field needs each simulation's MjData"


def test_the_default_threads_follow_the_physics_work_of_a_batch_step(monkeypatch):
    monkeypatch.setattr(os, "cpu_count", lambda: 6)
    cartpole = RolloutVecEnv(ENV_ID, 1).model  # RK4, 2 degrees of freedom
    cheetah = gym.make("HalfCheetah-v5").unwrapped.model  # Euler, 9 degrees of freedom
    assert (physics_work(cartpole, 17, 2), physics_work(cheetah, 16, 5)) == (17 * 2 * 4 * 2, 16 * 5 * 9)
    assert default_threads(cartpole, 17, 2) == 1 and RolloutVecEnv(ENV_ID, 17).n_threads == 1
    assert default_threads(cheetah, 16, 5) == 6
    assert default_threads(cartpole, POOL_WORK // 16 - 1, 2) == 1
    assert default_threads(cartpole, POOL_WORK // 16, 2) == 6
    monkeypatch.setattr(os, "cpu_count", lambda: None)
    assert default_threads(cheetah, 16, 5) == 1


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
        (dict(env_id="Pendulum-v1"), "env_id must name a MuJoCo env, got 'Pendulum-v1' (PendulumEnv)"),
        (
            dict(env_id="InvertedPendulum-v5"),
            (
                "env_id must name a MuJoCo env whose task implements sb3_wp.envs.mujoco_batch.BatchTask or is "
                "registered with register_batch_task, got 'InvertedPendulum-v5' (InvertedPendulumEnv)"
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
    log = pd.read_csv(monitor_dir / "batch.monitor.csv", skiprows=1)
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


def test_without_a_renderer_images_are_none_and_synced_data_shows_the_batch_state():
    venv = RolloutVecEnv(ENV_ID, 2, n_threads=2)
    venv.reset()
    for _ in range(5):
        venv.step_arrays(np.full((2, 1), 0.5, np.float32))
    assert venv.get_images() == [None, None]
    env = venv._synced(1).unwrapped
    np.testing.assert_array_equal(env.data.qpos, venv.batch.qpos[1])
    np.testing.assert_array_equal(env.data.qvel, venv.batch.qvel[1])
    assert env.data.qpos[0] > 0, "the cart was pushed away from the start"
    # mj_forward ran: the cart's body sits where the batch state puts it.
    assert env.data.body("cart").xpos[0] == venv.batch.qpos[1, 0]
    vector = RolloutVectorEnv(ENV_ID, 2)
    vector.reset(seed=0)
    assert vector.render() == (None, None)
    venv.close()
    venv.close()  # closing twice is harmless


class UnknownFieldTask:
    """A task naming fields no batch gives: an arena array (its size changes from step to step) and a typo."""

    frame_skip = 2
    step_fields = ("qpos", "efc_force")
    substep_fields = ("qpos", "cfrc_ext", "qvell")

    def initial_task_state(self):
        return np.zeros(0)

    def batch_controls(self, actions):
        return actions

    def batch_observations(self, physics, task_state):
        return physics["qpos"]

    def batch_task_step(self, step, task_state):
        raise AssertionError("never stepped")


def test_a_registered_task_is_built_from_the_model_and_its_fields_are_checked(monkeypatch):
    built = []

    def factory(model, **env_kwargs):
        built.append((model.nq, env_kwargs))
        return UnknownFieldTask()

    monkeypatch.setitem(BATCH_TASKS, "InvertedPendulum-v5", factory)
    with pytest.raises(ValueError) as error:
        RolloutVecEnv("InvertedPendulum-v5", 2, env_kwargs=dict(reset_noise_scale=0.1))
    assert built == [(2, dict(reset_noise_scale=0.1))]
    assert str(error.value) == (
        "UnknownFieldTask.step_fields names 'efc_force'; accepted are the MjData fields of fixed size "
        "(mujoco.batch.DATA_FIELDS)"
    )
    monkeypatch.setattr(UnknownFieldTask, "step_fields", ("qpos",))
    with pytest.raises(ValueError) as error:
        RolloutVecEnv("InvertedPendulum-v5", 2)
    assert str(error.value) == (
        "UnknownFieldTask.substep_fields names 'cfrc_ext', 'qvell'; accepted are the MjData fields of fixed size "
        "(mujoco.batch.DATA_FIELDS) but cacc, cfrc_int and cfrc_ext"
    )


def test_infos_at_episode_ends_are_those_of_every_step_where_an_episode_ended_and_empty_elsewhere():
    actions = bang_bang_actions(130, N_ENVS, seed=4)
    sparse, full = (RolloutVecEnv(ENV_ID, N_ENVS, max_episode_steps=40 + 7 * index) for index in range(2))
    # Different time limits per env would change the episodes: give both the same one.
    full.max_episode_steps = sparse.max_episode_steps
    for venv in (sparse, full):
        venv.seed(3)
        venv.reset()
    n_ended = 0
    with sparse.infos_at_episode_ends():
        for action in actions:
            sparse_step, full_step = sparse.step(action), full.step(action)
            for ours, theirs in zip(sparse_step[:3], full_step[:3], strict=True):
                np.testing.assert_array_equal(ours, theirs)
            dones, sparse_infos, full_infos = full_step[2], sparse_step[3], full_step[3]
            for index, done in enumerate(dones):
                if not done:
                    assert sparse_infos[index] == {}
                    continue
                n_ended += 1
                ours, theirs = dict(sparse_infos[index]), dict(full_infos[index])
                np.testing.assert_array_equal(ours.pop("terminal_observation"), theirs.pop("terminal_observation"))
                assert ours == theirs
    assert n_ended >= N_ENVS
    # Outside the context, every sub-env's info again.
    assert all(info for info in sparse.step(actions[0])[3])


def test_infos_at_episode_ends_is_left_on_an_error():
    venv = RolloutVecEnv(ENV_ID, 2)
    venv.reset()
    with pytest.raises(RuntimeError), venv.infos_at_episode_ends():
        raise RuntimeError("stop")
    assert all(info for info in venv.step(np.zeros((2, 1), dtype=np.float32))[3])


def test_candidate_evaluation_on_the_batch_env_sees_the_episode_ends_of_dummy_vec_env():
    policy_kwargs = {"low": [-2, 0, -4, -10], "high": [2, 2 * np.pi, 4, 10], "n_points": [2, 5, 2, 5]}
    steps = {}
    evaluations = {}
    for name, env in (
        ("batch", make_rollout_vec_env(ENV_ID, 4, seed=0)),
        ("dummy", make_vec_env(ENV_ID, n_envs=4, seed=0)),
    ):
        model = WeightPerturbation("BarycentricPolicy", env, policy_kwargs=policy_kwargs, seed=0)
        candidates = th.randn(6, model.policy.n_params, generator=th.Generator().manual_seed(1))
        seen = []

        def record(n_env_steps, step_locals, seen=seen):
            seen.append((step_locals["dones"].copy(), [dict(info) for info in step_locals["infos"]]))
            return True

        evaluations[name] = VecEnvEvaluator(env, model.policy).evaluate(candidates, 1, record, seed=5)
        steps[name] = seen
    np.testing.assert_array_equal(evaluations["batch"].episode_returns, evaluations["dummy"].episode_returns)
    assert len(steps["batch"]) == len(steps["dummy"])
    n_ends = 0
    for (dones, batch_infos), (dummy_dones, dummy_infos) in zip(steps["batch"], steps["dummy"], strict=True):
        np.testing.assert_array_equal(dones, dummy_dones)
        for index, done in enumerate(dones):
            if not done:
                assert batch_infos[index] == {}
                continue
            n_ends += 1
            ours, theirs = batch_infos[index], dummy_infos[index]
            np.testing.assert_array_equal(ours.pop("terminal_observation"), theirs.pop("terminal_observation"))
            # VecMonitor sums the float32 rewards, Monitor the float64 ones and rounds to 6 decimals.
            ours_episode, theirs_episode = ours.pop("episode"), theirs.pop("episode")
            assert ours_episode["l"] == theirs_episode["l"]
            assert ours_episode["r"] == pytest.approx(theirs_episode["r"], rel=1e-6)
            assert ours == theirs
    assert n_ends >= 6


def test_the_compiled_warning_checks_equal_naive_loops():
    rng = np.random.default_rng(0)
    before = rng.integers(0, 3, size=(40, mujoco.mjtWarning.mjNWARNING, 2), dtype=np.int32)
    after = before.copy()
    for simulation, kind, entry in zip(*(rng.integers(0, bound, 12) for bound in after.shape), strict=True):
        after[simulation, kind, entry] += 1
    changed = [index for index in range(len(before)) if (before[index] != after[index]).any()]
    np.testing.assert_array_equal(_changed_rows(before, after), changed)
    assert 0 < len(changed) < len(before) and len(_changed_rows(before, before)) == 0
    counts = [sum(int(after[index, kind, 1]) for kind in INSTABILITY_WARNINGS) for index in range(len(after))]
    np.testing.assert_array_equal(_instability_counts(after, INSTABILITY_WARNINGS), counts)
