"""evaluate_adaptation: shapes, tasks honoured, state left alone; task read-out from latents."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_dtsinfer import DTSInfer
from sb3_dtsinfer.common.adaptation import evaluate_adaptation, task_readout_r2
from sb3_dtsinfer.envs import GaussianObservationNoise

POINT = "MultiTaskPointNav-v0"


def test_evaluate_adaptation_shapes_tasks_and_state(tiny_kwargs) -> None:
    model = DTSInfer(POINT, **tiny_kwargs())
    model.learn(300)
    model.policy.set_task_latent(th.ones(1, 3))
    tasks = gym.make(POINT).unwrapped.test_tasks[:3]
    result = evaluate_adaptation(model, gym.make(POINT), n_episodes=2, tasks=tasks, n_repeats=2)
    assert result.returns.shape == (3, 2) and result.all_returns.shape == (2, 3, 2)
    assert result.latents.shape == (2, 3, 3)
    assert result.tasks == tasks
    th.testing.assert_close(model.policy.task_latent, th.ones(1, 3)), "the model's own z_c is restored"
    # a point that never moves earns -|goal|^2 per step: returns must depend on the task they were run on
    assert len(set(np.round(result.returns[:, 0], 3))) == 3


def test_evaluate_adaptation_on_a_vec_env_and_noisy_env(tiny_kwargs) -> None:
    model = DTSInfer(POINT, **tiny_kwargs())
    model.learn(250)
    tasks = gym.make(POINT).unwrapped.test_tasks[:3]
    vec_result = evaluate_adaptation(model, make_vec_env(POINT, n_envs=2, seed=0), n_episodes=1, tasks=tasks)
    plain_result = evaluate_adaptation(model, gym.make(POINT), n_episodes=1, tasks=tasks, sample_latent=False)
    assert vec_result.returns.shape == plain_result.returns.shape == (3, 1)
    noisy = evaluate_adaptation(model, GaussianObservationNoise(gym.make(POINT), std=0.5), n_episodes=1, tasks=tasks)
    assert noisy.returns.shape == (3, 1) and np.isfinite(noisy.returns).all()


def test_task_readout_r2_separates_informative_from_random_latents() -> None:
    rng = np.random.default_rng(0)
    goals = rng.uniform(-1, 1, size=(30, 2))
    linear = goals @ rng.normal(size=(2, 5)) + 0.01 * rng.normal(size=(30, 5))
    curved = np.hstack([np.tanh(3 * goals), np.square(goals).sum(axis=1, keepdims=True)])
    assert task_readout_r2(linear, goals) > 0.8
    assert task_readout_r2(curved, goals) > 0.8
    assert task_readout_r2(rng.normal(size=(30, 5)), goals) < 0.3
    with pytest.raises(ValueError, match="n_neighbors"):
        task_readout_r2(linear[:3], goals[:3], n_neighbors=3)
