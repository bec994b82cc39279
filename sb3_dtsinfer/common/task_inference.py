"""The meta-RL machinery shared by off-policy context-based algorithms (DTS-Infer on TD3, PEARL on SAC).

:class:`MetaRLAlgorithm` is a mixin placed before the SB3 algorithm class. It gives the algorithm the small interface
that :class:`~sb3_dtsinfer.common.meta.MetaTaskCallback` and the adaptation code call: feed transitions to the online
posterior, start episodes (a fresh posterior sample), reset to the prior, refresh the ``z_c`` the policy acts on, and
end a task's inner training (meta-parameter blending). The algorithm provides :meth:`meta_networks` and
:meth:`sync_targets`, and its policy ``task_encoder`` and ``set_task_latent`` / ``reset_task_latent``.

Acting ``z_c`` follows posterior sampling (PEARL): at each episode start a noise vector ``eps ~ N(0, I)`` is drawn and
``z_c = mean + std * eps``, where ``(mean, std)`` is the posterior of the context collected so far on the task. With
``context_update="episode"`` the posterior is frozen at the episode start (re-inferred between episodes, as PEARL);
with ``context_update="step"`` it is updated after every transition (the paper's ``z_ct``).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any, TypeVar

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ConvertCallback
from stable_baselines3.common.type_aliases import MaybeCallback
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv
from torch import nn

from sb3_dtsinfer.common.buffers import MultiTaskReplayBuffer, TaskBatch
from sb3_dtsinfer.common.meta import MetaParameters, MetaTaskCallback
from sb3_dtsinfer.common.task_encoder import OnlinePosterior, kl_to_standard_normal
from sb3_dtsinfer.envs.base import Task, canonical_task

CONTEXT_UPDATES = ("episode", "step")
#: What ``learn()`` runs without an argument: the paper's budget.
DEFAULT_TOTAL_TIMESTEPS = 1_000_000
SelfMetaRLAlgorithm = TypeVar("SelfMetaRLAlgorithm", bound="MetaRLAlgorithm")
#: Model attributes that are rebuilt, not saved: the meta-parameters go in the torch state, the rest is transient.
TRANSIENT_META_STATE = (
    "meta_parameters",
    "task_rng",
    "online_posterior",
    "_latent_noise",
    "_episode_mean",
    "_episode_variance",
)


def as_vec_env(env: gym.Env | VecEnv) -> VecEnv:
    """``env`` itself if it is a VecEnv, else ``env`` in a one-env ``DummyVecEnv``."""
    return env if isinstance(env, VecEnv) else DummyVecEnv([lambda: env])


def set_tasks(env: VecEnv, tasks: Sequence[Task | None]) -> None:
    """Schedule ``tasks[i]`` on sub-env ``i`` (effective at its next reset; ``None`` keeps its task)."""
    for env_index, task in enumerate(tasks):
        if task is not None:
            env.env_method("set_task", task, indices=[env_index])


def train_tasks_of(env: VecEnv | None, require: bool) -> list[Task] | None:
    """The training tasks of a vectorised env with the task API, or ``None`` for a single-task env.

    :param env: the (vectorised) training env
    :param require: raise ``ValueError`` when the env has no task API
    """
    if env is None:
        return None
    try:
        tasks = env.get_attr("train_tasks", indices=[0])[0]
    except AttributeError:
        tasks = None
    if tasks is None and require:
        raise ValueError(
            "use_task_inference=True needs a multi-task env with the task API (train_tasks, set_task, info['task']), "
            "such as the sb3_dtsinfer.envs families; pass use_task_inference=False to train on a single-task env"
        )
    return [canonical_task(task) for task in tasks] if tasks is not None else None


class MetaRLAlgorithm:
    """Mixin with the task-inference state of an off-policy meta-RL algorithm (see the module docstring)."""

    policy: Any
    env: VecEnv | None
    n_envs: int
    device: th.device
    replay_buffer: Any
    _last_obs: Any
    _vec_normalize_env: Any

    #: training tasks (``None``: a single-task env without the task API)
    train_tasks: list[Task] | None
    episodes_per_task: int
    context_update: str
    meta_parameters: MetaParameters | None
    task_rng: np.random.Generator

    task_batch_size: int
    context_batch_size: int
    context_capacity: int

    # ----- set-up --------------------------------------------------------------------------------------------------
    @classmethod
    def _policy_and_env(cls, policy: Any, env: Any) -> tuple[Any, Any]:
        """``(policy, env)``, with ``Algo("EnvId-v0")`` read as ``Algo("MlpPolicy", "EnvId-v0")``."""
        if env is None and isinstance(policy, str) and policy not in cls.policy_aliases:  # type: ignore[attr-defined]
            return "MlpPolicy", policy
        return policy, env

    def _check_meta_arguments(
        self,
        episodes_per_task: int,
        context_update: str,
        task_batch_size: int,
        context_batch_size: int,
        context_capacity: int,
        batch_size: int,
    ) -> None:
        """``ValueError`` for meta-RL arguments out of range (before the SB3 base class is built)."""
        if int(episodes_per_task) < 1:
            raise ValueError(f"episodes_per_task must be >= 1, got {episodes_per_task}")
        if context_update not in CONTEXT_UPDATES:
            raise ValueError(f"context_update must be one of {CONTEXT_UPDATES}, got {context_update!r}")
        for name, value in (
            ("task_batch_size", task_batch_size),
            ("context_batch_size", context_batch_size),
            ("context_capacity", context_capacity),
        ):
            if int(value) < 1:
                raise ValueError(f"{name} must be >= 1, got {value}")
        if batch_size < task_batch_size:
            raise ValueError(f"batch_size ({batch_size}) must be >= task_batch_size ({task_batch_size})")

    def _set_meta_arguments(
        self,
        episodes_per_task: int,
        context_update: str,
        task_batch_size: int,
        context_batch_size: int,
        context_capacity: int,
        require_tasks: bool,
    ) -> None:
        """Store the checked meta-RL arguments and read the training tasks of the env (after the SB3 base class)."""
        self.episodes_per_task = int(episodes_per_task)
        self.context_update = context_update
        self.task_batch_size = int(task_batch_size)
        self.context_batch_size = int(context_batch_size)
        self.context_capacity = int(context_capacity)
        self.train_tasks = train_tasks_of(self.env, require=require_tasks)

    def _meta_replay_buffer_kwargs(self) -> dict[str, Any]:
        """The :class:`MultiTaskReplayBuffer` arguments (call in ``_setup_model`` before SB3's)."""
        if self.train_tasks is not None:  # after load() they come back from JSON, with lists for tuples
            self.train_tasks = [canonical_task(task) for task in self.train_tasks]
        self.replay_buffer_class = MultiTaskReplayBuffer
        return {
            **self.replay_buffer_kwargs,
            "tasks": self.train_tasks,
            "context_capacity": self.context_capacity,
            "seed": self.seed,
        }

    def _setup_task_inference(self) -> None:
        """The task schedule's generator and the posteriors at the prior (call in ``_setup_model`` after SB3's)."""
        self.task_rng = np.random.default_rng(self.seed)
        self.reset_task_inference(self.n_envs)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), *TRANSIENT_META_STATE]  # type: ignore[misc]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, tensors = super()._get_torch_save_params()  # type: ignore[misc]
        if self.policy.task_encoder is not None:
            state_dicts.append("policy.task_encoder.optimizer")
        if self.meta_parameters is not None:
            state_dicts.append("meta_parameters")
        return state_dicts, tensors

    @property
    def uses_task_inference(self) -> bool:
        return self.policy.task_encoder is not None

    @property
    def task_latent_dim(self) -> int:
        return self.policy.task_encoder.latent_dim if self.uses_task_inference else 0

    def meta_networks(self) -> dict[str, nn.Module]:
        """The networks whose parameters are blended into meta-parameters (eqs. 5-8)."""
        raise NotImplementedError

    def sync_targets(self) -> None:
        """Copy the online networks into their targets (after loading meta-parameters)."""
        raise NotImplementedError

    def learn(
        self: SelfMetaRLAlgorithm,
        total_timesteps: int = DEFAULT_TOTAL_TIMESTEPS,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfMetaRLAlgorithm:
        """Train for ``total_timesteps`` env steps (default: the paper's 1M); see SB3's ``learn``.

        The task schedule (:class:`MetaTaskCallback`: task switching, meta-blending) is attached in front of
        ``callback``. Each call starts every env on a fresh random training task (running episodes are cut short),
        with the posterior at the prior. ``tb_log_name`` defaults to the class name.
        """
        return super().learn(  # type: ignore[misc]
            total_timesteps,
            callback=self._with_meta_callback(callback),
            log_interval=log_interval,
            tb_log_name=type(self).__name__ if tb_log_name is None else tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def _with_meta_callback(self, callback: MaybeCallback) -> CallbackList:
        if callback is None:
            user: list[BaseCallback] = []
        elif isinstance(callback, list):
            user = list(callback)
        elif isinstance(callback, BaseCallback):
            user = [callback]
        else:
            user = [ConvertCallback(callback)]
        return CallbackList([MetaTaskCallback(), *user])

    # ----- posterior state -----------------------------------------------------------------------------------------
    def reset_task_inference(self, n_envs: int) -> None:
        """Fresh per-env posterior state for ``n_envs`` environments, all at the prior."""
        latent_dim = self.task_latent_dim
        self.online_posterior = OnlinePosterior(n_envs, latent_dim, self.device)
        self._latent_noise = th.zeros(n_envs, latent_dim, device=self.device)
        self._episode_mean = th.zeros(n_envs, latent_dim, device=self.device)
        self._episode_variance = th.ones(n_envs, latent_dim, device=self.device)

    @contextmanager
    def separate_task_inference(self) -> Iterator[None]:
        """Run adaptation inside without touching the posteriors and ``z_c`` of training (restored on exit)."""
        names = ("online_posterior", "_latent_noise", "_episode_mean", "_episode_variance")
        saved = {name: getattr(self, name, None) for name in names}
        task_latent = self.policy.task_latent
        try:
            yield
        finally:
            for name, value in saved.items():
                setattr(self, name, value)
            self.policy.task_latent = task_latent

    def reset_posterior(self, env_indices: Sequence[int] | np.ndarray | None = None) -> None:
        """Forget the context of the given environments (all by default)."""
        if self.uses_task_inference:
            self.online_posterior.reset(None if env_indices is None else th.as_tensor(np.asarray(env_indices)))

    def reset_task(self) -> None:
        """Back to the prior: forget every context and let ``predict()`` act on the prior mean."""
        self.reset_posterior()
        self.policy.reset_task_latent()

    def visit_phase(self, visit_episode: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """How the training episodes of a task visit collect data, by their index inside the visit.

        :param visit_episode: index of each running episode inside its task visit (0 .. ``episodes_per_task - 1``)
        :return: ``(acts_on_prior, collects_context)``: whether the episode acts on a prior sample (instead of the
            posterior of the visit's context so far), and whether its transitions enter the context buffer and the
            posterior. DTS-Infer: every episode acts on the posterior and collects context
        """
        return np.zeros(len(visit_episode), dtype=bool), np.ones(len(visit_episode), dtype=bool)

    def start_episodes(
        self,
        env_indices: Sequence[int] | np.ndarray,
        sample_latent: bool = True,
        from_prior: np.ndarray | None = None,
    ) -> None:
        """New episodes: freeze the posterior they start from and draw their posterior-sampling noise.

        :param env_indices: the environments whose episode starts
        :param sample_latent: act on ``mean + std * eps`` (posterior sampling); ``False``: on the posterior mean
        :param from_prior: per environment of ``env_indices``, act on the prior instead (default: none)
        """
        if not self.uses_task_inference:
            return
        index = th.as_tensor(np.asarray(env_indices), dtype=th.long, device=self.device)
        mean, variance = self.online_posterior.distribution()
        mean, variance = mean[index], variance[index]
        if from_prior is not None:
            prior = th.as_tensor(np.asarray(from_prior), dtype=th.bool, device=self.device).unsqueeze(-1)
            mean, variance = mean.masked_fill(prior, 0.0), variance.masked_fill(prior, 1.0)
        self._episode_mean[index] = mean
        self._episode_variance[index] = variance
        noise = th.randn(len(index), self.task_latent_dim, device=self.device)
        self._latent_noise[index] = noise if sample_latent else th.zeros_like(noise)

    def update_acting_latent(self) -> None:
        """Set the policy's ``z_c``: ``mean + std * eps`` of the episode's (or the running) posterior."""
        if not self.uses_task_inference:
            return
        if self.context_update == "step":
            mean, variance = self.online_posterior.distribution()
        else:
            mean, variance = self._episode_mean, self._episode_variance
        self.policy.set_task_latent(mean + variance.sqrt() * self._latent_noise)

    def posterior(self) -> tuple[th.Tensor, th.Tensor]:
        """Mean and variance of each environment's current posterior ``q(z_c | c)``."""
        return self.online_posterior.distribution()

    @th.no_grad()
    def observe_transitions(
        self,
        actions: np.ndarray,
        new_obs: np.ndarray,
        rewards: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
        env_mask: np.ndarray | None = None,
    ) -> None:
        """Multiply the factors of the transitions ``(self._last_obs, actions, rewards, next obs)`` into the posteriors.

        ``actions`` are the buffer (scaled) actions; the next observation of an ended episode is its terminal one.

        :param env_mask: the environments whose transitions count (default: all)
        """
        if not self.uses_task_inference or (env_mask is not None and not env_mask.any()):
            return
        next_obs = np.array(new_obs, dtype=np.float32, copy=True)
        for env_index in np.flatnonzero(dones):
            terminal = infos[env_index].get("terminal_observation")
            if terminal is not None:
                next_obs[env_index] = (
                    self._vec_normalize_env.normalize_obs(terminal) if self._vec_normalize_env is not None else terminal
                )
        rows = self.context_rows(self._last_obs, actions, rewards, next_obs)
        if env_mask is None or env_mask.all():
            self.observe_context(rows)
        else:
            selected = th.as_tensor(np.flatnonzero(env_mask), device=self.device)
            self.observe_context(rows[selected], selected)

    def context_rows(self, obs: Any, actions: Any, rewards: Any, next_obs: Any) -> th.Tensor:
        """Context transitions ``[s, a, r, s']`` as one ``(n, context_dim)`` float tensor."""
        parts = [obs, actions, rewards, next_obs]
        n_rows = len(parts[0])
        tensors = [
            th.as_tensor(np.asarray(part), dtype=th.float32, device=self.device).reshape(n_rows, -1) for part in parts
        ]
        return th.cat(tensors, dim=1)

    @th.no_grad()
    def observe_context(self, rows: th.Tensor, env_indices: th.Tensor | None = None) -> None:
        """Multiply the factors of context ``rows`` (one per selected environment) into their posteriors."""
        self.online_posterior.add(*self.policy.task_encoder(rows), env_indices)

    # ----- training batches ----------------------------------------------------------------------------------------
    def infer_batch_task_latent(self, task_ids: np.ndarray) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """Eq. (1): ``z_c ~ q(z_c | c)`` per task from a context batch of its buffer ``B_C``, with the KL and std.

        With ``context_update="step"`` each task's context keeps a uniformly random number (0 to
        ``context_batch_size``) of its transitions, so the critic learns from the posteriors seen inside an episode.

        :return: ``(z_c, mean KL to the prior, mean posterior std)``; ``z_c`` is ``(n_tasks, z_c_dim)``, with the
            gradient into the encoder
        """
        n_tasks = len(task_ids)
        if not self.uses_task_inference:
            empty = th.zeros(n_tasks, 0, device=self.device)
            return empty, th.zeros((), device=self.device), th.zeros((), device=self.device)
        context = self.replay_buffer.sample_context(task_ids, self.context_batch_size, self._vec_normalize_env)
        rows = self.context_rows_from_batch(context)
        mask = None
        if self.context_update == "step":
            sizes = th.randint(0, self.context_batch_size + 1, (n_tasks, 1), device=self.device)
            mask = (th.arange(self.context_batch_size, device=self.device) < sizes).float()
        mean, variance = self.policy.task_encoder.posterior(rows, mask)
        z_c = mean + variance.sqrt() * th.randn_like(mean)
        return z_c, kl_to_standard_normal(mean, variance).mean(), variance.sqrt().mean()

    @staticmethod
    def context_rows_from_batch(batch: TaskBatch) -> th.Tensor:
        """``[s, a, r, s']`` rows of a per-task batch: ``(n_tasks, n, context_dim)``."""
        return th.cat([batch.observations, batch.actions, batch.rewards.unsqueeze(-1), batch.next_observations], dim=-1)

    def sample_meta_batch(self, batch_size: int) -> tuple[np.ndarray, int, TaskBatch]:
        """A meta-batch: ``task_batch_size`` tasks (at most ``batch_size``) with ``batch_size // n_tasks`` RL
        transitions each.

        :return: ``(task_ids, per_task, batch)``
        """
        n_tasks = min(self.task_batch_size, batch_size)
        per_task = batch_size // n_tasks
        task_ids = self.replay_buffer.sample_tasks(n_tasks)
        return task_ids, per_task, self.replay_buffer.sample_task_batch(task_ids, per_task, self._vec_normalize_env)

    # ----- adaptation (meta-test) ----------------------------------------------------------------------------------
    def run_adaptation_episodes(
        self,
        env: VecEnv,
        tasks: Sequence[Task | None],
        n_episodes: int,
        deterministic: bool,
        sample_latent: bool,
    ) -> np.ndarray:
        """Run ``n_episodes`` episodes on every sub-env from the prior, feeding every transition to its posterior.

        The posterior is updated after every step with ``context_update="step"``, else between episodes. Each episode
        acts on ``mean + std * eps`` (``sample_latent``, one ``eps`` per episode, PEARL's posterior sampling) or on
        the mean. The posteriors are left in the model (:meth:`posterior`).

        :param env: the VecEnv to run
        :param tasks: one task per sub-env (``len(tasks) <= env.num_envs``, missing or ``None``: keep its task)
        :param n_episodes: episodes per sub-env
        :param deterministic: deterministic actions
        :param sample_latent: act on posterior samples instead of the posterior mean
        :return: ``(env.num_envs, n_episodes)`` episode returns
        """
        n_envs = env.num_envs
        set_tasks(env, tasks)
        self.reset_task_inference(n_envs)
        returns = np.zeros((n_envs, n_episodes))
        for episode in range(n_episodes):
            obs = env.reset()
            self.start_episodes(np.arange(n_envs), sample_latent=sample_latent)
            self.update_acting_latent()
            running = np.ones(n_envs, dtype=bool)
            while running.any():
                actions, _ = self.predict(obs, deterministic=deterministic)  # type: ignore[attr-defined]
                new_obs, rewards, dones, infos = env.step(actions)
                returns[running, episode] += rewards[running]
                if self.uses_task_inference:
                    self._observe_adaptation_step(obs, actions, rewards, new_obs, dones, infos, running)
                running &= ~dones
                obs = new_obs
        return returns

    def _observe_adaptation_step(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        new_obs: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
        running: np.ndarray,
    ) -> None:
        """Add the transitions of the still-running sub-envs to their posteriors and refresh the acting ``z_c``."""
        next_obs = np.array(new_obs, copy=True)
        for env_index in np.flatnonzero(dones):
            next_obs[env_index] = infos[env_index].get("terminal_observation", next_obs[env_index])
        rows = self.context_rows(obs, self.policy.scale_action(actions), rewards, next_obs)
        active = th.as_tensor(np.flatnonzero(running), device=self.device)
        self.observe_context(rows[active], active)
        self.update_acting_latent()

    def adapt(
        self,
        env: gym.Env | VecEnv,
        n_episodes: int = 2,
        task: Task | None = None,
        deterministic: bool = False,
        sample_latent: bool = True,
    ) -> np.ndarray:
        """Adapt to a task: run episodes on it from the prior, keep all their transitions as context.

        Afterwards ``predict()`` acts on the mean of the posterior over every collected transition (of all sub-envs
        of a VecEnv) until :meth:`reset_task` or the next ``learn()``. Works on a freshly loaded model.

        :param env: a plain env or a VecEnv with the task API (wrappers such as the noise models are fine)
        :param n_episodes: episodes to run, one after another, with the posterior carried over
        :param task: the task to adapt to (default: the env's current task)
        :param deterministic: deterministic actions while adapting
        :param sample_latent: explore by posterior sampling (PEARL: ``z_c = mean + std * eps``, a fresh ``eps`` per
            episode, the first episode on a prior sample); ``False``: act on the posterior mean. From the fixed start
            state of PointNav the prior mean gives the same first trajectory for every task, which may leave the
            task ambiguous
        :return: ``(n_episodes,)`` episode returns (averaged over the sub-envs of a VecEnv)
        """
        if n_episodes < 1:
            raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
        vec_env = as_vec_env(env)
        returns = self.run_adaptation_episodes(
            vec_env, [task] * vec_env.num_envs, n_episodes, deterministic, sample_latent
        )
        if self.uses_task_inference:
            self.online_posterior = self.online_posterior.combined()
            self.policy.set_task_latent(self.online_posterior.distribution()[0])
        return returns.mean(axis=0)

    # ----- outer loop ----------------------------------------------------------------------------------------------
    def restart_episodes(self) -> None:
        """Reset the training env (scheduled tasks take effect) and SB3's record of the last observation."""
        assert self.env is not None
        self._last_obs = self.env.reset()
        self._last_episode_starts = np.ones((self.env.num_envs,), dtype=bool)
        if self._vec_normalize_env is not None:
            self._last_original_obs = self._vec_normalize_env.get_original_obs()

    def end_task_training(self) -> None:
        """A task's inner training is over: record its parameters, blend (eqs. 5-8), start the next from the blend."""
        if self.meta_parameters is None:
            return
        networks = self.meta_networks()
        self.meta_parameters.record_task(networks)
        self.meta_parameters.blend()
        self.meta_parameters.load_into(networks)
        self.sync_targets()
