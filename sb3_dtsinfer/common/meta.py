"""Outer loop: task switching at episode boundaries and meta-parameter blending (paper eqs. 5-8).

:class:`MetaParameters` keeps ``theta_meta`` for a set of networks and the parameters ``theta_Tj`` of the last ``n``
tasks. After each task's inner training it blends them as in eqs. (5)-(8),

``theta_meta = (1 - n * tau) * theta_meta + tau * (theta_T1 + ... + theta_Tn)``,

and the next task starts from ``theta_meta``. :class:`MetaTaskCallback` drives it during ``learn()``: every
``episodes_per_task`` episodes an environment moves to another training task, its posterior resets to the prior and
its task's context buffer is cleared (PEARL), and the meta-parameters are blended and loaded.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from torch import nn

from sb3_dtsinfer.common.buffers import COLLECT_CONTEXT

if TYPE_CHECKING:
    from sb3_dtsinfer.common.task_inference import MetaRLAlgorithm


def check_blend_arguments(meta_tau: float, tasks_per_blend: int) -> None:
    """Raise ``ValueError`` unless eq. (5) is a convex blend: ``0 < tau`` and ``n * tau <= 1``."""
    if int(tasks_per_blend) < 1:
        raise ValueError(f"meta_tasks_per_blend must be >= 1, got {tasks_per_blend}")
    if not 0.0 < meta_tau <= 1.0:
        raise ValueError(f"meta_tau must lie in (0, 1], got {meta_tau}")
    if tasks_per_blend * meta_tau > 1.0 + 1e-12:
        raise ValueError(
            f"meta_tasks_per_blend * meta_tau = {tasks_per_blend} * {meta_tau} > 1: eq. (5) would give theta_meta a "
            "negative weight; lower meta_tau or the number of tasks per blend"
        )


class MetaParameters(nn.Module):
    """Meta-parameters of several networks and the parameters of the last ``tasks_per_blend`` tasks.

    Everything is held in registered buffers, so ``state_dict()`` saves it with the model.

    :param networks: name -> network whose floating-point state is meta-learned (actor, critic, encoders)
    :param meta_tau: blending rate ``tau`` of eqs. (5)-(8)
    :param tasks_per_blend: ``n``, how many of the latest tasks enter each blend
    """

    def __init__(self, networks: dict[str, nn.Module], meta_tau: float, tasks_per_blend: int = 1) -> None:
        super().__init__()
        check_blend_arguments(meta_tau, tasks_per_blend)
        self.meta_tau = float(meta_tau)
        self.tasks_per_blend = int(tasks_per_blend)
        self._keys: list[tuple[str, str, str]] = []
        for network_name, network in networks.items():
            for tensor_name, tensor in network.state_dict().items():
                if not tensor.is_floating_point():
                    continue
                key = f"{network_name}__{tensor_name.replace('.', '__')}"
                self._keys.append((network_name, tensor_name, key))
                self.register_buffer(f"meta__{key}", tensor.detach().clone())
                for slot in range(self.tasks_per_blend):
                    self.register_buffer(f"task{slot}__{key}", th.zeros_like(tensor))
        self.register_buffer("n_recorded", th.zeros((), dtype=th.long))

    def meta_tensor(self, network_name: str, tensor_name: str) -> th.Tensor:
        """``theta_meta`` of one tensor of one network."""
        return getattr(self, f"meta__{network_name}__{tensor_name.replace('.', '__')}")

    @th.no_grad()
    def record_task(self, networks: dict[str, nn.Module]) -> None:
        """Store the networks' current parameters as ``theta_Tj`` of the task that just finished."""
        slot = int(self.n_recorded) % self.tasks_per_blend
        states = {name: network.state_dict() for name, network in networks.items()}
        for network_name, tensor_name, key in self._keys:
            getattr(self, f"task{slot}__{key}").copy_(states[network_name][tensor_name])
        self.n_recorded += 1

    @th.no_grad()
    def blend(self) -> None:
        """Eqs. (5)-(8) over the ``n`` latest recorded tasks (fewer while fewer have been recorded)."""
        n_tasks = min(int(self.n_recorded), self.tasks_per_blend)
        if n_tasks == 0:
            return
        for _, _, key in self._keys:
            meta = getattr(self, f"meta__{key}")
            task_sum = sum(getattr(self, f"task{slot}__{key}") for slot in range(n_tasks))
            meta.mul_(1.0 - n_tasks * self.meta_tau).add_(task_sum, alpha=self.meta_tau)

    @th.no_grad()
    def load_into(self, networks: dict[str, nn.Module]) -> None:
        """Copy ``theta_meta`` into the networks (the initialisation of the next task)."""
        for network_name, tensor_name, _ in self._keys:
            networks[network_name].state_dict()[tensor_name].copy_(self.meta_tensor(network_name, tensor_name))


