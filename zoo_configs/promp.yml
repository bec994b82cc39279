# ProMP (Rothfuss et al. 2019) as a baseline: python -m sb3_dtsinfer.train --algo promp --env ENV_ID
# Defaults (sb3_dtsinfer.ProMP) are the reference's MuJoCo runs (ppo_run_all.py): 64-64 tanh Gaussian policy, one
# LVC inner step with lr 0.1 on 20 trajectories per task, 40 tasks per iteration, 5 outer Adam steps with lr 1e-3 on
# the clipped objective (clip 0.3), a fixed inner KL penalty 5e-4, the linear feature baseline, GAE lambda 1.
# One iteration is 40 tasks x 20 trajectories x 2 (before and after the inner step) x 200 steps = 320k env steps;
# the budget is the reference's 1001 iterations (3.2e8 steps here; 1.6e8 with its 100-step HalfCheetah episodes):
# these methods need about 1e8 steps in their papers, two orders of magnitude more than DTSInfer's 1e6.
# 20 envs: one wave of a task's 20 trajectories at once.
# MetaEvalCallback: an adaptation "episode" of ProMP is a batch of 20 trajectories, an inner step after each, so
# meta_eval/return_ep1 is the return before any step and return_ep3 after two.

MultiTaskPointNav-v0: &defaults
  n_timesteps: !!float 3.2e8
  policy: 'MlpPolicy'
  n_envs: 20
  callback:
    - sb3_dtsinfer.MetaEvalCallback:
        eval_env: MultiTaskPointNav-v0
        eval_freq: 400000  # calls (steps per env): 8e6 env steps over the 20 envs, every 25 iterations
        n_episodes: 3
        n_tasks: 20

MultiTaskCheetahVel-v0:
  <<: *defaults
  callback:
    - sb3_dtsinfer.MetaEvalCallback:
        eval_env: MultiTaskCheetahVel-v0
        eval_freq: 400000
        n_episodes: 3
        n_tasks: 10

MultiTaskCheetahFwdBack-v0:
  <<: *defaults
  callback:
    - sb3_dtsinfer.MetaEvalCallback:
        eval_env: MultiTaskCheetahFwdBack-v0
        eval_freq: 400000
        n_episodes: 3
        n_tasks: 2

MultiTaskAntGoal-v0:
  <<: *defaults
  callback:
    - sb3_dtsinfer.MetaEvalCallback:
        eval_env: MultiTaskAntGoal-v0
        eval_freq: 400000
        n_episodes: 3
        n_tasks: 10
