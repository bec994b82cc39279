"""ProMP: the low-variance curvature inner objective, the meta-gradient of its objective, the KL penalty."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import torch as th

from sb3_dtsinfer import MAML, ProMP
from sb3_dtsinfer.promp.promp import adapted_kl_penalty


def test_lvc_gradient_is_the_policy_gradient_with_another_curvature(
    tiny_gradient_meta: Callable[..., Any], meta_batch_of: Callable[[Any], Any]
) -> None:
    """At the sampling parameters the LVC objective's gradient is the log-likelihood objective's (MAML's), but its
    Hessian is not: it drops the high-variance term (Rothfuss et al. 2019, eq. 12)."""
    promp = tiny_gradient_meta(ProMP)
    maml = tiny_gradient_meta(MAML)
    maml.policy.load_state_dict(promp.policy.state_dict())
    rollouts = meta_batch_of(promp)[0][0]
    parameters = list(promp.policy.parameters())
    lvc = th.autograd.grad(promp.inner_loss(promp.policy.meta_parameters(), rollouts), parameters, create_graph=True)
    ll_parameters = list(maml.policy.parameters())
    ll = th.autograd.grad(maml.inner_loss(maml.policy.meta_parameters(), rollouts), ll_parameters, create_graph=True)
    for a, b in zip(lvc, ll, strict=True):
        th.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)
    vector = [th.ones_like(p) for p in parameters]
    lvc_hv = th.autograd.grad(sum((g * v).sum() for g, v in zip(lvc, vector, strict=True)), parameters)
    ll_hv = th.autograd.grad(sum((g * v).sum() for g, v in zip(ll, vector, strict=True)), ll_parameters)
    difference = sum(float((a - b).norm()) for a, b in zip(lvc_hv, ll_hv, strict=True))
    assert difference > 1e-3 * sum(float(a.norm()) for a in ll_hv)


def test_promp_objective_gradient_matches_finite_differences(
    tiny_gradient_meta: Callable[..., Any],
    meta_batch_of: Callable[[Any], Any],
    float64_meta_batch: Callable[[Any, Any], Any],
    check_directional_derivative: Callable[..., None],
) -> None:
    model = tiny_gradient_meta(ProMP, inner_kl_penalty=0.1)
    batch = float64_meta_batch(model, meta_batch_of(model))
    for seed in range(3):
        check_directional_derivative(model, lambda: model.objective(batch)[0], seed)


def test_outer_steps_lower_the_objective(
    tiny_gradient_meta: Callable[..., Any], meta_batch_of: Callable[[Any], Any]
) -> None:
    model = tiny_gradient_meta(ProMP)
    batch = meta_batch_of(model)
    model.train(batch)
    values = model.logger.name_to_value
    assert values["train/loss"] < values["train/loss_first_step"]
    assert values["train/inner_kl"] > 0


def test_the_adaptive_penalty_follows_the_reference_rule(
    tiny_gradient_meta: Callable[..., Any], meta_batch_of: Callable[[Any], Any]
) -> None:
    assert adapted_kl_penalty(1.0, 0.001, 0.01) == 0.5
    assert adapted_kl_penalty(1.0, 0.02, 0.01) == 2.0
    assert adapted_kl_penalty(1.0, 0.01, 0.01) == 1.0
    fixed = tiny_gradient_meta(ProMP, inner_kl_penalty=1e-3)
    fixed.train(meta_batch_of(fixed))
    np.testing.assert_array_equal(fixed.inner_kl_penalties, [1e-3])
    adaptive = tiny_gradient_meta(ProMP, inner_kl_penalty=1e-3, target_inner_kl=1e6)
    adaptive.train(meta_batch_of(adaptive))
    np.testing.assert_array_equal(adaptive.inner_kl_penalties, [5e-4])


@pytest.mark.parametrize(
    ("name", "value"),
    [("outer_steps", 0), ("clip_range", 1.0), ("inner_kl_penalty", -1.0), ("target_inner_kl", 0.0)],
)
def test_bad_promp_arguments_are_refused(name: str, value: float) -> None:
    with pytest.raises(ValueError, match=name):
        ProMP("MultiTaskPointNav-v0", **{name: value})
