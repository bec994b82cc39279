"""BatchedCritic: n independent MLPs in batched products, the first one alone for the actor loss."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import FlattenExtractor

from sb3_dtsinfer.common.critics import BatchedCritic


@pytest.mark.parametrize("layer_norm", [False, True])
def test_each_critic_is_its_own_mlp_and_q1_forward_is_the_first(layer_norm: bool) -> None:
    th.manual_seed(0)
    observation_space = spaces.Box(-np.inf, np.inf, shape=(5,), dtype=np.float32)
    action_space = spaces.Box(-1, 1, shape=(2,), dtype=np.float32)
    critic = BatchedCritic(
        observation_space,
        action_space,
        [16, 8],
        FlattenExtractor(observation_space),
        5,
        n_critics=3,
        layer_norm=layer_norm,
    )
    with th.no_grad():  # layer-norm parameters away from their identity start, so that each critic's are used
        for parameter in [*critic.norm_scales, *critic.norm_shifts]:
            parameter.add_(th.randn_like(parameter))
    obs, actions = th.randn(7, 5), th.rand(7, 2)
    q_values = critic(obs, actions)
    assert len(q_values) == 3 and all(q.shape == (7, 1) for q in q_values)
    for k, q in enumerate(q_values):
        hidden = th.cat([obs, actions], dim=1)
        for layer, (weight, bias) in enumerate(zip(critic.weights, critic.biases, strict=True)):
            hidden = hidden @ weight[k] + bias[k]
            if layer < len(critic.weights) - 1:
                if layer_norm:
                    normalised = th.nn.functional.layer_norm(hidden, hidden.shape[-1:])
                    hidden = normalised * critic.norm_scales[layer][k] + critic.norm_shifts[layer][k]
                hidden = th.relu(hidden)
        assert th.allclose(q, hidden, atol=1e-5)
    assert th.allclose(critic.q1_forward(obs, actions), q_values[0], atol=1e-6)
    assert not th.allclose(q_values[0], q_values[1]), "the critics are independent"