class MetaTaskCallback(BaseCallback):
    """Task switching and meta-parameter blending for a :class:`~sb3_dtsinfer.common.task_inference.MetaRLAlgorithm`.

    ``learn()`` attaches it itself; it is public for users who write their own collection loop. Per environment it
    keeps the running task and the index of the running episode inside that task's block of ``episodes_per_task``
    episodes. Since vectorised envs reset themselves inside ``step()``, the task of the episode *after* the running
    one is scheduled with ``set_task`` while the last episode of a block runs.

    At each step it feeds the new transitions to the model's online posterior and refreshes the ``z_c`` the policy acts
    on; at each episode end it starts the next episode (fresh posterior sample) and, at the end of a block, records the
    task's parameters, blends and loads the meta-parameters, moves to the next task and resets the posterior. The
    model's ``visit_phase`` says which episodes of a block act on a prior sample and which collect context (their
    transitions enter the context buffer and the posterior; the others get ``info["collect_context"] = False``).

    :param verbose: verbosity level
    """

    model: MetaRLAlgorithm

    def __init__(self, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.block_episode = np.zeros(0, dtype=np.int64)
        self.task_ids = np.zeros(0, dtype=np.int64)
        self.next_task_ids = np.zeros(0, dtype=np.int64)
        self.n_blends = 0

    @property
    def n_tasks(self) -> int:
        return len(self.model.train_tasks) if self.model.train_tasks else 1

    def _on_training_start(self) -> None:
        """Put every environment on a random training task and reset it, with the posterior at the prior."""
        n_envs = self.training_env.num_envs
        self.block_episode = np.zeros(n_envs, dtype=np.int64)
        self.task_ids = self.model.task_rng.integers(self.n_tasks, size=n_envs)
        self.next_task_ids = self.task_ids.copy()
        if self.model.train_tasks:
            for env_index in range(n_envs):
                self._schedule(env_index, self.task_ids[env_index])
            self.model.restart_episodes()
            self.model.replay_buffer.clear_context(self.task_ids)
            if self.model.episodes_per_task == 1:
                for env_index in range(n_envs):
                    self._schedule(env_index, self.model.task_rng.integers(self.n_tasks))
        self.model.reset_task_inference(n_envs)
        self._start_episodes(np.arange(n_envs))
        self.model.update_acting_latent()

    def _start_episodes(self, env_indices: np.ndarray) -> None:
        acts_on_prior, _ = self.model.visit_phase(self.block_episode[env_indices])
        self.model.start_episodes(env_indices, from_prior=acts_on_prior)

    def _schedule(self, env_index: int, task_id: int) -> None:
        """Make ``task_id`` the task of env ``env_index``'s next episode."""
        self.next_task_ids[env_index] = task_id
        self.training_env.env_method("set_task", self.model.train_tasks[task_id], indices=[env_index])

    def _on_step(self) -> bool:
        infos = self.locals["infos"]
        _, collects_context = self.model.visit_phase(self.block_episode)
        for info, collects in zip(infos, collects_context, strict=True):
            info[COLLECT_CONTEXT] = bool(collects)  # read by the replay buffer, which stores after this call
        self.model.observe_transitions(
            self.locals["buffer_actions"],
            self.locals["new_obs"],
            self.locals["rewards"],
            self.locals["dones"],
            infos,
            env_mask=collects_context,
        )
        ended = np.flatnonzero(self.locals["dones"])
        for env_index in ended:
            self._end_episode(int(env_index))
        if len(ended):
            self._start_episodes(ended)
        self.model.update_acting_latent()
        return True

    def _end_episode(self, env_index: int) -> None:
        """Advance env ``env_index`` inside its task block; at the block's end, blend and move to the next task."""
        self.block_episode[env_index] += 1
        if self.block_episode[env_index] == self.model.episodes_per_task:
            self.model.end_task_training()
            if self.model.meta_parameters is not None:
                self.n_blends += 1
                self.logger.record("meta/n_blends", self.n_blends)
            self.block_episode[env_index] = 0
            self.task_ids[env_index] = self.next_task_ids[env_index]
            self.model.reset_posterior([env_index])
            if self.model.train_tasks:
                self.model.replay_buffer.clear_context([self.task_ids[env_index]])
        if self.model.train_tasks and self.block_episode[env_index] == self.model.episodes_per_task - 1:
            self._schedule(env_index, self.model.task_rng.integers(self.n_tasks))

    def _on_training_end(self) -> None:
        """Leave the policy acting on the prior (``adapt`` sets a posterior)."""
        self.model.reset_task()
