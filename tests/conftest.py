"""Shared fixtures: tiny DTSInfer and PEARL models on PointNav."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest
import torch as th

TINY_POLICY = {"net_arch": [32, 32], "task_encoder_arch": [32], "state_vae_arch": [16], "task_latent_dim": 3}


def _tiny_kwargs(**overrides: Any) -> dict[str, Any]:
    """Keyword arguments of a small, fast DTSInfer (PointNav-sized nets, a short warm-up)."""
    kwargs: dict[str, Any] = {
        "learning_starts": 100,
        "batch_size": 32,
        "task_batch_size": 4,
        "context_batch_size": 8,
        "buffer_size": 20_000,
        "seed": 0,
        "device": "cpu",
        "policy_kwargs": dict(TINY_POLICY),
    }
    kwargs.update(overrides)
    return kwargs


@pytest.fixture(autouse=True)
def _one_torch_thread() -> None:
    th.set_num_threads(1)


@pytest.fixture
def tiny_kwargs() -> Callable[..., dict[str, Any]]:
    """``tiny_kwargs(**overrides)``: keyword arguments of a small, fast DTSInfer for PointNav."""
    return _tiny_kwargs


@pytest.fixture
def tiny_pearl_kwargs() -> Callable[..., dict[str, Any]]:
    """``tiny_pearl_kwargs(**overrides)``: the same for PEARL (its policy has no state VAE) on the interleaved schedule
    (the reference schedule's initial episodes on all 80 PointNav tasks take 16k steps; its tests use fewer tasks)."""
    policy = {key: value for key, value in TINY_POLICY.items() if key != "state_vae_arch"}
    return lambda **overrides: _tiny_kwargs(**{"policy_kwargs": policy, "schedule": "interleaved", **overrides})
