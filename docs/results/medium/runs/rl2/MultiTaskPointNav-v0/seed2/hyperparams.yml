MultiTaskPointNav-v0:
  batch_size: 600
  callback:
  - sb3_dtsinfer.MetaEvalCallback:
      env_wrapper: sb3_dtsinfer.envs.RL2Wrapper
      eval_env: MultiTaskPointNav-v0
      eval_freq: 5000
      log_path: /work/main/docs/results/medium/runs/rl2/MultiTaskPointNav-v0/seed2
      n_episodes: 3
      n_tasks: 20
      verbose: 0
  - sb3_dtsinfer.reproduce.checkpoints.LatestCheckpointCallback:
      save_freq: 12500
      save_path: /work/main/docs/results/medium/runs/rl2/MultiTaskPointNav-v0/seed2/checkpoints
  ent_coef: 0.0
  env_wrapper: sb3_dtsinfer.envs.RL2Wrapper
  gae_lambda: 0.95
  gamma: 0.99
  learning_rate: 0.0003
  n_envs: 4
  n_epochs: 10
  n_steps: 600
  n_timesteps: 100000
  normalize: '{''norm_obs'': False, ''norm_reward'': True}'
  policy: MlpLstmPolicy
  policy_kwargs: dict(net_arch=[128, 128], lstm_hidden_size=128, ortho_init=False)
