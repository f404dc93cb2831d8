# rl-baselines3-zoo hyper-parameters: PointNav, gt localization, the paper's PPO settings.
#   python -m rl_zoo3.train --algo ppo_lstm --env sb3_egonav/PointNav-v0 \
#       --gym-packages sb3_egonav --conf-file zoo_configs/ppo_lstm_gt.yml
# Note: --env-kwargs on the command line replaces env_kwargs below (keep localization there).
# Several envs per worker process (BatchedVecEnv, shared-memory observations): the same arguments after
#   python -m sb3_egonav.envs.batched --workers 2 ...   (instead of python -m rl_zoo3.train ...)
sb3_egonav/PointNav-v0: &defaults
  policy: sb3_egonav.policies.EgoNavLstmPolicy
  n_envs: 2
  n_timesteps: !!float 1e6
  n_steps: 128
  batch_size: 128
  n_epochs: 4
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: lin_2.5e-4
  clip_range: lin_0.2
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5
  env_kwargs:
    localization: gt
sb3_egonav/PointNavNoisy-v0:
  <<: *defaults
