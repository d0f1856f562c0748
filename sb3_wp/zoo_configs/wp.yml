InvertedPendulum-v5:
  n_envs: 4
  n_timesteps: !!float 5e4
  policy: LinearPolicy
  learning_rate: 0.001
  noise: gaussian
  noise_kwargs: "dict(sigma=0.1)"
  n_perturbations: 8

Pendulum-v1:
  n_envs: 4
  n_timesteps: !!float 5e4
  policy: MlpPolicy
  policy_kwargs: "dict(net_arch=[16])"
  normalize: "dict(norm_obs=True, norm_reward=False)"
  learning_rate: 0.0001
  noise: gaussian
  noise_kwargs: "dict(sigma=0.1)"
  n_perturbations: 8
