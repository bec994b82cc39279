"""Task inference network (Encoder1): per-transition Gaussian factors and their product (paper eqs. 1-2, PEARL).

Each context transition ``(s, a, r, s')`` is mapped to a Gaussian factor ``N(mu_i, var_i)``. The posterior
``q(z_c | c)`` is the normalised product of the unit Gaussian prior ``p(z) = N(0, I)`` and all factors:

``precision = 1 + sum_i 1 / var_i``, ``mean = (sum_i mu_i / var_i) / precision``.

With an empty context it is exactly the prior, so "reset to the prior" means "forget the context". The loss of
eq. (2) is ``kl_weight * KL(q(z_c | c) || p(z)) + critic loss``.
"""

from __future__ import annotations

import torch as th
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn
from torch.nn import functional as F

#: Smallest variance of a factor (PEARL clamps at the same value).
MIN_FACTOR_VARIANCE = 1e-7


class TaskEncoder(nn.Module):
    """MLP mapping each context transition to the mean and variance of a Gaussian factor over ``z_c``.

    :param context_dim: size of one context transition (``2 * obs_dim + action_dim + 1`` for ``(s, a, r, s')``)
    :param latent_dim: size of the task latent ``z_c``
    :param net_arch: hidden layer sizes
    :param activation_fn: activation between hidden layers
    :param reward_decoder_arch: hidden layers of an optional reward decoder ``r ~ f(s, a, s', z_c)`` (``None``: none),
        an auxiliary that trains the encoder to carry what makes tasks differ (see :meth:`reward_loss`)
    """

    def __init__(
        self,
        context_dim: int,
        latent_dim: int,
        net_arch: list[int],
        activation_fn: type[nn.Module] = nn.ReLU,
        reward_decoder_arch: list[int] | None = None,
    ) -> None:
        super().__init__()
        if latent_dim <= 0:
            raise ValueError(f"The task latent size must be positive, got {latent_dim}")
        self.context_dim = context_dim
        self.latent_dim = latent_dim
        self.net = nn.Sequential(*create_mlp(context_dim, 2 * latent_dim, net_arch, activation_fn))
        self.reward_decoder = (
            None
            if reward_decoder_arch is None
            else nn.Sequential(*create_mlp(context_dim - 1 + latent_dim, 1, reward_decoder_arch, activation_fn))
        )

    def forward(self, context: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Factors of each transition.

        :param context: ``(..., context_dim)`` transitions
        :return: means and variances, each ``(..., latent_dim)``
        """
        mean, raw_variance = self.net(context).split(self.latent_dim, dim=-1)
        return mean, F.softplus(raw_variance).clamp_min(MIN_FACTOR_VARIANCE)

    def posterior(self, context: th.Tensor, weights: th.Tensor | None = None) -> tuple[th.Tensor, th.Tensor]:
        """``q(z_c | c)`` of each context set.

        :param context: ``(n_tasks, n_transitions, context_dim)``
        :param weights: optional ``(n_tasks, n_transitions)`` factor weights (0 drops a transition from its set; ``w``
            counts it ``w`` times, so that a subset of a larger context stands for the whole of it)
        :return: posterior means and variances, each ``(n_tasks, latent_dim)``
        """
        return product_of_gaussians(*self(context), weights=weights)

    def reward_loss(self, transitions: th.Tensor, rewards: th.Tensor, z_c: th.Tensor) -> th.Tensor:
        """Mean squared error of the reward decoder's ``r ~ f(s, a, s', z_c)`` on transitions of the latents' tasks.

        The transitions are other ones than the context ``z_c`` was inferred from, so the latent must carry the
        task's reward function, not an index of its context.

        :param transitions: ``(batch, context_dim - 1)`` rows ``[s, a, s']``
        :param rewards: ``(batch, 1)`` their rewards
        :param z_c: ``(batch, latent_dim)`` the latent of each row's task
        """
        if self.reward_decoder is None:
            raise ValueError("This TaskEncoder has no reward decoder (reward_decoder_arch=None)")
        return F.mse_loss(self.reward_decoder(th.cat([transitions, z_c], dim=-1)), rewards)


def product_of_gaussians(
    means: th.Tensor, variances: th.Tensor, weights: th.Tensor | None = None
) -> tuple[th.Tensor, th.Tensor]:
    """Normalised product of ``N(0, I)`` and the factors ``N(means[..., i, :], variances[..., i, :])``.

    :param means: ``(..., n_factors, latent_dim)``
    :param variances: ``(..., n_factors, latent_dim)``, positive
    :param weights: optional ``(..., n_factors)`` weights of the factors (0 drops a factor; the precision of a
        factor with weight ``w`` counts ``w`` times)
    :return: mean and variance of the product, each ``(..., latent_dim)``
    """
    precisions = 1.0 / variances
    if weights is not None:
        precisions = precisions * weights.unsqueeze(-1)
    return gaussian_from_natural(precisions.sum(dim=-2), (means * precisions).sum(dim=-2))


def context_rows(obs: th.Tensor, actions: th.Tensor, rewards: th.Tensor, next_obs: th.Tensor) -> th.Tensor:
    """Context transitions ``[s, a, r, s']`` along the last dimension (``rewards`` without its feature dimension)."""
    return th.cat([obs, actions, rewards.unsqueeze(-1), next_obs], dim=-1)


def gaussian_from_natural(precision_sum: th.Tensor, weighted_mean_sum: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """Mean and variance of the prior times the factors, from their summed precisions and precision-weighted means."""
    precision = 1.0 + precision_sum
    return weighted_mean_sum / precision, 1.0 / precision


def kl_to_standard_normal(mean: th.Tensor, variance: th.Tensor) -> th.Tensor:
    """``KL(N(mean, diag(variance)) || N(0, I))``, summed over the last dimension.

    :param mean: ``(..., latent_dim)``
    :param variance: ``(..., latent_dim)``
    :return: ``(...)``
    """
    return 0.5 * (variance + mean.square() - 1.0 - variance.log()).sum(dim=-1)
