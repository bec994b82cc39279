MultiTaskPointNav-v0:
  callback:
  - sb3_dtsinfer.MetaEvalCallback:
      eval_env: MultiTaskPointNav-v0
      eval_freq: 20000
      log_path: /work/main/docs/results/medium/runs/dtsinfer/MultiTaskPointNav-v0/seed2
      n_episodes: 3
      n_tasks: 20
      verbose: 0
  n_timesteps: 100000
  policy: MlpPolicy
  policy_kwargs: dict(net_arch=[128, 128], task_factor='rank_one')
