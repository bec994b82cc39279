MultiTaskPointNav-v0:
  batch_size: 256
  callback:
  - sb3_dtsinfer.MetaEvalCallback:
      eval_env: MultiTaskPointNav-v0
      eval_freq: 20000
      log_path: /work/main/docs/results/medium/runs/td3/MultiTaskPointNav-v0/seed2
      n_episodes: 3
      n_tasks: 20
      verbose: 0
  env_wrapper: sb3_dtsinfer.envs.RandomTrainTask
  learning_starts: 10000
  n_timesteps: 100000
  noise_std: 0.1
  noise_type: normal
  policy: MlpPolicy
  policy_kwargs: dict(net_arch=[128, 128])
