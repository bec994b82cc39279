"""A trust-region step (TRPO, Schulman et al. 2015) on any differentiable loss and KL: conjugate gradient on
Fisher-vector products, a step scaled to the KL bound, a backtracking line search.

MAML-TRPO takes it on the meta-objective, whose loss and KL are functions of the meta-parameters *through* the inner
adaptation step, so the Fisher-vector products are third-order derivatives of the inner loss (autograd takes them).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch as th
from torch.nn.utils import parameters_to_vector, vector_to_parameters

#: ``loss_and_kl(create_graph) -> (loss, kl)`` at the parameters' current values; ``create_graph=True`` keeps the
#: graph for second derivatives of the loss and KL (the gradient and the Fisher-vector products).
LossAndKL = Callable[[bool], tuple[th.Tensor, th.Tensor]]


@dataclass
class TRPOStepResult:
    """What :func:`trpo_step` did.

    :ivar loss_before: the loss before the step
    :ivar loss_after: the loss after it (``loss_before`` when the line search failed)
    :ivar kl: the KL after it (0 when the line search failed)
    :ivar line_search_steps: backtracking steps until acceptance (``-1``: none accepted, parameters kept)
    """

    loss_before: float
    loss_after: float
    kl: float
    line_search_steps: int


def conjugate_gradient(
    matrix_vector: Callable[[th.Tensor], th.Tensor], b: th.Tensor, iterations: int, residual_tol: float = 1e-10
) -> th.Tensor:
    """An approximate solution ``x`` of ``A x = b`` for a symmetric positive-definite ``A`` given as products.

    :param matrix_vector: ``v -> A v``
    :param b: the right-hand side
    :param iterations: at most this many iterations
    :param residual_tol: stop when the squared residual falls below it
    """
    x = th.zeros_like(b)
    residual = b.clone()
    direction = b.clone()
    residual_norm = residual @ residual
    for _ in range(iterations):
        product = matrix_vector(direction)
        alpha = residual_norm / (direction @ product)
        x += alpha * direction
        residual -= alpha * product
        new_norm = residual @ residual
        if new_norm < residual_tol:
            break
        direction = residual + (new_norm / residual_norm) * direction
        residual_norm = new_norm
    return x


def trpo_step(
    parameters: list[th.nn.Parameter],
    loss_and_kl: LossAndKL,
    max_kl: float,
    damping: float,
    cg_iterations: int,
    line_search_steps: int,
    backtrack_ratio: float,
) -> TRPOStepResult:
    """One TRPO step of ``parameters`` (in place): minimise the loss with the KL kept under ``max_kl``.

    The search direction solves ``(F + damping I) s = g`` (``F``: the KL's Hessian, ``g``: the loss gradient); the
    step ``s / sqrt(s^T F s / (2 max_kl))`` reaches the bound in the quadratic model and is shrunk by
    ``backtrack_ratio`` until the loss decreases and the KL is under the bound.

    :param parameters: the parameters to step
    :param loss_and_kl: the loss and the KL from the current policy (0 at the start, see :data:`LossAndKL`)
    :param max_kl: the trust region's bound
    :param damping: added to the Fisher matrix's diagonal
    :param cg_iterations: conjugate-gradient iterations
    :param line_search_steps: backtracking steps at most
    :param backtrack_ratio: step shrink factor per backtracking step
    :return: the losses, the KL and the accepted step's index
    """
    loss, kl = loss_and_kl(True)
    gradient = parameters_to_vector(th.autograd.grad(loss, parameters, retain_graph=True))
    kl_gradient = parameters_to_vector(th.autograd.grad(kl, parameters, create_graph=True))

    def fisher_vector(vector: th.Tensor) -> th.Tensor:
        product = th.autograd.grad(kl_gradient @ vector, parameters, retain_graph=True)
        return parameters_to_vector(product) + damping * vector

    direction = conjugate_gradient(fisher_vector, gradient.detach(), cg_iterations)
    curvature = direction @ fisher_vector(direction)
    full_step = direction * th.sqrt(2.0 * max_kl / curvature.clamp_min(1e-12))
    start = parameters_to_vector(parameters).detach()
    loss_before = float(loss.detach())
    step_size = 1.0
    for index in range(line_search_steps):
        vector_to_parameters(start - step_size * full_step, parameters)
        new_loss, new_kl = (float(value.detach()) for value in loss_and_kl(False))
        if new_loss < loss_before and new_kl < max_kl:
            return TRPOStepResult(loss_before, new_loss, new_kl, index)
        step_size *= backtrack_ratio
    vector_to_parameters(start, parameters)
    return TRPOStepResult(loss_before, loss_before, 0.0, -1)
