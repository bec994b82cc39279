"""The policy side of task inference, shared by the policies of DTS-Infer (TD3) and PEARL (SAC).

:class:`TaskLatentPolicyMixin` builds the task inference network (Encoder1, with its own optimizer), holds the
``z_c`` that ``predict()`` acts on (a non-persistent buffer, so it follows the policy's device; the prior mean, zeros,
until the algorithm sets a posterior) and builds the decision networks' input ``[s, (z_s,) z_c]``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

from sb3_dtsinfer.common.task_encoder import TaskEncoder


def context_dim_of(observation_space: spaces.Box, action_space: spaces.Box) -> int:
    """Size of one context transition ``(s, a, r, s')``."""
    return 2 * int(observation_space.shape[0]) + int(np.prod(action_space.shape)) + 1


class TaskLatentPolicyMixin:
    """Encoder1 and the acting ``z_c`` of a policy whose networks take ``[..., z_c]`` (put before the SB3 policy).

    The policy sets :attr:`z_c_dim` (0 without task inference) before calling :meth:`build_task_encoder`.
    ``task_latent_dim`` is the configured size of ``z_c``; :attr:`z_c_dim` its size in the decision input.
    """

    device: th.device
    optimizer_class: type[th.optim.Optimizer]
    optimizer_kwargs: dict
    z_c_dim: int
    task_encoder: TaskEncoder | None
    task_latent: th.Tensor
    register_buffer: Any

    def build_task_encoder(
        self,
        lr_schedule: Schedule,
        context_dim: int,
        net_arch: list[int],
        reward_decoder_arch: list[int] | None = None,
        factor: str = "diagonal",
    ) -> None:
        """Build Encoder1 with its optimizer when :attr:`z_c_dim` > 0, and set the acting ``z_c`` to the prior mean.

        :param lr_schedule: learning rate schedule
        :param context_dim: size of one context transition
        :param net_arch: hidden layers of Encoder1
        :param reward_decoder_arch: hidden layers of an auxiliary reward decoder (``None``: none)
        :param factor: the kind of per-transition factor (``"diagonal"`` or ``"rank_one"``, see
            :class:`~sb3_dtsinfer.common.task_encoder.TaskEncoder`)
        """
        self.task_encoder = None
        if self.z_c_dim > 0:
            self.task_encoder = TaskEncoder(
                context_dim, self.z_c_dim, net_arch, reward_decoder_arch=reward_decoder_arch, factor=factor
            ).to(self.device)
            self.task_encoder.optimizer = self.optimizer_class(
                self.task_encoder.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
            )
        self.register_buffer("task_latent", th.zeros(1, self.z_c_dim, device=self.device), persistent=False)

    def set_task_latent(self, z_c: th.Tensor | np.ndarray) -> None:
        """Set the ``z_c`` that ``predict()`` acts on: one row for all observations, or one per observation."""
        z_c = th.as_tensor(z_c, dtype=th.float32, device=self.task_latent.device)
        self.task_latent = z_c.reshape(-1, self.z_c_dim) if self.z_c_dim else z_c.reshape(max(len(z_c), 1), 0)

    def reset_task_latent(self) -> None:
        """Act on the prior mean (zeros) again."""
        self.task_latent = th.zeros(1, self.z_c_dim, device=self.task_latent.device)

    def acting_task_latent(self, n_observations: int) -> th.Tensor:
        """The acting ``z_c``, one row per observation (``ValueError`` when the row counts do not fit)."""
        if self.task_latent.shape[0] not in (1, n_observations):
            raise ValueError(
                f"The task latent has {self.task_latent.shape[0]} rows but predict() got {n_observations} observations"
            )
        return self.task_latent.expand(n_observations, -1)

    def mode_switched_networks(self) -> list[nn.Module]:
        """The networks that :meth:`set_training_mode` switches: as SB3's TD3 and SAC policies, the actor and the
        critics (the targets stay in evaluation mode), plus Encoder1."""
        networks = [self.actor, self.critic, self.task_encoder]  # type: ignore[attr-defined]
        return [network for network in networks if network is not None]

    def set_training_mode(self, mode: bool) -> None:
        """SB3's switch between training and evaluation mode, as one flag per module of
        :meth:`mode_switched_networks` (listed once). SB3 switches around every ``predict()`` and ``train()``, and
        the recursive walk of ``nn.Module.train`` cost about 0.7 ms per env step."""
        if mode == self.training:  # type: ignore[has-type]
            return
        modules = self.__dict__.get("_mode_switched_modules")
        if modules is None:
            modules = [module for network in self.mode_switched_networks() for module in network.modules()]
            self.__dict__["_mode_switched_modules"] = modules
        for module in modules:
            module.training = mode
        self.training = mode

    @staticmethod
    def decision_input(obs: th.Tensor, z_c: th.Tensor, z_s: th.Tensor | None = None) -> th.Tensor:
        """The decision networks' input ``[s, z_s, z_c]`` (``z_s`` left out when ``None``; ``z_c`` may be empty, or
        one row broadcast to every observation)."""
        z_c = z_c.expand(obs.shape[0], -1) if z_c.shape[0] == 1 else z_c
        return th.cat([obs, z_c] if z_s is None else [obs, z_s, z_c], dim=-1)
