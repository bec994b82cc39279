"""Gray-uncertainty wrappers: statistics, seeding, argument errors, and that they leave task and reward alone."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gymnasium_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import sb3_dtsinfer  # noqa: F401
from sb3_dtsinfer.envs import (
    TRIAL_EPISODE_DONE,
    GaussianObservationNoise,
    ObservationDropout,
    RandomStrideObservationNoise,
    RandomTrainTask,
    RL2Wrapper,
)

N_STEPS = 2000


def _cheetah_rollout(env: gym.Env, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Observations (reset + N_STEPS) and rewards with a fixed action sequence and a reset every 200 steps."""
    rng = np.random.default_rng(1)
    observations, rewards = [env.reset(seed=seed)[0]], []
    for _ in range(N_STEPS):
        obs, reward, terminated, truncated, _ = env.step(rng.uniform(-1, 1, size=env.action_space.shape))
        rewards.append(reward)
        if terminated or truncated:
            obs, _ = env.reset()
        observations.append(obs)
    return np.array(observations), np.array(rewards)


@pytest.fixture(scope="module")
def clean_rollout() -> tuple[np.ndarray, np.ndarray]:
    return _cheetah_rollout(gym.make("MultiTaskCheetahVel-v0"))


def test_gaussian_noise_statistics(clean_rollout: tuple[np.ndarray, np.ndarray]) -> None:
    noisy_obs, noisy_rewards = _cheetah_rollout(GaussianObservationNoise(gym.make("MultiTaskCheetahVel-v0"), std=0.3))
    noise = noisy_obs - clean_rollout[0]
    assert abs(noise.std() - 0.3) < 0.01
    assert abs(noise.mean()) < 0.01
    assert (np.abs(noise) > 0).mean() > 0.99, "every step is noisy"
    np.testing.assert_array_equal(noisy_rewards, clean_rollout[1])


def test_random_stride_pattern(clean_rollout: tuple[np.ndarray, np.ndarray]) -> None:
    env = RandomStrideObservationNoise(gym.make("MultiTaskCheetahVel-v0"), std=0.5, stride_range=(3, 6), burst_length=2)
    noisy_obs, noisy_rewards = _cheetah_rollout(env)
    np.testing.assert_array_equal(noisy_rewards, clean_rollout[1])
    noisy = np.any(noisy_obs != clean_rollout[0], axis=1)
    strides_seen = set()
    for episode in noisy[:N_STEPS].reshape(-1, 200):  # each row: the reset observation + 199 steps
        clean_runs, noisy_runs = _run_lengths(episode)
        assert min(clean_runs[:-1]) >= 3 and max(clean_runs) <= 6
        assert all(length == 2 for length in noisy_runs[:-1])
        strides_seen.update(clean_runs[:-1])
    assert strides_seen == {3, 4, 5, 6}, "strides are drawn over the whole range"
    assert abs((noisy_obs - clean_rollout[0])[noisy].std() - 0.5) < 0.03


def _run_lengths(flags: np.ndarray) -> tuple[list[int], list[int]]:
    """Lengths of the consecutive runs of False (clean) and True (noisy) values, in order."""
    edges = np.flatnonzero(np.diff(flags.astype(int))) + 1
    runs = np.split(flags, edges)
    return [len(r) for r in runs if not r[0]], [len(r) for r in runs if r[0]]


def test_dropout_rate(clean_rollout: tuple[np.ndarray, np.ndarray]) -> None:
    env = ObservationDropout(gym.make("MultiTaskCheetahVel-v0"), p=0.2)
    dropped_obs, rewards = _cheetah_rollout(env)
    np.testing.assert_array_equal(rewards, clean_rollout[1])
    zeroed = (dropped_obs == 0) & (clean_rollout[0] != 0)
    assert abs(zeroed.mean() - 0.2) < 0.01
    kept = dropped_obs != 0
    np.testing.assert_array_equal(dropped_obs[kept], clean_rollout[0][kept])


@pytest.mark.parametrize(
    "make_wrapper",
    [
        lambda env: GaussianObservationNoise(env, std=0.1),
        lambda env: RandomStrideObservationNoise(env, std=0.1, stride_range=(0, 2)),
        lambda env: ObservationDropout(env, p=0.5),
    ],
)
def test_wrappers_are_seeded_and_leave_the_task_alone(make_wrapper) -> None:
    env = make_wrapper(gym.make("MultiTaskPointNav-v0", oracle=True))
    task = env.unwrapped.test_tasks[0]
    runs = []
    for _ in range(2):
        obs, info = env.reset(seed=7, options={"task": task})
        observations = [obs]
        for _ in range(20):
            obs, _, _, _, info = env.step(np.full(2, 0.05, dtype=np.float32))
            observations.append(obs)
        runs.append(np.array(observations))
        assert info["task"] == task and env.unwrapped.task == task
    np.testing.assert_array_equal(runs[0], runs[1])
    np.testing.assert_allclose(runs[0][:, 2:], np.tile(env.unwrapped.task_to_array(task), (21, 1)), rtol=1e-6)
    env.reset(seed=8)
    assert not np.array_equal(runs[0], np.array([env.step(np.full(2, 0.05, dtype=np.float32))[0] for _ in range(21)]))


def test_wrappers_do_not_change_the_env_randomness() -> None:
    clean = gym.make("MultiTaskCheetahVel-v0")
    wrapped = ObservationDropout(gym.make("MultiTaskCheetahVel-v0"), p=0.0)
    for seed in (0, 1):
        np.testing.assert_array_equal(clean.reset(seed=seed)[0], wrapped.reset(seed=seed)[0])
    np.testing.assert_array_equal(clean.reset()[0], wrapped.reset()[0])


