# shire's PPO presets, in RL Baselines3 Zoo format (hyperparams/ppo.yml): what
# `shire train --env ENV` starts from and exactly what the benchmark grid (`shire bench`) runs.
# Read as any --hyperparams file is (shire_dsl/ppo/zoo.py); keys that are shire config keys
# (ent_decay_steps) are taken as they are. Why each differs from the Zoo: docs/configuration.md.
#
# n_timesteps is the grid's budget: twice the paper's vanilla steps to solve, at least 50k
# (LunarLander: 500k). With --stop-on-solve a run ends earlier, at the solved state.

# The Zoo's tuned entry; budget 50k (the Zoo's 1e5 anneals the rates over twice as long).
CartPole-v1:
  n_envs: 8
  n_timesteps: !!float 5e4
  policy: 'MlpPolicy'
  n_steps: 32
  batch_size: 256
  gae_lambda: 0.8
  gamma: 0.98
  n_epochs: 20
  ent_coef: 0.0
  learning_rate: lin_0.001
  clip_range: lin_0.2
  # CartPole's 500-step episodes cannot fill a 100-episode trigger window before 50k steps:
  # the solve check starts on the last 10; 100 evaluation episodes still decide "solved".
  solve_window: 10

# The Zoo's entry; budget 1.02M.
MountainCar-v0:
  normalize: true
  n_envs: 16
  n_timesteps: !!float 1.02e6
  policy: 'MlpPolicy'
  n_steps: 16
  gae_lambda: 0.98
  gamma: 0.99
  n_epochs: 4
  ent_coef: 0.0

# Not the Zoo's 16 x 1024 steps and 4 epochs (15 updates in 240k steps; solves near 1M):
# shorter rollouts, more epochs and a higher rate solve by 500k (median 234k on 3 seeds).
LunarLander-v3:
  n_envs: 8
  n_timesteps: !!float 5e5
  policy: 'MlpPolicy'
  n_steps: 128
  batch_size: 128
  gae_lambda: 0.98
  gamma: 0.999
  n_epochs: 10
  ent_coef: 0.01
  learning_rate: !!float 5e-4

# The Zoo's Swimmer-v4 entry (normalised, gamma 0.9999); budget 6.74M.
Swimmer-v5:
  normalize: true
  n_envs: 4
  n_timesteps: !!float 6.74e6
  policy: 'MlpPolicy'
  n_steps: 1024
  batch_size: 256
  gae_lambda: 0.98
  gamma: 0.9999
  n_epochs: 10
  ent_coef: 0.0
  learning_rate: !!float 6e-4

# No Zoo entry. Raw advantages on std-scaled rewards keep the rare -10 pickup/dropoff alive,
# and the entropy bonus falls to 0 over 800k steps so that the policy can settle.
Taxi-v4:
  normalize: "{'norm_obs': False, 'norm_reward': True}"
  normalize_advantage: false
  n_envs: 8
  n_timesteps: !!float 2.38e6
  policy: 'MlpPolicy'
  n_steps: 128
  batch_size: 256
  gae_lambda: 0.95
  gamma: 0.99
  n_epochs: 4
  ent_coef: 0.05
  ent_decay_steps: 800000
  learning_rate: !!float 3e-4
