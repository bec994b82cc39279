"""The trust-region step: conjugate gradient and a step that respects the KL bound."""

from __future__ import annotations

import pytest
import torch as th

from sb3_dtsinfer.common.trpo import conjugate_gradient, trpo_step


def test_conjugate_gradient_solves_a_positive_definite_system() -> None:
    generator = th.Generator().manual_seed(0)
    factor = th.randn(6, 6, generator=generator, dtype=th.float64)
    matrix = factor @ factor.T + 0.5 * th.eye(6, dtype=th.float64)
    b = th.randn(6, generator=generator, dtype=th.float64)
    th.testing.assert_close(conjugate_gradient(lambda v: matrix @ v, b, iterations=20), th.linalg.solve(matrix, b))


def gaussian_problem(max_kl: float) -> tuple[th.nn.Parameter, th.Tensor, object]:
    """Mean of a unit Gaussian pulled toward 3: loss (mu - 3)^2, KL of N(mu0, 1) to N(mu, 1) = |mu - mu0|^2 / 2."""
    mean = th.nn.Parameter(th.zeros(2, dtype=th.float64))
    start = mean.detach().clone()

    def loss_and_kl(create_graph: bool) -> tuple[th.Tensor, th.Tensor]:
        return ((mean - 3.0) ** 2).sum(), 0.5 * ((mean - start) ** 2).sum()

    return mean, start, loss_and_kl


@pytest.mark.parametrize("max_kl", [0.01, 0.1])
def test_trpo_step_reaches_but_keeps_under_the_kl_bound(max_kl: float) -> None:
    mean, start, loss_and_kl = gaussian_problem(max_kl)
    result = trpo_step(
        [mean], loss_and_kl, max_kl, damping=0.0, cg_iterations=10, line_search_steps=15, backtrack_ratio=0.8
    )
    kl = float(0.5 * ((mean.detach() - start) ** 2).sum())
    assert result.line_search_steps >= 0 and result.loss_after < result.loss_before
    assert kl <= max_kl and kl == pytest.approx(result.kl)
    assert kl > 0.5 * max_kl  # (the quadratic model is exact here: the full step is accepted at the bound)
    direction = (mean.detach() - start) / (mean.detach() - start).norm()
    th.testing.assert_close(direction, th.full((2,), 2**-0.5, dtype=th.float64))


def test_trpo_step_keeps_the_parameters_when_no_step_improves() -> None:
    mean = th.nn.Parameter(th.zeros(1, dtype=th.float64))

    def loss_and_kl(create_graph: bool) -> tuple[th.Tensor, th.Tensor]:
        # a gradient pointing one way, a loss that only rises away from 0 (no step improves it)
        return mean.sum() + 1e3 * (mean**2).sum() * (not create_graph), 0.5 * (mean**2).sum()

    result = trpo_step([mean], loss_and_kl, 0.01, 0.0, 10, 3, 0.5)
    assert result.line_search_steps == -1 and float(mean.detach()) == 0.0