@pytest.mark.parametrize(
    ("make_wrapper", "message"),
    [
        (lambda env: GaussianObservationNoise(env, std=-0.1), "std"),
        (lambda env: GaussianObservationNoise(env, std=float("nan")), "std"),
        (lambda env: RandomStrideObservationNoise(env, std=0.0), "std"),
        (lambda env: RandomStrideObservationNoise(env, std=0.1, stride_range=(5, 2)), "stride_range"),
        (lambda env: RandomStrideObservationNoise(env, std=0.1, stride_range=(-1, 2)), "stride_range"),
        (lambda env: RandomStrideObservationNoise(env, std=0.1, burst_length=0), "burst_length"),
        (lambda env: ObservationDropout(env, p=1.5), "p must"),
        (lambda env: ObservationDropout(env, p=-0.1), "p must"),
        (lambda env: ObservationDropout(gym.make("CliffWalking-v1"), p=0.1), "1-D Box"),
    ],
)
def test_invalid_arguments(make_wrapper, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        make_wrapper(gym.make("MultiTaskPointNav-v0"))


def _goal(env: gym.Env) -> tuple[float, float]:
    return env.unwrapped.task["goal"]


def test_random_train_task_draws_training_tasks_and_pins_on_request() -> None:
    env = RandomTrainTask(gym.make("MultiTaskPointNav-v0"))
    env.reset(seed=0)
    train_goals = {task["goal"] for task in env.unwrapped.train_tasks}
    goals = [_goal(env) for _ in range(30) if env.reset() is not None]
    assert set(goals) <= train_goals and len(set(goals)) > 10, "a fresh training task per episode"
    test_task = env.unwrapped.test_tasks[0]
    env.set_task(test_task)
    assert {_goal(env) for _ in range(5) if env.reset() is not None} == {test_task["goal"]}, "pinned"
    env.set_task(None)
    assert len({_goal(env) for _ in range(10) if env.reset() is not None}) > 1
    with pytest.raises(ValueError, match="keys"):
        env.set_task({"velocity": 1.0})
    with pytest.raises(ValueError, match="multi-task env"):
        RandomTrainTask(gym.make("Pendulum-v1"))


def test_rl2_wrapper_observation_and_trial_boundaries() -> None:
    env = RL2Wrapper(gym.make("MultiTaskPointNav-v0"), trial_episodes=3)
    assert env.observation_space.shape == (2 + 2 + 2,)
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs[2:], 0.0)
    goal = _goal(env)
    action = np.array([0.05, -0.05], dtype=np.float32)
    boundaries, rewards = [], []
    for step in range(1, 601):
        obs, reward, terminated, truncated, info = env.step(action)
        rewards.append(reward)
        assert _goal(env) == goal, "one task for the whole trial"
        np.testing.assert_allclose(obs[2:4], action)
        assert obs[4] == np.float32(reward)
        if info.get(TRIAL_EPISODE_DONE):
            boundaries.append(step)
            assert obs[5] == 1.0 and not (terminated or truncated)
            np.testing.assert_array_equal(obs[:2], 0.0, err_msg="the next episode starts at the origin")
        else:
            assert obs[5] == (1.0 if step == 600 else 0.0)
        if terminated or truncated:
            break
    assert boundaries == [200, 400] and step == 600, "a trial is 3 episodes of 200 steps"
    np.testing.assert_allclose(rewards[:200], rewards[200:400], err_msg="each episode restarts the same task")
    assert len({_goal(env) for _ in range(10) if env.reset() is not None}) > 1, "each trial draws a task"
    with pytest.raises(ValueError, match="trial_episodes"):
        RL2Wrapper(gym.make("MultiTaskPointNav-v0"), trial_episodes=0)


def test_rl2_wrapper_acts_in_the_unit_box_on_the_env_bounds() -> None:
    env = RL2Wrapper(gym.make("MultiTaskPointNav-v0"))
    assert (env.action_space.low == -1.0).all() and (env.action_space.high == 1.0).all()
    env.reset(seed=0)
    obs, *_ = env.step(np.array([1.0, -0.5], dtype=np.float32))
    np.testing.assert_allclose(obs[:2], [0.1, -0.05], rtol=1e-6, err_msg="PointNav's bounds are +-0.1 per step")
    np.testing.assert_allclose(obs[2:4], [1.0, -0.5], err_msg="the observed previous action is the policy's")
    rebuilt = gym.make(env.spec)
    rebuilt.reset(seed=0)
    np.testing.assert_allclose(rebuilt.step(np.array([1.0, -0.5], dtype=np.float32))[0], obs, rtol=1e-6)


@pytest.mark.parametrize(
    ("wrapper", "kwargs"),
    [
        (GaussianObservationNoise, {"std": 0.1}),
        (RandomStrideObservationNoise, {"std": 0.1, "stride_range": (2, 4), "burst_length": 2}),
        (ObservationDropout, {"p": 0.2}),
        (RandomTrainTask, {}),
        (RL2Wrapper, {"trial_episodes": 2}),
    ],
)
def test_wrappers_pass_the_env_checkers_and_rebuild_from_their_spec(wrapper: type, kwargs: dict) -> None:
    env = wrapper(gym.make("MultiTaskPointNav-v0"), **kwargs)
    gymnasium_check_env(env, skip_render_check=True)
    sb3_check_env(env, warn=True, skip_render_check=True)
    rebuilt = gym.make(env.spec)
    assert type(rebuilt) is wrapper and env.spec.additional_wrappers[-1].kwargs == kwargs
