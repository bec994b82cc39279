"""Encoder1: product-of-Gaussians posterior against a hand computation, KL against torch.distributions."""

from __future__ import annotations

import pytest
import torch as th
from torch.distributions import Normal, kl_divergence

from sb3_dtsinfer.common.task_encoder import TaskEncoder, kl_to_standard_normal, product_of_gaussians


def test_product_of_gaussians_matches_hand_computation() -> None:
    means = th.tensor([[[1.0, -2.0], [3.0, 0.5]]])  # one task, two factors, latent size 2
    variances = th.tensor([[[0.5, 2.0], [0.25, 1.0]]])
    mean, variance = product_of_gaussians(means, variances)
    # prior N(0, 1) times both factors: precision 1 + 1/0.5 + 1/0.25 = 7 (dim 0), 1 + 1/2 + 1 = 2.5 (dim 1)
    expected_variance = th.tensor([[1 / 7, 1 / 2.5]])
    expected_mean = th.tensor([[(1.0 / 0.5 + 3.0 / 0.25) / 7, (-2.0 / 2.0 + 0.5 / 1.0) / 2.5]])
    th.testing.assert_close(variance, expected_variance)
    th.testing.assert_close(mean, expected_mean)


def test_product_with_mask_drops_factors_and_empty_context_is_the_prior() -> None:
    means, variances = th.randn(3, 4, 5), th.rand(3, 4, 5) + 0.1
    mask = th.tensor([[1.0, 1.0, 0.0, 0.0], [1.0, 1.0, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
    mean, variance = product_of_gaussians(means, variances, mask)
    first_two = product_of_gaussians(means[:1, :2], variances[:1, :2])
    th.testing.assert_close(mean[0], first_two[0][0])
    th.testing.assert_close(variance[0], first_two[1][0])
    th.testing.assert_close(mean[2], th.zeros(5))
    th.testing.assert_close(variance[2], th.ones(5))


def test_kl_matches_torch_distributions() -> None:
    mean, variance = th.randn(6, 5), th.rand(6, 5) * 3 + 0.05
    expected = kl_divergence(Normal(mean, variance.sqrt()), Normal(th.zeros(5), th.ones(5))).sum(-1)
    th.testing.assert_close(kl_to_standard_normal(mean, variance), expected)


def test_encoder_shapes_and_positive_variances() -> None:
    encoder = TaskEncoder(context_dim=7, latent_dim=3, net_arch=[16])
    factor_means, factor_variances = encoder(th.randn(4, 10, 7))
    assert factor_means.shape == factor_variances.shape == (4, 10, 3)
    assert (factor_variances > 0).all()
    mean, variance = encoder.posterior(th.randn(4, 10, 7))
    assert mean.shape == variance.shape == (4, 3)
    with pytest.raises(ValueError, match="latent size"):
        TaskEncoder(7, 0, [16])


def test_reward_decoder_is_optional_and_learns_a_latent_dependent_reward() -> None:
    with pytest.raises(ValueError, match="no reward decoder"):
        TaskEncoder(7, 2, [16]).reward_loss(th.randn(5, 6), th.randn(5, 1), th.randn(5, 2))
    th.manual_seed(0)
    encoder = TaskEncoder(context_dim=7, latent_dim=2, net_arch=[16], reward_decoder_arch=[32, 32])
    optimizer = th.optim.Adam(encoder.parameters(), lr=1e-2)
    transitions, z_c = th.randn(256, 6), th.randn(256, 2)
    rewards = (transitions[:, :2] * z_c).sum(dim=1, keepdim=True)  # the reward depends on the task latent
    first = encoder.reward_loss(transitions, rewards, z_c).item()
    for _ in range(300):
        optimizer.zero_grad()
        loss = encoder.reward_loss(transitions, rewards, z_c)
        loss.backward()
        optimizer.step()
    assert loss.item() < 0.1 * first
    assert encoder.reward_loss(transitions, rewards, z_c.flip(0)).item() > 3 * loss.item(), "the wrong z_c costs"
