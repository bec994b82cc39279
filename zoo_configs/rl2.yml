# RL^2 (Duan et al., 2016) as a baseline: sb3_contrib's RecurrentPPO (the Zoo's ppo_lstm) on
# sb3_dtsinfer.envs.RL2Wrapper: observation + previous action, reward and done flag; a trial of 3 episodes on one
# random training task is one episode of the wrapper, so the LSTM state carries over between its episodes.
#   python -m sb3_dtsinfer.train --algo ppo_lstm --env ENV_ID
# Budgets and evaluation as dtsinfer.yml (MetaEvalCallback on RL2-wrapped eval envs: the hidden state adapts).

MultiTaskPointNav-v0:
  n_timesteps: !!float 5e4
  policy: 'MlpLstmPolicy'
  env_wrapper: sb3_dtsinfer.envs.RL2Wrapper
  n_envs: 4
  n_steps: 600  # one trial (3 x 200 steps) per env per rollout
  batch_size: 600
  n_epochs: 10
  learning_rate: !!float 3e-4
  gamma: 0.99
  gae_lambda: 0.95
  ent_coef: 0.0
  # PointNav's reward -|p - g|^2 grows without bound as the point runs away: without scaling, the value function
  # explained none of the returns and the policy ran away (README, RL^2). Only the reward: the evaluation envs are
  # not normalized.
  normalize: "{'norm_obs': False, 'norm_reward': True}"
  policy_kwargs: "dict(net_arch=[128, 128], lstm_hidden_size=128, ortho_init=False)"
  callback:
    - sb3_dtsinfer.MetaEvalCallback:
        eval_env: MultiTaskPointNav-v0
        env_wrapper: sb3_dtsinfer.envs.RL2Wrapper
        eval_freq: 2500  # calls (steps per env): 10000 env steps over the 4 envs
        n_episodes: 3
        n_tasks: 20

MultiTaskCheetahVel-v0: &mujoco
  n_timesteps: !!float 1e6
  policy: 'MlpLstmPolicy'
  env_wrapper: sb3_dtsinfer.envs.RL2Wrapper
  n_envs: 8
  n_steps: 600
  batch_size: 1200
  n_epochs: 10
  learning_rate: !!float 3e-4
  gamma: 0.99
  gae_lambda: 0.95
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[256, 256], lstm_hidden_size=256, ortho_init=False)"
  callback:
    - sb3_dtsinfer.MetaEvalCallback:
        eval_env: MultiTaskCheetahVel-v0
        env_wrapper: sb3_dtsinfer.envs.RL2Wrapper
        eval_freq: 6250
        n_episodes: 3
        n_tasks: 10

MultiTaskCheetahFwdBack-v0:
  <<: *mujoco
  callback:
    - sb3_dtsinfer.MetaEvalCallback:
        eval_env: MultiTaskCheetahFwdBack-v0
        env_wrapper: sb3_dtsinfer.envs.RL2Wrapper
        eval_freq: 6250
        n_episodes: 3
        n_tasks: 2

MultiTaskAntGoal-v0:
  <<: *mujoco
  callback:
    - sb3_dtsinfer.MetaEvalCallback:
        eval_env: MultiTaskAntGoal-v0
        env_wrapper: sb3_dtsinfer.envs.RL2Wrapper
        eval_freq: 6250
        n_episodes: 3
        n_tasks: 10
