"""MAML-TRPO: the meta-gradient through the inner step, the trust region, the inner step's effect."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import torch as th

from sb3_dtsinfer import MAML


def test_meta_gradient_through_the_inner_step_matches_finite_differences(
    tiny_gradient_meta: Callable[..., Any],
    meta_batch_of: Callable[[Any], Any],
    float64_meta_batch: Callable[[Any, Any], Any],
    check_directional_derivative: Callable[..., None],
) -> None:
    model = tiny_gradient_meta(MAML)
    batch = float64_meta_batch(model, meta_batch_of(model))
    for seed in range(3):
        check_directional_derivative(model, lambda: model.surrogate_and_kl(batch, create_graph=True)[0], seed)


def test_the_meta_gradient_differs_from_the_first_order_one(
    tiny_gradient_meta: Callable[..., Any], meta_batch_of: Callable[[Any], Any]
) -> None:
    """The second-order term through the inner step is there: treating the adapted parameters as theta plus a
    constant (first-order MAML) gives another gradient."""
    model = tiny_gradient_meta(MAML)
    batch = meta_batch_of(model)
    parameters = list(model.policy.parameters())
    full = th.autograd.grad(model.surrogate_and_kl(batch, create_graph=True)[0], parameters)
    meta = model.policy.meta_parameters()
    losses = []
    for task_index, post_update in enumerate(batch[-1]):
        adapted = model.inner_step(meta, batch[0][task_index], create_graph=False)
        first_order = {name: meta[name] + (value - meta[name]).detach() for name, value in adapted.items()}
        ratio = th.exp(model.log_likelihoods(first_order, post_update) - post_update.log_probs)
        losses.append(-(ratio * post_update.advantages).mean())
    first = th.autograd.grad(th.stack(losses).mean(), parameters)
    difference = sum(float((a - b).norm()) for a, b in zip(full, first, strict=True))
    assert difference > 1e-3 * sum(float(a.norm()) for a in full)


def test_the_trpo_step_keeps_the_kl_under_the_bound(
    tiny_gradient_meta: Callable[..., Any], meta_batch_of: Callable[[Any], Any]
) -> None:
    for max_kl in (1e-3, 1e-2):
        model = tiny_gradient_meta(MAML, max_kl=max_kl, rollouts_per_task=4)
        batch = meta_batch_of(model)
        before = [p.detach().clone() for p in model.policy.parameters()]
        loss_before = float(model.surrogate_and_kl(batch, create_graph=False)[0].detach())
        model.train(batch)
        loss_after, kl = (float(v.detach()) for v in model.surrogate_and_kl(batch, create_graph=False))
        moved = any(not th.equal(a, b) for a, b in zip(before, model.policy.parameters(), strict=True))
        assert moved and 0 < kl <= max_kl and loss_after < loss_before
        assert model.logger.name_to_value["train/kl"] == pytest.approx(kl, rel=1e-4)


def zero_mean_policy(model: Any) -> None:
    """Make the policy's mean 0 everywhere (a random walk of std 1 in the unit box)."""
    with th.no_grad():
        model.policy.mean_net[-1].weight.zero_()
        model.policy.mean_net[-1].bias.zero_()


@pytest.mark.parametrize("seed", [0, 1])
def test_inner_steps_improve_a_fixed_policy(tiny_gradient_meta: Callable[..., Any], seed: int) -> None:
    """From a zero-mean policy, one policy-gradient step on 20 trajectories turns the mean action toward the goal
    (in expectation it must: the advantage-weighted noise points there), and two steps raise the return. (One step
    alone can lower it: a mean that heads for the goal everywhere overshoots a goal 12 steps away in a 200-step
    episode; the second step makes it state-dependent.)"""
    goal = np.array([0.8, 0.8])
    model = tiny_gradient_meta(MAML, n_envs=4, adaptation_rollouts=20, seed=seed)
    zero_mean_policy(model)
    model.set_random_seed(seed)
    model.adapt(model.env, n_episodes=1, task={"goal": tuple(goal)})
    states = np.array([[0.0, 0.0], [0.3, 0.3], [-0.3, 0.2]], dtype=np.float32)
    actions = model.predict(states, deterministic=True)[0]
    toward_goal = goal - states
    cosines = (actions * toward_goal).sum(1) / np.linalg.norm(actions, axis=1) / np.linalg.norm(toward_goal, axis=1)
    assert (cosines > 0.8).all()
    model.set_random_seed(seed)
    returns = model.adapt(model.env, n_episodes=3, task={"goal": tuple(goal)})
    assert returns[2] > returns[0] + 20


def test_adapted_parameters_act_until_reset(tiny_gradient_meta: Callable[..., Any]) -> None:
    model = tiny_gradient_meta(MAML)
    obs = np.zeros((1, 2), dtype=np.float32) + 0.3
    before = model.predict(obs, deterministic=True)[0]
    model.adapt(model.env, n_episodes=1, task={"goal": (0.9, -0.9)})
    adapted = model.predict(obs, deterministic=True)[0]
    assert not np.allclose(adapted, before)
    assert np.all(np.abs(adapted) <= 0.1)  # scaled to PointNav's bounds
    model.reset_task()
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], before)


def test_predict_takes_float64_observations(tiny_gradient_meta: Callable[..., Any]) -> None:
    model = tiny_gradient_meta(MAML)
    obs = np.zeros((1, 2), dtype=np.float32) + 0.3
    expected = model.predict(obs, deterministic=True)[0]
    np.testing.assert_allclose(model.predict(obs.astype(np.float64), deterministic=True)[0], expected, rtol=1e-6)


@pytest.mark.parametrize(
    ("name", "value"),
    [("max_kl", 0.0), ("cg_iterations", 0), ("cg_damping", -1.0), ("line_search_steps", 0), ("line_search_ratio", 1.0)],
)
def test_bad_trust_region_arguments_are_refused(name: str, value: float) -> None:
    with pytest.raises(ValueError, match=name):
        MAML("MultiTaskPointNav-v0", **{name: value})
