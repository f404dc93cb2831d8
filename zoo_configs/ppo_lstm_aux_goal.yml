# rl-baselines3-zoo hyper-parameters: the paper's aux-loss-goal baseline (no localization; the
# LSTM state also regresses the true goal from the privileged observation key, which the
# policy's features never read).
#   python -m rl_zoo3.train --algo ppo_lstm --env sb3_egonav/PointNav-v0 \
#       --gym-packages sb3_egonav --conf-file zoo_configs/ppo_lstm_aux_goal.yml
# Note: --env-kwargs on the command line replaces env_kwargs below (keep localization and
# privileged there).
sb3_egonav/PointNav-v0: &defaults
  policy: sb3_egonav.policies.EgoNavLstmPolicy
  policy_kwargs: "dict(aux_coef=0.5, aux_loss='smooth_l1')"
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
    localization: none
    privileged: goal
sb3_egonav/PointNavNoisy-v0:
  <<: *defaults
