"""Can a product of per-transition Gaussian factors read PointNav's goal from a random-action episode?

Usage: ``python benchmarks/factor_capacity.py [--steps 3000] [--out benchmarks/results/factor_capacity.json]``

Supervised, offline, no RL: contexts are 32 transitions of a random-action episode from the origin (the context a
first, exploring episode gives), the target is the goal. Two encoders of the same size (MLP 128-128 per transition)
are trained to maximise ``log q(goal | context)`` of their product-of-factors posterior (2-D latent, unit prior):

- ``diagonal``: PEARL's and DTSInfer's Encoder1, each factor ``N(mu_i, diag(var_i))``;
- ``rank_one``: each factor a linear-Gaussian observation ``b_i ~ N(u_i . z, 1)`` (precision ``u_i u_i^T``), the form in
  which PointNav's reward ``r = -|g - s'|^2`` is evidence about the goal: ``r + |s'|^2 = 2 s' . g - |g|^2`` is linear
  in ``g`` up to ``|g|^2``, so each transition constrains the goal along one direction only, a constraint no
  diagonal Gaussian can express.

It prints and writes the held-out R^2 of the posterior mean (1: the goal is read exactly; 0: no better than the
mean goal) after each of ``--steps`` Adam steps, every 500.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn
from torch.nn import functional as F

import sb3_dtsinfer  # noqa: F401  (registers the envs)

POINT = "MultiTaskPointNav-v0"
CONTEXT = 32


def random_action_contexts(goals: np.ndarray, rng: np.random.Generator) -> th.Tensor:
    """``(n_goals, CONTEXT, 7)`` rows ``[s, a, r, s']`` of the first steps of a random-action episode per goal."""
    env = gym.make(POINT).unwrapped
    rows = np.zeros((len(goals), CONTEXT, 7), dtype=np.float32)
    for index, goal in enumerate(goals):
        obs, _ = env.reset(options={"task": {"goal": tuple(goal)}})
        for step in range(CONTEXT):
            action = rng.uniform(-1, 1, size=2)
            next_obs, reward, *_ = env.step(action)
            rows[index, step] = [*obs, *action, reward, *next_obs]
            obs = next_obs
    return th.as_tensor(rows)


class FactorEncoder(nn.Module):
    """Per-transition factors and their product with the unit prior, as a full-covariance Gaussian over ``z``.

    :param kind: ``"diagonal"`` or ``"rank_one"``
    :param latent_dim: size of ``z``
    """

    def __init__(self, kind: str, latent_dim: int = 2) -> None:
        super().__init__()
        self.kind, self.latent_dim = kind, latent_dim
        outputs = 2 * latent_dim if kind == "diagonal" else latent_dim + 1
        self.net = nn.Sequential(*create_mlp(7, outputs, [128, 128]))

    def posterior(self, context: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Mean ``(n, d)`` and precision ``(n, d, d)`` of the prior times every factor."""
        out = self.net(context)
        eye = th.eye(self.latent_dim)
        if self.kind == "diagonal":
            mean, precision = out[..., : self.latent_dim], 1.0 / F.softplus(out[..., self.latent_dim :]).clamp_min(1e-7)
            natural = (precision * mean).sum(1)
            precision_matrix = eye + th.diag_embed(precision.sum(1))
        else:
            direction, target = out[..., : self.latent_dim], out[..., self.latent_dim]
            natural = (direction * target.unsqueeze(-1)).sum(1)
            precision_matrix = eye + th.einsum("nki,nkj->nij", direction, direction)
        return th.linalg.solve(precision_matrix, natural), precision_matrix


def negative_log_likelihood(encoder: FactorEncoder, context: th.Tensor, goals: th.Tensor) -> th.Tensor:
    mean, precision = encoder.posterior(context)
    error = (goals - mean).unsqueeze(-1)
    quadratic = (error.transpose(1, 2) @ precision @ error).squeeze()
    return (0.5 * quadratic - 0.5 * th.logdet(precision)).mean()


def r_squared(encoder: FactorEncoder, context: th.Tensor, goals: th.Tensor) -> float:
    with th.no_grad():
        mean = encoder.posterior(context)[0]
    return float(1 - ((goals - mean) ** 2).sum() / ((goals - goals.mean(0)) ** 2).sum())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/factor_capacity.json"))
    args = parser.parse_args()
    th.set_num_threads(1)
    th.manual_seed(0)
    rng = np.random.default_rng(0)
    env = gym.make(POINT).unwrapped
    train_goals = np.array([task["goal"] for task in env.sample_tasks(400, rng)], dtype=np.float32)
    test_goals = np.array([task["goal"] for task in env.test_tasks], dtype=np.float32)
    train_context, test_context = random_action_contexts(train_goals, rng), random_action_contexts(test_goals, rng)
    results: dict[str, list[float]] = {}
    for kind in ("diagonal", "rank_one"):
        encoder = FactorEncoder(kind)
        optimizer = th.optim.Adam(encoder.parameters(), lr=1e-3)
        curve = []
        for step in range(1, args.steps + 1):
            batch = th.as_tensor(rng.choice(len(train_goals), 64))
            loss = negative_log_likelihood(encoder, train_context[batch], th.as_tensor(train_goals)[batch])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            if step % 500 == 0:
                curve.append(round(r_squared(encoder, test_context, th.as_tensor(test_goals)), 3))
        results[kind] = curve
        print(kind, "held-out goal R^2 every 500 steps:", curve, flush=True)
    args.out.write_text(json.dumps({"context_transitions": CONTEXT, "steps": args.steps, "test_r2": results}, indent=1))


if __name__ == "__main__":
    main()
