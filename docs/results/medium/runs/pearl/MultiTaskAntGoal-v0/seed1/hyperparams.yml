MultiTaskAntGoal-v0:
  callback:
  - sb3_dtsinfer.MetaEvalCallback:
      eval_env: MultiTaskAntGoal-v0
      eval_freq: 9000
      exploration_episodes: 2
      log_path: /work/main/docs/results/medium/runs/pearl/MultiTaskAntGoal-v0/seed1
      n_episodes: 3
      n_tasks: 10
      verbose: 0
  - sb3_dtsinfer.reproduce.checkpoints.LatestCheckpointCallback:
      save_freq: 10000
      save_path: /work/main/docs/results/medium/runs/pearl/MultiTaskAntGoal-v0/seed1/checkpoints
  context_batch_size: 256
  initial_episodes: 1
  kl_weight: 1.0
  n_timesteps: 45000
  policy: MlpPolicy
  policy_kwargs: dict(net_arch=[300, 300, 300])
  task_batch_size: 10
