"""Meta-test adaptation: run episodes on tasks from the prior, with or without a task posterior.

:func:`run_posterior_episodes` is how DTSInfer and PEARL adapt (``model.adapt``, and every evaluation): start from
the prior, run episodes one after another on a task, and update the posterior from every collected transition,
between episodes (``"episode"``) or after every step (``"step"``), as the agent's ``adaptation_context_update``
says (its ``test_context_update``, or else the ``context_update`` of training).

The baselines without task inference adapt through :class:`EpisodicAgent`: a plain SB3 model (the TD3 baseline) runs
the episodes unchanged, a recurrent one on :class:`~sb3_dtsinfer.envs.RL2Wrapper` (RL^2) keeps its hidden state
through the trial, which is its adaptation.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from sb3_dtsinfer.common.env_utils import set_tasks
from sb3_dtsinfer.common.protocols import AdaptingAgent, TaskInferenceAgent
from sb3_dtsinfer.envs.base import Task
from sb3_dtsinfer.envs.wrappers import TRIAL_EPISODE_DONE


def run_posterior_episodes(
    agent: TaskInferenceAgent,
    env: VecEnv,
    tasks: Sequence[Task | None],
    n_episodes: int,
    deterministic: bool,
    sample_latent: bool,
    exploration_episodes: int = 0,
    fine_tune_steps: int = 0,
) -> np.ndarray:
    """Run ``n_episodes`` episodes on every sub-env from the prior, feeding every transition to its posterior.

    The posterior is updated after every step when ``agent.adaptation_context_update`` is ``"step"``, else between
    episodes. Each episode acts on ``mean + std * eps`` (``sample_latent``, one ``eps`` per episode, PEARL's
    posterior sampling) or on the mean. With ``exploration_episodes=N`` (PEARL's evaluation: 2) the first ``N``
    episodes act on prior samples (a fresh one per episode, as the reference's sampler draws ``z`` after each
    trajectory) and only collect context; the posterior over all of it is inferred after them. The posteriors are
    left in the agent's ``task_posterior``.

    :param agent: a meta-RL algorithm with a task posterior
    :param env: the VecEnv to run
    :param tasks: one task per sub-env (``len(tasks) <= env.num_envs``, missing or ``None``: keep its task)
    :param n_episodes: episodes per sub-env
    :param deterministic: deterministic actions
    :param sample_latent: act on posterior samples instead of the posterior mean
    :param exploration_episodes: episodes on prior samples before the posterior is first inferred
    :param fine_tune_steps: after the exploration episodes (or the first episode without them), that many gradient
        steps of the agent's training loss on the transitions collected so far (``agent.fine_tune``): the
        meta-parameters as an initialisation (paper section IV); the fine-tuned networks stay in the agent
    :return: ``(env.num_envs, n_episodes)`` episode returns
    """
    n_envs = env.num_envs
    set_tasks(env, tasks)
    agent.reset_task_inference(n_envs, agent.adaptation_context_update)
    returns = np.zeros((n_envs, n_episodes))
    collected: list[tuple[np.ndarray, ...]] = []
    fine_tune_after = max(exploration_episodes, 1) - 1
    for episode in range(n_episodes):
        obs = env.reset()
        exploring = episode < exploration_episodes
        agent.start_episodes(np.arange(n_envs), from_prior=np.full(n_envs, exploring), sample=sample_latent)
        agent.refresh_acting_latent()
        running = np.ones(n_envs, dtype=bool)
        while running.any():
            actions, _ = agent.predict(obs, deterministic=deterministic)
            new_obs, rewards, dones, infos = env.step(actions)
            returns[running, episode] += rewards[running]
            next_obs = np.array(new_obs, copy=True)
            for env_index in np.flatnonzero(dones):
                next_obs[env_index] = infos[env_index].get("terminal_observation", next_obs[env_index])
            scaled_actions = agent.policy.scale_action(actions)
            agent.observe_context(obs, scaled_actions, rewards, next_obs, np.flatnonzero(running))
            if not exploring:
                agent.refresh_acting_latent()
            if fine_tune_steps and episode <= fine_tune_after:
                truncated = np.array([info.get("TimeLimit.truncated", False) for info in infos])
                collected += [
                    (obs[i], scaled_actions[i], rewards[i], next_obs[i], dones[i] and not truncated[i])
                    for i in np.flatnonzero(running)
                ]
            running &= ~dones
            obs = new_obs
        if fine_tune_steps and episode == fine_tune_after:
            agent.fine_tune(collected, fine_tune_steps)
    return returns


class EpisodicAgent:
    """The adaptation interface of :class:`MetaRLAlgorithm` for an SB3 model without task inference.

    Episodes run one after another on each sub-env's task, with ``predict(obs, state, episode_start)`` as SB3's
    recurrent policies expect: a plain policy ignores the state, a recurrent one keeps it until the env ends its
    episode. On :class:`~sb3_dtsinfer.envs.RL2Wrapper` an env episode is a trial of several task episodes
    (``info["trial_episode_done"]`` between them), so the hidden state carries over from one task episode to the
    next, as RL^2 is meant to adapt.

    :param model: a trained SB3 model
    """

    uses_task_inference = False

    def __init__(self, model: BaseAlgorithm) -> None:
        self.model = model
        self._n_envs = 1

    @contextmanager
    def separate_task_inference(self) -> Iterator[None]:
        """Nothing to save: the state lives only inside :meth:`run_adaptation_episodes`."""
        yield

    @contextmanager
    def restored_parameters(self) -> Iterator[None]:
        """Nothing to restore: a baseline is not fine-tuned while adapting."""
        yield

    def posterior_means(self) -> np.ndarray:
        """No latent: ``(n_envs, 0)``."""
        return np.zeros((self._n_envs, 0))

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
        """Run ``n_episodes`` task episodes on every sub-env (see :func:`run_posterior_episodes`).

        :param sample_latent: unused (there is no latent)
        :param exploration_episodes: unused (there is no posterior to infer)
        :param fine_tune_steps: must be 0 (a baseline has no fine-tuning here)
        :return: ``(env.num_envs, n_episodes)`` episode returns
        """
        if fine_tune_steps:
            raise ValueError(f"{type(self.model).__name__} does not fine-tune while adapting (fine_tune_steps=0)")
        n_envs = self._n_envs = env.num_envs
        set_tasks(env, tasks)
        returns = np.zeros((n_envs, n_episodes))
        finished = np.zeros(n_envs, dtype=np.int64)
        obs = env.reset()
        state: Any = None
        episode_starts = np.ones(n_envs, dtype=bool)
        while (finished < n_episodes).any():
            actions, state = self.model.predict(obs, state, episode_starts, deterministic)
            obs, rewards, dones, infos = env.step(actions)
            running = np.flatnonzero(finished < n_episodes)
            returns[running, finished[running]] += rewards[running]
            episode_ends = dones | np.array([info.get(TRIAL_EPISODE_DONE, False) for info in infos])
            finished[running] += episode_ends[running]
            episode_starts = dones
        return returns


def adaptation_agent(model: BaseAlgorithm) -> AdaptingAgent:
    """``model`` itself if it adapts by itself (DTSInfer, PEARL), else ``model`` as an :class:`EpisodicAgent`."""
    return model if isinstance(model, AdaptingAgent) else EpisodicAgent(model)
