# Weight perturbation (sb3_wp.WeightPerturbation) in rl_zoo3's hyperparameter format, read by
# `sb3-wp train --algo wp --env ENV`. Keys are WeightPerturbation's arguments plus rl_zoo3's own
# (n_timesteps, n_envs, normalize, env_kwargs, callback, ...). Like policy_kwargs, noise_kwargs may be a
# Python string: it is evaluated, so use only config files you trust. Every entry gives the noise scale
# as `sigma` only, so that `-params noise:"'shell'"` (radius = the Gaussian's E|z|) and
# `noise:"'reshaped'"` (same trace) compare the distributions at the same sampling size.

# An env without an entry of its own trains rl_zoo3's `default` entry: WeightPerturbation's defaults for
# every argument not given here, a linear policy on one env, 1e6 env steps (`-n` for another budget).
default:
  policy: LinearPolicy
  n_timesteps: !!float 1e6

# The paper's quadratic bowl (§4.1), N = 10, from w0 = 1: the configuration of the core bowl result in
# docs/RESULTS.md ("Quadratic bowl (core)") and of tests/core/test_algorithm.py's 90 % cost-reduction test.
sb3_wp/QuadraticBowl-v0:
  n_envs: 4
  n_timesteps: 4000
  policy: LinearPolicy
  # initial_weight=1.0: the paper's w0 = 1 (J = 10); the default zero start is the bowl's minimum.
  policy_kwargs: "dict(initial_weight=1.0)"
  env_kwargs:
    n_params: 10
  learning_rate: 10.0
  noise: gaussian
  noise_kwargs: "dict(sigma=0.1)"
  n_perturbations: 8
  baseline: value
  antithetic: false
  fitness_shaping: none
  normalize_observations: false

# The cart-pole swing-up (docs/RESULTS.md, "Cart-pole swing-up"; the studies' SWINGUP_CONFIG): the
# barycentric policy on a 2 x 8 x 2 x 9 grid (288 parameters), sigma = 0.3, rate = 0.05 / sigma^2 (the
# update has no 1/sigma^2): the issue's calibration values, balanced in 10 of 10 seeds within 1e6 steps.
# vec_env: batch steps the 17 sub-envs with one mujoco.batch.Batch call per step (sb3_wp.envs.RolloutVecEnv;
# n_threads: C threads, default: the calling thread for this small batch); `-params vec_env:"'dummy'"` gives DummyVecEnv, same weights.
sb3_wp/CartPoleSwingUp-v0: &cartpole_swingup
  n_envs: 17
  n_timesteps: !!float 1e6
  vec_env: batch
  n_threads: null
  policy: BarycentricPolicy
  learning_rate: 0.5555555555555556  # 0.05 / 0.3**2 in double precision
  noise: gaussian
  noise_kwargs: "dict(sigma=0.3)"
  n_perturbations: 16
  baseline: value
  antithetic: false
  fitness_shaping: none
  normalize_observations: false
  policy_kwargs: "dict(low=[-2.0, 0.0, -4.0, -10.0], high=[2.0, 2 * np.pi, 4.0, 10.0], n_points=[2, 8, 2, 9], periodic=[False, True, False, False])"

# The same task with the end stops ending the episode: v0's entry (docs/RESULTS.md, "Cart-pole swing-up
# without the end stops (v1)"), the configuration `make demo` trains on v1.
sb3_wp/CartPoleSwingUp-v1: *cartpole_swingup

# The flapping plate (docs/RESULTS.md, "Flapping plate"; the studies' PLATE_CONFIG): the paper's 5-parameter
# spline from the smoothed square wave, 20 updates of 4 perturbations + the value rollout (600 steps
# each), rate = 0.005 / sigma^2.
sb3_wp/FlappingPlate-v0:
  n_envs: 1
  n_timesteps: 60000
  policy: SplinePolicy
  learning_rate: 1.9999999999999996  # 0.005 / 0.05**2 in double precision
  noise: gaussian
  noise_kwargs: "dict(sigma=0.05)"
  n_perturbations: 4
  baseline: value
  antithetic: false
  fitness_shaping: none
  normalize_observations: false
  policy_kwargs: "dict(initial_parameters=[0.9, 0.9, 0.9, 0.9, 0.9])"

# Sanity check on a gymnasium task. Tuned: `sb3-wp train --algo wp --env Pendulum-v1 -optimize
# --n-trials 30 -n 50000 --n-evaluations 2 --seed 0` (TPE, 2-core container, 5 min 34 s; network and
# normalisation as rl_zoo3's ARS entry for Pendulum-v1). Best trial 4: mean evaluation return -1248
# after 5e4 steps; a zero action scores -1189 ± 333 (50 episodes, seeds 0-49): WP does not learn this
# swing-up on that budget.
Pendulum-v1:
  n_envs: 4
  n_timesteps: !!float 5e4
  policy: MlpPolicy
  policy_kwargs: "dict(net_arch=[16])"
  normalize: "dict(norm_obs=True, norm_reward=False)"
  learning_rate: 0.047
  noise: reshaped
  noise_kwargs: "dict(sigma=0.012)"
  n_perturbations: 4
  baseline: value
  antithetic: false
  fitness_shaping: none
  normalize_observations: false

