MultiTaskCheetahVel-v0:
  callback:
  - sb3_dtsinfer.MetaEvalCallback:
      eval_env: MultiTaskCheetahVel-v0
      eval_freq: 6000
      log_path: /work/main/docs/results/medium/runs/maml/MultiTaskCheetahVel-v0/seed1
      n_episodes: 3
      n_tasks: 10
      verbose: 0
  - sb3_dtsinfer.reproduce.checkpoints.LatestCheckpointCallback:
      save_freq: 5000
      save_path: /work/main/docs/results/medium/runs/maml/MultiTaskCheetahVel-v0/seed1/checkpoints
  meta_batch_size: 5
  n_envs: 10
  n_timesteps: 300000
  policy: MlpPolicy
  rollouts_per_task: 10
