"""Meta-test adaptation: run episodes on a task, accumulate them as context, act on the posterior.

:func:`evaluate_adaptation` follows PEARL's evaluation protocol: for each task, start from the prior, run
``n_episodes`` episodes one after another on that task, and update the posterior from every collected transition,
between episodes (``context_update="episode"``) or after every step (``"step"``), as the model does in training.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from sb3_dtsinfer.common.task_inference import MetaRLAlgorithm
from sb3_dtsinfer.envs.base import Task


@dataclass
class AdaptationResult:
    """Returns of :func:`evaluate_adaptation`.

    :ivar returns: ``(n_tasks, n_episodes)`` episode returns, averaged over repeats
    :ivar tasks: the evaluated tasks, in row order
    :ivar all_returns: ``(n_repeats, n_tasks, n_episodes)`` before averaging
    :ivar latents: ``(n_repeats, n_tasks, z_c_dim)`` posterior means after the last episode
    """

    returns: np.ndarray
    tasks: list[Task]
    all_returns: np.ndarray
    latents: np.ndarray = field(repr=False)

    @property
    def mean(self) -> np.ndarray:
        """Mean return per episode index (over tasks)."""
        return self.returns.mean(axis=0)

    @property
    def std(self) -> np.ndarray:
        """Standard deviation of the return per episode index (over tasks)."""
        return self.returns.std(axis=0)

    def summary(self) -> dict[str, list[float]]:
        """``{"mean": [...], "std": [...]}`` per episode index."""
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}


def _as_vec_env(env: gym.Env | VecEnv) -> VecEnv:
    return env if isinstance(env, VecEnv) else DummyVecEnv([lambda: env])


def _run_episodes_on_tasks(
    model: MetaRLAlgorithm,
    env: VecEnv,
    tasks: list[Task | None],
    n_episodes: int,
    deterministic: bool,
    sample_latent: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """Adapt on ``tasks`` in parallel (one per sub-env, ``len(tasks) <= env.num_envs``); returns and final latents."""
    n_envs = env.num_envs
    for env_index, task in enumerate(tasks):
        if task is not None:
            env.env_method("set_task", task, indices=[env_index])
    model.reset_task_inference(n_envs)
    returns = np.zeros((n_envs, n_episodes))
    for episode in range(n_episodes):
        obs = env.reset()
        model.start_episodes(np.arange(n_envs), sample_latent=sample_latent)
        model.update_acting_latent()
        running = np.ones(n_envs, dtype=bool)
        while running.any():
            actions, _ = model.predict(obs, deterministic=deterministic)
            new_obs, rewards, dones, infos = env.step(actions)
            returns[running, episode] += rewards[running]
            if model.uses_task_inference:
                next_obs = np.array(new_obs, copy=True)
                for env_index in np.flatnonzero(dones):
                    next_obs[env_index] = infos[env_index].get("terminal_observation", next_obs[env_index])
                rows = model.context_rows(obs, model.policy.scale_action(actions), rewards, next_obs)
                active = th.as_tensor(np.flatnonzero(running), device=model.device)
                model.observe_context(rows[active], active)
                model.update_acting_latent()
            running &= ~dones
            obs = new_obs
    mean = model.posterior()[0].cpu().numpy() if model.uses_task_inference else np.zeros((n_envs, 0))
    return returns[: len(tasks)], mean[: len(tasks)]


def evaluate_adaptation(
    model: MetaRLAlgorithm,
    env: gym.Env | VecEnv,
    n_episodes: int = 3,
    tasks: list[Task] | None = None,
    deterministic: bool = True,
    n_repeats: int = 1,
    sample_latent: bool = True,
) -> AdaptationResult:
    """Meta-test returns by episode index on each task, starting from the prior (PEARL's protocol).

    :param model: a trained (or loaded) meta-RL model
    :param env: a plain env or a VecEnv (wrappers such as the noise models are fine); sub-envs run tasks in parallel
    :param n_episodes: episodes per task, run one after another with the posterior carried over
    :param tasks: the tasks (default: the env's ``test_tasks``)
    :param deterministic: deterministic actions
    :param n_repeats: repetitions of the whole protocol (returns are averaged)
    :param sample_latent: act on a posterior sample ``z_c = mean + std * eps`` (one ``eps`` per episode, PEARL's
        posterior sampling); ``False``: on the posterior mean
    :return: an :class:`AdaptationResult`; the model's own posteriors and ``z_c`` are left as they were
    """
    if n_episodes < 1 or n_repeats < 1:
        raise ValueError(f"n_episodes and n_repeats must be >= 1, got {n_episodes} and {n_repeats}")
    vec_env = _as_vec_env(env)
    if tasks is None:
        tasks = vec_env.get_attr("test_tasks", indices=[0])[0]
    tasks = [dict(task) for task in tasks]
    n_envs = vec_env.num_envs
    all_returns, latents = [], []
    with model.separate_task_inference():
        for _ in range(n_repeats):
            repeat_returns, repeat_latents = [], []
            for start in range(0, len(tasks), n_envs):
                group: list[Task | None] = list(tasks[start : start + n_envs])
                returns, latent = _run_episodes_on_tasks(
                    model, vec_env, group, n_episodes, deterministic, sample_latent
                )
                repeat_returns.append(returns)
                repeat_latents.append(latent)
            all_returns.append(np.concatenate(repeat_returns))
            latents.append(np.concatenate(repeat_latents))
    stacked = np.stack(all_returns)
    return AdaptationResult(stacked.mean(axis=0), tasks, stacked, np.stack(latents))


def task_readout_r2(latents: np.ndarray, task_arrays: np.ndarray, n_neighbors: int = 3) -> float:
    """How well the task can be read back from ``z_c``: leave-one-out R^2 of a nearest-neighbour read-out.

    Each task's parameters are predicted as the mean of those of the ``n_neighbors`` tasks whose latents are nearest
    to its own. Unlike a linear fit it makes no assumption on how the encoder lays the tasks out (learned codes are
    often curved: on PointNav they carry ``|goal|^2`` as well as the goal), and it cannot overfit few tasks.

    :param latents: ``(n_tasks, z_c_dim)`` posterior means
    :param task_arrays: ``(n_tasks, task_dim)`` task parameters
    :param n_neighbors: neighbours averaged per prediction (``< n_tasks``)
    :return: ``1 - SSE / SST`` over the held-out predictions (1: perfect, <= 0: no information)
    """
    latents = np.asarray(latents, dtype=np.float64)
    task_arrays = np.asarray(task_arrays, dtype=np.float64)
    if not 1 <= n_neighbors < len(latents):
        raise ValueError(f"n_neighbors must be in [1, n_tasks - 1] = [1, {len(latents) - 1}], got {n_neighbors}")
    distances = np.square(latents[:, None, :] - latents[None, :, :]).sum(axis=-1)
    np.fill_diagonal(distances, np.inf)
    neighbours = np.argsort(distances, axis=1)[:, :n_neighbors]
    predictions = task_arrays[neighbours].mean(axis=1)
    residual = np.sum((task_arrays - predictions) ** 2)
    total = np.sum((task_arrays - task_arrays.mean(axis=0)) ** 2)
    return float(1.0 - residual / total)
