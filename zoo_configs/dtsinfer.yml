# DTSInfer hyperparameters for the RL Zoo: python -m sb3_dtsinfer.train --algo dtsinfer --env ENV_ID
# Budgets follow the paper (1M steps on the MuJoCo families). Values not given here are DTSInfer's defaults
# (docs/pointnav_investigation.md section 7): learning_starts 10000, context_update "episode" (test_context_update
# "step": re-inferred after every step at meta-test, section 11), kl_weight 0.1,
# episodes_per_task 2, meta_tau 0.5, task_batch_size 8, context_batch_size 32, z_c size 5, z_s size 8.
# Every entry runs sb3_dtsinfer.MetaEvalCallback (meta_eval/return_ep1..3 in the logs).
# The ablations of Table II are flags on these entries (the Zoo keys entries by env id, so they are not entries):
#   w/o z_c:   -params use_task_inference:False
#   w/o prior: -params use_meta_prior:False
#   w/o z_s:   -params use_state_inference:False
# The plain TD3 baseline is SB3's TD3: --algo td3 (zoo_configs/td3.yml).

MultiTaskPointNav-v0:
  n_timesteps: !!float 5e4  # the reproduction's "small" budget; 30k already shows adaptation
  policy: 'MlpPolicy'
  # a 2-D task: small nets; rank-one Encoder1 factors (not the paper's diagonal ones), trained with episode updates
  # and re-inferred after every step at meta-test (the default test_context_update): at 100k steps adaptation
  # episodes 2 / 3 reach -21.9 / -15.3 (3 seeds; oracle -5.4), diagonal factors re-inferred between episodes
  # -164 / -118 (docs/pointnav_investigation.md, sections 8 and 11)
  policy_kwargs: "dict(net_arch=[128, 128], task_factor='rank_one')"
  callback:
    - sb3_dtsinfer.MetaEvalCallback:
        eval_env: MultiTaskPointNav-v0
        eval_freq: 10000
        n_episodes: 3
        n_tasks: 20

MultiTaskCheetahVel-v0: &mujoco
  n_timesteps: !!float 1e6  # the paper's budget (Tables I and II: returns after 1M steps)
  policy: 'MlpPolicy'
  policy_kwargs: "dict(net_arch=[400, 300])"  # TD3's nets (Fujimoto et al.), as the paper's decision networks
  context_batch_size: 100  # PEARL's context batch per task
  context_capacity: 400  # one visit: 2 episodes of 200 steps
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
        n_tasks: 2  # the family has only its two directions

MultiTaskAntGoal-v0:
  <<: *mujoco
  kl_weight: 1.0  # PEARL's KL weight on ant-goal (0.1 elsewhere)
  callback:
    - sb3_dtsinfer.MetaEvalCallback:
        eval_env: MultiTaskAntGoal-v0
        eval_freq: 50000
        n_episodes: 3
        n_tasks: 10
