# RL Baselines3 Zoo hyperparameters (hyperparams/ppo.yml's tuned CartPole-v1 and
# MountainCar-v0 entries) with the policy swapped for IntuitionPolicy. The Zoo's own
# --gym-packages imports shire_dsl.sb3, which registers "IntuitionPolicy"; no wrapper script:
#   pip install rl_zoo3 'shire-dsl[sb3]'
#   python -m rl_zoo3.train --algo ppo --env CartPole-v1 --conf-file examples/sb3_zoo/ppo.yml \
#       --gym-packages shire_dsl.sb3
# (rl_zoo3.enjoy takes --gym-packages too.) shire's own PPO reads the same file:
#   shire train --hyperparams examples/sb3_zoo/ppo.yml --env CartPole-v1
CartPole-v1:
  n_envs: 8
  n_timesteps: !!float 1e5
  policy: 'IntuitionPolicy'
  policy_kwargs: "dict(intuition='intuitions/cartpole_angvel.intuit')"
  callback:
    - shire_dsl.sb3.IntuitionCallback
  n_steps: 32
  batch_size: 256
  gae_lambda: 0.8
  gamma: 0.98
  n_epochs: 20
  ent_coef: 0.0
  learning_rate: lin_0.001
  clip_range: lin_0.2

MountainCar-v0:
  normalize: true
  n_envs: 16
  n_timesteps: !!float 1e6
  policy: 'IntuitionPolicy'
  policy_kwargs: "dict(intuition='intuitions/mountaincar.intuit')"
  callback:
    - shire_dsl.sb3.IntuitionCallback
  n_steps: 16
  gae_lambda: 0.98
  gamma: 0.99
  n_epochs: 4
  ent_coef: 0.0
