# PPO baselines on sb3_wp's envs, in rl_zoo3's format: `sb3-wp train --algo ppo --env ENV`. Each entry
# is rl_zoo3's own (2.9.2 hyperparams/ppo.yml) for the most similar task it tunes, with n_timesteps set
# to the WP entry's budget unless said otherwise (`sb3-wp compare` trains every algorithm for one
# --budget, by default the WP entry's). Other envs fall back to rl_zoo3's file.

# A one-step bandit: SB3's PPO defaults, with short rollouts (every episode is one step).
sb3_wp/QuadraticBowl-v0:
  n_envs: 4
  n_timesteps: 4000
  policy: MlpPolicy
  env_kwargs:
    n_params: 10
  n_steps: 64
  batch_size: 64

# The cart-pole swing-up (docs/RESULTS.md, "Cart-pole swing-up"; the studies' PPO_SWINGUP_CONFIG):
# rl_zoo3's Pendulum-v1 entry (its closest swing-up task, 200-step episodes too) and its budget, with
# gamma 0.98 instead of 0.9 to keep a horizon near 1 s at this env's 50 Hz; the pole angle is given to
# the network as (cos, sin). An Optuna search found nothing better: `sb3-wp train --algo ppo --env
# sb3_wp/CartPoleSwingUp-v0 -optimize --n-trials 6 -n 100000 --n-evaluations 2 --eval-episodes 1
# --num-threads 1 --seed 0 --no-optim-plots` ended at costs 13.8-39.2, this entry at 6.7 after the same
# steps (docs/RESULTS.md, "WP vs PPO and ARS").
sb3_wp/CartPoleSwingUp-v0: &cartpole_swingup
  n_envs: 4
  n_timesteps: !!float 1e5
  policy: MlpPolicy
  n_steps: 1024
  gae_lambda: 0.95
  gamma: 0.98
  n_epochs: 10
  ent_coef: 0.0
  learning_rate: !!float 1e-3
  clip_range: 0.2
  use_sde: true
  sde_sample_freq: 4
  env_wrapper: sb3_wp.envs.wrappers.angle_as_cos_sin

# The same task with the end stops ending the episode: v0's entry, unchanged.
sb3_wp/CartPoleSwingUp-v1: *cartpole_swingup

# rl_zoo3's Swimmer-v4 entry (its MuJoCo defaults plus Swimmer's tuning: normalize, n_envs 4) with the
# keys below replaced by the best of 6 Optuna trials, rl_zoo3's PPO sampler, values rounded to 3 digits:
# `sb3-wp train --algo ppo --env sb3_wp/FlappingPlate-v0 -optimize --n-trials 6 -n 60000 --n-evaluations 2
# --eval-episodes 2 --eval-env-kwargs noise_std:0.0 --num-threads 1 --seed 0 --no-optim-plots`. That trial
# scored 1.68 rad/J with the evaluation noise off; rl_zoo3's Swimmer values (gamma 0.9999, n_steps 1024,
# batch_size 256, learning_rate 6e-4, gae_lambda 0.98) and the other 5 trials scored 0 (docs/RESULTS.md,
# "WP vs PPO and ARS").
sb3_wp/FlappingPlate-v0:
  normalize: true
  n_envs: 4
  n_timesteps: 60000
  policy: MlpPolicy
  gamma: 0.999856
  n_steps: 256
  batch_size: 16
  learning_rate: !!float 2.01e-4
  gae_lambda: 0.988
  ent_coef: !!float 7.21e-7
  clip_range: 0.4
  n_epochs: 20
  max_grad_norm: 0.792
  policy_kwargs: "dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), activation_fn=nn.Tanh)"

# The locomotion tasks WP meets PPO on at equal wall-clock (docs/RESULTS.md, "Standard tasks"): rl_zoo3's
# HalfCheetah-v4 and Hopper-v4 entries, unchanged and with their own budget, on gymnasium's v5 of the same
# tasks (as ars.yml's locomotion entries are).
HalfCheetah-v5:
  normalize: true
  n_envs: 1
  policy: MlpPolicy
  n_timesteps: !!float 1e6
  batch_size: 64
  n_steps: 512
  gamma: 0.98
  learning_rate: !!float 2.0633e-05
  ent_coef: 0.000401762
  clip_range: 0.1
  n_epochs: 20
  gae_lambda: 0.92
  max_grad_norm: 0.8
  vf_coef: 0.58096
  policy_kwargs: "dict(log_std_init=-2, ortho_init=False, activation_fn=nn.ReLU, net_arch=dict(pi=[256, 256], vf=[256, 256]))"

Hopper-v5:
  normalize: true
  n_envs: 1
  policy: MlpPolicy
  n_timesteps: !!float 1e6
  batch_size: 32
  n_steps: 512
  gamma: 0.999
  learning_rate: !!float 9.80828e-05
  ent_coef: 0.00229519
  clip_range: 0.2
  n_epochs: 5
  gae_lambda: 0.99
  max_grad_norm: 0.7
  vf_coef: 0.835671
  policy_kwargs: "dict(log_std_init=-2, ortho_init=False, activation_fn=nn.ReLU, net_arch=dict(pi=[256, 256], vf=[256, 256]))"