# Sanity check on a gymnasium MuJoCo task, linear policy. Tuned: `sb3-wp train --algo wp --env
# InvertedPendulum-v5 -optimize --n-trials 30 -n 30000 --n-evaluations 2 --seed 0` (TPE, 2-core
# container, 2 min 17 s): best trial 27, mean evaluation return 425 (of 1000) after 3e4 steps.
InvertedPendulum-v5:
  n_envs: 4
  n_timesteps: !!float 5e4
  policy: LinearPolicy
  learning_rate: 0.0074
  noise: gaussian
  noise_kwargs: "dict(sigma=0.52)"
  n_perturbations: 8
  baseline: moving_average
  antithetic: false
  fitness_shaping: none
  normalize_observations: false

# The gymnasium MuJoCo locomotion suite, linear policy, the same observation normalisation as
# rl_zoo3's ARS entries (none on Swimmer), done the way random search needs it. Swimmer's, Hopper's and
# Walker2d's update knobs were found by the first protocol: `sb3-wp train --algo wp --env ENV -optimize
# --n-trials 16 -n 300000 --n-evaluations 3 --eval-episodes 3 --n-startup-trials 8 --seed 0 --num-threads 1
# --no-optim-plots --storage sqlite:///runs/tune/locomotion.db --study-name wp-ENV -f runs/tune/locomotion`
# (TPE with median pruning, one seed per trial, no enqueued point). HalfCheetah's by today's `-optimize`:
# the env's ARS entry enqueued as trial 0, two seeds per trial, the trial budget read from ARS's kept curve
# (its command is given with the entry). The sampler leaves policy, n_envs and normalize_observations to the entry.
# vec_env: batch steps the sub-envs as one MuJoCo batch (sb3_wp.envs.make_batch_vec_env), each sub-env bitwise
# gymnasium's env, so that the runs above train the same weights as on DummyVecEnv; `-params vec_env:"'dummy'"` gives DummyVecEnv.
# Swimmer-v5: best of 16 trials (trial 13), mean evaluation return 199 after 3e5 steps; 13.6 min on the
# 2-core machine, shared.
Swimmer-v5:
  n_envs: 8
  vec_env: batch
  n_timesteps: !!float 1e6
  policy: LinearPolicy
  normalize_observations: false
  learning_rate: 1.947
  noise: reshaped
  noise_kwargs: "dict(sigma=0.091)"
  n_perturbations: 16
  antithetic: true
  n_top: 8
  fitness_shaping: centered_ranks
  baseline: none

# Hopper-v5: best of 16 trials (trial 7), mean evaluation return 1012 after 3e5 steps; 58.6 min on the
# 2-core machine, shared.
Hopper-v5:
  n_envs: 8
  vec_env: batch
  n_timesteps: !!float 1e6
  policy: LinearPolicy
  normalize_observations: true
  learning_rate: 0.941
  noise: reshaped
  noise_kwargs: "dict(sigma=0.161)"
  n_perturbations: 32
  antithetic: false
  fitness_shaping: centered_ranks
  baseline: none

# HalfCheetah-v5: best of 16 trials, trial 0, ARS's point enqueued (rl_zoo3's ARS entry in WP's terms): a mean
# evaluation return of 1681 over seeds 0 and 1 (1529, 1833) after 6e5 env steps each, the trial budget from ARS's
# kept curve; no sampled trial came near it (the next best -0.13). 46 min on the 2-core machine, shared, with
# `sb3-wp train --env HalfCheetah-v5 -optimize --n-trials 16 --n-trial-seeds 2 --seed 0 --no-optim-plots
# --storage docs/figures/standard/HalfCheetah-v5/tuning.log --study-name wp-HalfCheetah-v5 -f runs/tuning`
# (the study's journal is kept in that file: the same --storage and --study-name add trials to it).
HalfCheetah-v5:
  n_envs: 8
  vec_env: batch
  n_timesteps: !!float 1e6
  policy: LinearPolicy
  normalize_observations: true
  learning_rate: 1.2472191289246473
  noise: gaussian
  noise_kwargs: "dict(sigma=0.03)"
  n_perturbations: 32
  antithetic: true
  n_top: 4
  fitness_shaping: std
  baseline: none

# Walker2d-v5: best of 16 trials (trial 12), mean evaluation return 799 after 3e5 steps; 21.3 min on the
# 2-core machine, shared.
Walker2d-v5:
  n_envs: 8
  vec_env: batch
  n_timesteps: !!float 1e6
  policy: LinearPolicy
  normalize_observations: true
  learning_rate: 2.083
  noise: shell
  noise_kwargs: "dict(sigma=0.00554)"
  n_perturbations: 4
  antithetic: true
  n_top: 2
  fitness_shaping: centered_ranks
  baseline: none
