# PPO baselines on sb3_wp's envs, in rl_zoo3's format: `sb3-wp train --algo ppo --env ENV`. Each entry
# is rl_zoo3's own (2.9.2 hyperparams/ppo.yml) for the most similar task it tunes, with n_timesteps set
# to the WP entry's budget so that `sb3-wp compare` trains both for the same number of env steps.
# Other envs fall back to rl_zoo3's file.

# A one-step bandit: SB3's PPO defaults, with short rollouts (every episode is one step).
sb3_wp/QuadraticBowl-v0:
  n_envs: 4
  n_timesteps: 4000
  policy: MlpPolicy
  env_kwargs:
    n_params: 10
  n_steps: 64
  batch_size: 64

# rl_zoo3's InvertedPendulumSwingupBulletEnv-v0 entry: the same cart-pole swing-up task in PyBullet.
sb3_wp/CartPoleSwingUp-v0:
  normalize: true
  n_envs: 8
  n_timesteps: !!float 1e6
  policy: MlpPolicy
  n_steps: 2048
  batch_size: 64
  gae_lambda: 0.95
  gamma: 0.99
  n_epochs: 10
  ent_coef: 0.0
  learning_rate: !!float 2.5e-4
  clip_range: 0.2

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
