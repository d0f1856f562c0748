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

# PPO_SWINGUP_CONFIG of sb3_wp/experiments/swingup.py (docs/RESULTS.md, "Cart-pole swing-up"):
# rl_zoo3's Pendulum-v1 entry (its closest swing-up task, 200-step episodes too) and its budget, with
# gamma 0.98 instead of 0.9 to keep a horizon near 1 s at this env's 50 Hz; the pole angle is given to
# the network as (cos, sin).
sb3_wp/CartPoleSwingUp-v0:
  n_envs: 4
  n_timesteps: !!float 1e5
  policy: MlpPolicy
  env_wrapper: sb3_wp.experiments.swingup.angle_as_cos_sin
  n_steps: 1024
  gae_lambda: 0.95
  gamma: 0.98
  n_epochs: 10
  ent_coef: 0.0
  learning_rate: !!float 1e-3
  clip_range: 0.2
  use_sde: true
  sde_sample_freq: 4

# rl_zoo3's Swimmer-v4 entry (its MuJoCo defaults plus Swimmer's tuning): propulsion through a viscous
# fluid; gamma = 0.9999 also carries the plate's single end-of-episode reward back over its 600 steps.
sb3_wp/FlappingPlate-v0:
  normalize: true
  n_envs: 4
  n_timesteps: 60000
  policy: MlpPolicy
  gamma: 0.9999
  n_steps: 1024
  batch_size: 256
  learning_rate: !!float 6e-4
  gae_lambda: 0.98
