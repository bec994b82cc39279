"""Trajectory collection, the linear feature baseline and the advantages of the gradient-based baselines."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_dtsinfer import MAML
from sb3_dtsinfer.common.rollouts import (
    baseline_features,
    collect_task_rollouts,
    discounted_cumsum,
    linear_feature_baseline,
    path_advantages,
)

GOAL = {"goal": (0.5, -0.5)}


def test_discounted_cumsum_by_hand() -> None:
    np.testing.assert_allclose(discounted_cumsum(np.array([1.0, 2.0, 3.0]), 0.5), [1 + 1 + 0.75, 2 + 1.5, 3])


def test_linear_feature_baseline_fits_returns_in_its_span() -> None:
    rng = np.random.default_rng(0)
    paths = [rng.normal(size=(length, 3)) for length in (50, 80)]
    weights = rng.normal(size=baseline_features(paths[0]).shape[1])
    targets = [baseline_features(obs) @ weights for obs in paths]
    for fitted, target in zip(linear_feature_baseline(paths, targets), targets, strict=True):
        np.testing.assert_allclose(fitted, target, atol=1e-4)


def test_advantages_with_lambda_one_are_returns_minus_baseline() -> None:
    rng = np.random.default_rng(1)
    rewards = [rng.normal(size=40), rng.normal(size=30)]
    observations = [rng.normal(size=(40, 2)), rng.normal(size=(30, 2))]
    returns = [discounted_cumsum(r, 0.9) for r in rewards]
    baselines = linear_feature_baseline(observations, returns)
    expected = np.concatenate([ret - base for ret, base in zip(returns, baselines, strict=True)])
    np.testing.assert_allclose(path_advantages(rewards, observations, 0.9, 1.0, normalize=False), expected, atol=1e-8)
    normalized = path_advantages(rewards, observations, 0.9, 1.0, normalize=True)
    assert abs(normalized.mean()) < 1e-8 and normalized.std() == pytest.approx(1.0, abs=1e-6)


@pytest.fixture
def model_and_env() -> tuple[MAML, object]:
    env = make_vec_env("MultiTaskPointNav-v0", n_envs=2, seed=0)
    return MAML(env, policy_kwargs={"net_arch": [8]}, seed=0, device="cpu"), env


def test_collect_runs_whole_episodes_of_the_task(model_and_env: tuple[MAML, object]) -> None:
    model, env = model_and_env
    rollouts = collect_task_rollouts(env, model.policy, None, GOAL, 3, 0.99, 1.0)
    assert rollouts is not None
    assert rollouts.observations.shape == (3 * 200, 2) and rollouts.actions.shape == (600, 2)
    assert rollouts.advantages.shape == rollouts.log_probs.shape == (600,)
    assert rollouts.episode_returns.shape == (3,)
    assert env.get_attr("task") == [GOAL, GOAL]
    # log-likelihoods of the unclipped samples under the meta-parameters
    with th.no_grad():
        log_probs = model.policy.distribution(rollouts.observations).log_prob(rollouts.actions).sum(-1)
    th.testing.assert_close(log_probs, rollouts.log_probs)
    # every episode starts at the origin (PointNav's fixed start)
    starts = rollouts.observations.reshape(3, 200, 2)[:, 0]
    th.testing.assert_close(starts, th.zeros(3, 2))


def test_collect_returns_match_the_rewards(model_and_env: tuple[MAML, object]) -> None:
    model, env = model_and_env
    rollouts = collect_task_rollouts(env, model.policy, None, GOAL, 2, 0.99, 1.0)
    positions = rollouts.observations.reshape(2, 200, 2).numpy().astype(np.float64)
    last_moves = model.policy.env_actions(rollouts.actions.reshape(2, 200, 2)[:, -1].numpy())
    # PointNav: reward -|p' - g|^2 after each move p' = p + a (actions clipped to the unit box, scaled to +-0.1)
    next_positions = np.concatenate([positions[:, 1:], (positions[:, -1] + last_moves)[:, None]], axis=1)
    returns = -np.square(next_positions - np.array(GOAL["goal"])).sum(-1).sum(-1)
    np.testing.assert_allclose(rollouts.episode_returns, returns, rtol=1e-4)


def test_collect_stops_when_the_callback_says_so(model_and_env: tuple[MAML, object]) -> None:
    model, env = model_and_env
    calls = []

    def on_step(infos: list[dict], dones: np.ndarray) -> bool:
        calls.append(len(infos))
        return len(calls) < 5

    assert collect_task_rollouts(env, model.policy, None, GOAL, 2, 0.99, 1.0, on_step=on_step) is None
    assert calls == [2] * 5
