# ARS baselines (sb3_contrib.ARS) in rl_zoo3's format, `sb3-wp train --algo ars --env ENV`: sb3_wp's envs and the v5 locomotion suite.
# Each entry is rl_zoo3's own (2.9.2 hyperparams/ars.yml) for the most similar task it has, with
# n_timesteps set to the WP entry's budget so that `sb3-wp compare` trains both for the same number of
# env steps. Other envs fall back to rl_zoo3's file.

# rl_zoo3's `default` entry (linear policy, 2 directions, both kept).
sb3_wp/QuadraticBowl-v0:
  n_timesteps: 4000
  policy: LinearPolicy
  env_kwargs:
    n_params: 10
  n_delta: 2
  n_top: 2
  delta_std: 0.02

# rl_zoo3's Pendulum-v1 entry (marked tuned there): a pendulum swing-up. An Optuna search found nothing
# better: `sb3-wp train --algo ars --env sb3_wp/CartPoleSwingUp-v0 -optimize --n-trials 8 -n 200000
# --n-evaluations 4 --eval-episodes 1 --seed 0 --no-optim-plots` ended at costs 20.1-39.4, this entry at
# 13.9 after the same steps (docs/RESULTS.md, "WP vs PPO and ARS").
sb3_wp/CartPoleSwingUp-v0: &cartpole_swingup
  n_envs: 1
  n_timesteps: !!float 1e6
  policy: MlpPolicy
  normalize: "dict(norm_obs=True, norm_reward=False)"
  learning_rate: !!float 0.018
  n_delta: 4
  n_top: 1
  delta_std: 0.1
  policy_kwargs: "dict(net_arch=[16])"
  zero_policy: false

# The same task with the end stops ending the episode: v0's entry, unchanged.
sb3_wp/CartPoleSwingUp-v1: *cartpole_swingup

# rl_zoo3's Swimmer-v4 entry ("params closest to the original paper"): propulsion through a viscous fluid.
# An Optuna search found nothing better: `sb3-wp train --algo ars --env sb3_wp/FlappingPlate-v0 -optimize
# --n-trials 8 -n 60000 --n-evaluations 2 --eval-env-kwargs noise_std:0.0 --seed 0` scored 0 rad/J in
# every trial, as it did with the evaluation noise left on (docs/RESULTS.md, "WP vs PPO and ARS").
sb3_wp/FlappingPlate-v0:
  n_envs: 1
  n_timesteps: 60000
  policy: LinearPolicy
  learning_rate: !!float 0.02
  delta_std: !!float 0.01
  n_delta: 1
  n_top: 1
  alive_bonus_offset: 0

# The locomotion suite of Mania, Guy & Recht (2018): rl_zoo3's (2.9.2 hyperparams/ars.yml) Swimmer-v4,
# Hopper-v4, HalfCheetah-v4, Walker2d-v4 and Ant-v4 entries, unchanged, on gymnasium's v5 of the same tasks
# (v5 fixed bugs of v4 and changed no dynamics that these entries depend on). Their budgets are rl_zoo3's.
Swimmer-v5:
  n_envs: 1
  policy: LinearPolicy
  n_timesteps: !!float 2e6
  learning_rate: !!float 0.02
  delta_std: !!float 0.01
  n_delta: 1
  n_top: 1
  alive_bonus_offset: 0

Hopper-v5:
  n_envs: 1
  policy: LinearPolicy
  n_timesteps: !!float 7e6
  learning_rate: !!float 0.01
  delta_std: !!float 0.025
  n_delta: 8
  n_top: 4
  alive_bonus_offset: -1
  normalize: "dict(norm_obs=True, norm_reward=False)"

HalfCheetah-v5:
  n_envs: 1
  policy: LinearPolicy
  n_timesteps: !!float 1.25e7
  learning_rate: !!float 0.02
  delta_std: !!float 0.03
  n_delta: 32
  n_top: 4
  alive_bonus_offset: 0
  normalize: "dict(norm_obs=True, norm_reward=False)"

Walker2d-v5:
  n_envs: 1
  policy: LinearPolicy
  n_timesteps: !!float 7.5e7
  learning_rate: !!float 0.03
  delta_std: !!float 0.025
  n_delta: 40
  n_top: 30
  alive_bonus_offset: -1
  normalize: "dict(norm_obs=True, norm_reward=False)"

# Ant-v5 observes the contact forces by default (105 numbers; Ant-v4's default, which rl_zoo3's entry was made
# on, observes 27): the entry is kept as it is, on v5's default observation, which WP's runs see too.
Ant-v5:
  n_envs: 1
  policy: LinearPolicy
  n_timesteps: !!float 7.5e7
  learning_rate: !!float 0.015
  delta_std: !!float 0.025
  n_delta: 60
  n_top: 20
  alive_bonus_offset: -1
  normalize: "dict(norm_obs=True, norm_reward=False)"
