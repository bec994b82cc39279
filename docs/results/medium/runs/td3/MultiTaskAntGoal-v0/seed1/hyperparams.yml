MultiTaskAntGoal-v0:
  batch_size: 256
  callback:
  - sb3_dtsinfer.MetaEvalCallback:
      eval_env: MultiTaskAntGoal-v0
      eval_freq: 60000
      log_path: /work/main/docs/results/medium/runs/td3/MultiTaskAntGoal-v0/seed1
      n_episodes: 3
      n_tasks: 10
      verbose: 0
  - sb3_dtsinfer.reproduce.checkpoints.LatestCheckpointCallback:
      save_freq: 50000
      save_path: /work/main/docs/results/medium/runs/td3/MultiTaskAntGoal-v0/seed1/checkpoints
  env_wrapper: sb3_dtsinfer.envs.RandomTrainTask
  learning_starts: 10000
  n_timesteps: 300000
  noise_std: 0.1
  noise_type: normal
  policy: MlpPolicy
  policy_kwargs: dict(net_arch=[400, 300])
