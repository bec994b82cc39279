MultiTaskAntGoal-v0:
  callback:
  - sb3_dtsinfer.MetaEvalCallback:
      eval_env: MultiTaskAntGoal-v0
      eval_freq: 60000
      log_path: /work/main/docs/results/medium/runs/dtsinfer/MultiTaskAntGoal-v0/seed1
      n_episodes: 3
      n_tasks: 10
      verbose: 0
  - sb3_dtsinfer.reproduce.checkpoints.LatestCheckpointCallback:
      save_freq: 50000
      save_path: /work/main/docs/results/medium/runs/dtsinfer/MultiTaskAntGoal-v0/seed1/checkpoints
  context_batch_size: 100
  context_capacity: 400
  kl_weight: 1.0
  n_timesteps: 300000
  policy: MlpPolicy
  policy_kwargs: dict(net_arch=[400, 300])
