MultiTaskPointNav-v0:
  callback:
  - sb3_dtsinfer.MetaEvalCallback:
      eval_env: MultiTaskPointNav-v0
      eval_freq: 2000
      log_path: /work/main/docs/results/medium/runs/maml/MultiTaskPointNav-v0/seed2
      n_episodes: 3
      n_tasks: 20
      verbose: 0
  - sb3_dtsinfer.reproduce.checkpoints.LatestCheckpointCallback:
      save_freq: 5000
      save_path: /work/main/docs/results/medium/runs/maml/MultiTaskPointNav-v0/seed2/checkpoints
  meta_batch_size: 5
  n_envs: 10
  n_timesteps: 100000
  policy: MlpPolicy
  rollouts_per_task: 10
