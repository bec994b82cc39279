"""What the task schedule, adaptation and evaluation need of an agent (typing protocols; a leaf module).

Typing against these instead of the algorithm classes keeps the module graph free of circles: the base class imports
the schedule and the adaptation code, which import only this module.
"""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import AbstractContextManager
from typing import Any, Protocol, runtime_checkable

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from sb3_dtsinfer.envs.base import Task


class VisitSchedule(Protocol):
    """Which task each environment visits and how far into the visit it is
    (:class:`~sb3_dtsinfer.common.schedule.TaskSchedule`)."""

    task_ids: np.ndarray
    visit_episode: np.ndarray
    in_sweep: np.ndarray

    def start(self, n_envs: int) -> np.ndarray: ...

    def draw_next_task(self, env_index: int) -> int: ...

    def in_last_episode(self, env_index: int) -> bool: ...

    def end_episode(self, env_index: int) -> bool: ...


@runtime_checkable
class AdaptingAgent(Protocol):
    """An agent that :func:`~sb3_dtsinfer.common.evaluation.evaluate_adaptation` can measure."""

    @property
    def uses_task_inference(self) -> bool: ...

    def separate_task_inference(self) -> AbstractContextManager[None]:
        """A context in which adaptation leaves the agent's training state (posteriors, acting latent) untouched."""
        ...

    def run_adaptation_episodes(
        self,
        env: VecEnv,
        tasks: Sequence[Task | None],
        n_episodes: int,
        deterministic: bool,
        sample_latent: bool,
        exploration_episodes: int = 0,
        fine_tune_steps: int = 0,
    ) -> np.ndarray:
        """Run ``n_episodes`` episodes per sub-env from the prior; ``(env.num_envs, n_episodes)`` returns."""
        ...

    def restored_parameters(self) -> AbstractContextManager[None]:
        """A context on whose exit the networks fine-tuned inside it are put back."""
        ...

    def posterior_means(self) -> np.ndarray:
        """``(n_envs, z_c_dim)`` means of the posteriors left by the last :meth:`run_adaptation_episodes`."""
        ...


@runtime_checkable
class TaskInferenceAgent(AdaptingAgent, Protocol):
    """A meta-RL algorithm with a task posterior: what :class:`~sb3_dtsinfer.common.schedule.MetaTaskCallback` drives
    during ``learn()`` and what :func:`~sb3_dtsinfer.common.adaptation.run_posterior_episodes` runs."""

    train_tasks: list[Task] | None
    episodes_per_task: int
    task_schedule: VisitSchedule
    policy: Any

    def predict(self, observation: np.ndarray, deterministic: bool = False) -> tuple[np.ndarray, Any]:
        """SB3's ``predict``: actions for ``observation`` on the acting latent."""
        ...

    def fine_tune(self, transitions: Sequence[tuple[np.ndarray, ...]], gradient_steps: int) -> None:
        """Gradient steps of the training loss on one task's transitions ``(s, a, r, s', done)``."""
        ...

    #: how the posterior is updated at meta-test (``"episode"`` or ``"step"``)
    adaptation_context_update: str

    def reset_task_inference(self, n_envs: int, context_update: str | None = None) -> None:
        """A fresh posterior for ``n_envs`` environments, all at the prior (updated as ``context_update`` says;
        default: as in training)."""
        ...

    def observe_context(
        self, obs: Any, actions: Any, rewards: Any, next_obs: Any, env_indices: np.ndarray | None = None
    ) -> None:
        """Multiply the factors of transitions ``(s, a, r, s')`` into the posteriors of ``env_indices``."""
        ...

    def visit_phase(
        self, visit_episode: np.ndarray, in_sweep: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(acts_on_prior, collects_context)`` of episodes by their index inside the task visit (and whether the
        visit belongs to the schedule's initial sweep)."""
        ...

    def restart_episodes(self) -> None:
        """Reset the training env (scheduled tasks take effect) and the algorithm's record of the last observation."""
        ...

    def start_episodes(
        self, env_indices: np.ndarray, from_prior: np.ndarray | None = None, sample: bool = True
    ) -> None:
        """New episodes on ``env_indices``: freeze their posterior and draw their sampling noise."""
        ...

    def start_training_episodes(self, env_indices: np.ndarray, from_prior: np.ndarray) -> None:
        """New training episodes on ``env_indices`` (the schedule's call; PEARL may load a sampled context first)."""
        ...

    def observe_transitions(
        self,
        actions: np.ndarray,
        new_obs: np.ndarray,
        rewards: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
        env_mask: np.ndarray | None = None,
    ) -> None:
        """Feed the step's transitions of the masked environments to their posteriors."""
        ...

    def refresh_acting_latent(self) -> None:
        """Let the policy act on the posterior's current latent."""
        ...

    def reset_posterior(self, env_indices: np.ndarray | None = None) -> None:
        """Forget the context of the given environments' posteriors (all by default)."""
        ...

    def clear_contexts(self, task_ids: np.ndarray) -> None:
        """Empty the context buffers ``B_C`` of ``task_ids`` (a new visit of each starts)."""
        ...

    def end_task_visit(self, env_index: int, task_id: int) -> None:
        """Environment ``env_index`` finished its visit of ``task_id`` (the outer loop's hook)."""
        ...

    def reset_task(self) -> None:
        """Back to the prior: forget every context and act on the prior mean."""
        ...
