# PEARL (Rakelly et al., 2019) on SB3's SAC: python -m sb3_dtsinfer.train --algo pearl --env ENV_ID
# Defaults of sb3_dtsinfer.PEARL follow the PEARL reference (../shared/reference/meta-rl-facts.md): latent 5,
# encoder 3 x 200, KL weight 0.1, lr 3e-4, batch 256, meta-batch 16 tasks, context batch 100, reward scale 5,
# SAC's entropy coefficient fixed at 1 (PEARL's), and per task visit 2 prior-z episodes (400 steps, into both
# buffers) + 3 posterior-z episodes (600 steps, RL buffer only). Budgets and eval callbacks match dtsinfer.yml.

MultiTaskPointNav-v0:
  n_timesteps: !!float 5e4
  policy: 'MlpPolicy'
  # PointNav: the nets of the DTSInfer and TD3 entries, so the comparison differs in the algorithm only
  policy_kwargs: "dict(net_arch=[128, 128], task_encoder_arch=[128, 128])"
  callback:
    - sb3_dtsinfer.MetaEvalCallback:
        eval_env: MultiTaskPointNav-v0
        eval_freq: 10000
        n_episodes: 3
        n_tasks: 20

MultiTaskCheetahVel-v0: &mujoco
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  policy_kwargs: "dict(net_arch=[300, 300, 300])"  # PEARL's Q and policy nets
  callback:
    - sb3_dtsinfer.MetaEvalCallback:
        eval_env: MultiTaskCheetahVel-v0
        eval_freq: 50000
        n_episodes: 3
        n_tasks: 10

MultiTaskCheetahFwdBack-v0:
  <<: *mujoco
  callback:
    - sb3_dtsinfer.MetaEvalCallback:
        eval_env: MultiTaskCheetahFwdBack-v0
        eval_freq: 50000
        n_episodes: 3
        n_tasks: 2

MultiTaskAntGoal-v0:
  <<: *mujoco
  kl_weight: 1.0  # PEARL's KL weight on ant-goal
  callback:
    - sb3_dtsinfer.MetaEvalCallback:
        eval_env: MultiTaskAntGoal-v0
        eval_freq: 50000
        n_episodes: 3
        n_tasks: 10
