"""The base of the off-policy context-based meta-RL algorithms (DTS-Infer on TD3, PEARL on SAC).

:class:`MetaRLAlgorithm` is placed before the SB3 algorithm class (``class DTSInfer(MetaRLAlgorithm, TD3)``). It
owns what both algorithms share, in a fixed order, so that a subclass only fills small hooks:

- construction: ``Algo("EnvId-v0")``, the shared meta-RL arguments checked once, the env's spaces checked, the
  per-task :class:`~sb3_dtsinfer.common.buffers.MultiTaskReplayBuffer`, the training tasks read from the env;
- ``_setup_model``: independent random streams for the buffer and the :class:`TaskSchedule`, the subclass's
  ``_before_networks`` / ``_after_networks`` hooks around SB3's, and the acting :class:`TaskPosterior`;
- ``learn()`` with the task schedule (:class:`MetaTaskCallback`) in front of the user's callbacks;
- acting: the posterior glue the schedule and adaptation call (:class:`TaskInferenceAgent`);
- training: meta-batch sampling, ``z_c`` of each task's context (eq. 1) and the joint critic-plus-encoder step;
- meta-test fine-tuning from the meta-parameters.

The module is longer than the project's ~350-line guide on purpose: it is the one class that both algorithms'
shared state lives in; splitting it would bring back mixins that a subclass must combine in a fixed order.
"""

from __future__ import annotations

import copy
import functools
import io
import pathlib
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager, nullcontext
from typing import Any, TypeVar

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ConvertCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.save_util import load_from_pkl, load_from_zip_file
from stable_baselines3.common.type_aliases import MaybeCallback
from stable_baselines3.common.vec_env import VecEnv

from sb3_dtsinfer.common.adaptation import run_posterior_episodes
from sb3_dtsinfer.common.buffers import MultiTaskReplayBuffer, TaskBatch
from sb3_dtsinfer.common.checks import check_finite, check_non_negative, check_positive
from sb3_dtsinfer.common.env_utils import (
    as_vec_env,
    check_flat_box,
    check_same_task_family,
    episode_length_of,
    train_tasks_of,
)
from sb3_dtsinfer.common.posterior import CONTEXT_UPDATES, TaskPosterior
from sb3_dtsinfer.common.schedule import MetaTaskCallback, TaskSchedule
from sb3_dtsinfer.common.task_encoder import LatentGaussian, context_rows
from sb3_dtsinfer.common.updates import clip_gradients
from sb3_dtsinfer.envs.base import Task, canonical_task

#: What ``learn()`` runs without an argument: the paper's budget.
DEFAULT_TOTAL_TIMESTEPS = 1_000_000
#: Episode length assumed for ``context_capacity`` when the env has no time limit.
DEFAULT_EPISODE_LENGTH = 200
#: How training draws each task's context: ``"visit"`` like acting (see ``sample_batch_posterior``), ``"uniform"``
#: ``context_batch_size`` transitions of the task's context buffer with replacement (PEARL's reference).
CONTEXT_SAMPLINGS = ("visit", "uniform")
#: Which tasks a gradient step trains on: ``"multitask"`` random tasks with data, ``"paper"`` the tasks being
#: visited (Algorithm 1's inner loop on ``B_Tj`` of the visited task).
INNER_LOOPS = ("multitask", "paper")
#: Arithmetic of the gradient steps: ``"float32"``, or ``"bf16"``: bfloat16 autocast (matrix products in bfloat16;
#: parameters, optimizer states, losses and the posteriors' algebra in float32).
PRECISIONS = ("float32", "bf16")
SelfMetaRLAlgorithm = TypeVar("SelfMetaRLAlgorithm", bound="MetaRLAlgorithm")


def check_meta_arguments(
    episodes_per_task: int,
    context_update: str,
    task_batch_size: int,
    context_batch_size: int,
    context_capacity: int | None,
    batch_size: int,
    context_sampling: str = "uniform",
    inner_loop: str = "multitask",
    test_context_update: str | None = None,
) -> None:
    """``ValueError`` for shared meta-RL arguments out of range."""
    for name, value, allowed in (
        ("context_update", context_update, CONTEXT_UPDATES),
        ("test_context_update", test_context_update, (None, *CONTEXT_UPDATES)),
        ("context_sampling", context_sampling, CONTEXT_SAMPLINGS),
        ("inner_loop", inner_loop, INNER_LOOPS),
    ):
        if value not in allowed:
            raise ValueError(f"{name} must be one of {allowed}, got {value!r}")
    if inner_loop == "paper" and context_sampling != "visit":
        raise ValueError("inner_loop='paper' needs context_sampling='visit' (a visit's context starts empty)")
    for name, value in (
        ("episodes_per_task", episodes_per_task),
        ("task_batch_size", task_batch_size),
        ("context_batch_size", context_batch_size),
        ("context_capacity", 1 if context_capacity is None else context_capacity),
    ):
        if int(value) < 1:
            raise ValueError(f"{name} must be >= 1, got {value}")
    if batch_size < task_batch_size:
        raise ValueError(f"batch_size ({batch_size}) must be >= task_batch_size ({task_batch_size})")


def check_precision(precision: str) -> None:
    """``ValueError`` unless ``precision`` is one of :data:`PRECISIONS`."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")


def cpu_multiplies_bf16_natively() -> bool:
    """Whether oneDNN multiplies bfloat16 matrices on this CPU (AVX-512 BF16 or AMX). Without it torch falls back to a
    reference kernel: 1.6-15 GFLOP/s against 19-80 in float32 on an AVX2-only AMD EPYC (``docs/throughput.md``)."""
    return bool(th.ops.mkldnn._is_mkldnn_bf16_supported())


def warn_if_slow_precision(precision: str, device: th.device) -> None:
    """``UserWarning`` for ``precision="bf16"`` on a CPU without native bfloat16 products."""
    if precision == "bf16" and device.type == "cpu" and not cpu_multiplies_bf16_natively():
        warnings.warn(
            'precision="bf16" on a CPU without oneDNN bfloat16 support (AVX-512 BF16 or AMX): the bfloat16 products '
            'fall back to a reference kernel, many times slower than float32; use precision="float32" here',
            UserWarning,
            stacklevel=2,
        )


def check_max_grad_norm(max_grad_norm: float | None) -> None:
    """``ValueError`` unless ``max_grad_norm`` is ``None`` or a finite number ``> 0``."""
    if max_grad_norm is not None:
        check_positive("max_grad_norm", max_grad_norm)


def in_train_precision(train: Callable[..., None]) -> Callable[..., None]:
    """Run an algorithm's ``train`` inside its :meth:`MetaRLAlgorithm.train_precision` context."""

    @functools.wraps(train)
    def train_in_precision(self: MetaRLAlgorithm, *args: Any, **kwargs: Any) -> None:
        with self.train_precision():
            train(self, *args, **kwargs)

    return train_in_precision


def check_saved_model(
    cls: type, path: str | pathlib.Path | io.BufferedIOBase, env: Any, custom_objects: dict[str, Any] | None
) -> None:
    """``ValueError`` unless the zip at ``path`` holds a model of ``cls`` (its policy class a subclass of
    ``cls.policy_aliases["MlpPolicy"]``, its training tasks saved) trained on ``env``'s task family; a file object is
    rewound for the load that follows."""
    data, _, _ = load_from_zip_file(path, device="cpu", custom_objects=custom_objects)
    expected = cls.policy_aliases["MlpPolicy"]
    saved = (data or {}).get("policy_class")
    if not (isinstance(saved, type) and issubclass(saved, expected)) or "train_tasks" not in (data or {}):
        name = saved.__name__ if isinstance(saved, type) else repr(saved)
        raise ValueError(
            f"{path} was not saved by {cls.__name__}: its policy class is {name}, {cls.__name__} needs a "
            f"{expected.__name__}; load it with the algorithm that saved it"
        )
    if env is not None:
        check_same_task_family((data or {}).get("train_tasks"), train_tasks_of(as_vec_env(env), require=False))
    if isinstance(path, io.BufferedIOBase):
        path.seek(0)


def policy_and_env(policy: Any, env: Any, policy_aliases: dict[str, Any]) -> tuple[Any, Any]:
    """``Algo("EnvId-v0")`` and ``Algo(env)`` mean ``Algo("MlpPolicy", env)``."""
    if env is None and (
        (isinstance(policy, str) and policy not in policy_aliases) or isinstance(policy, gym.Env | VecEnv)
    ):
        return "MlpPolicy", policy
    return policy, env


class MetaRLAlgorithm:
    """Shared meta-RL machinery of an SB3 off-policy algorithm (see the module docstring).

    :param policy: the policy (or an env id: then ``"MlpPolicy"`` and that env)
    :param env: the training env, an env id, or ``None``
    :param episodes_per_task: episodes of one visit to a training task
    :param context_update: ``"episode"`` or ``"step"`` (see :class:`TaskPosterior`): how the posterior is updated
        while training collects data, and so which context sizes training draws (:meth:`acting_context_sizes`)
    :param test_context_update: how it is updated at meta-test (:meth:`adapt`, ``evaluate_adaptation``,
        ``MetaEvalCallback``); ``None``: as ``context_update``
    :param task_batch_size: tasks per gradient step
    :param context_batch_size: context transitions per task per gradient step
    :param context_capacity: transitions kept per task in the context buffer ``B_C`` (``None``: a whole visit,
        ``episodes_per_task`` times the env's episode length)
    :param context_sampling: how training draws each task's context (:data:`CONTEXT_SAMPLINGS`)
    :param inner_loop: which tasks a gradient step trains on (:data:`INNER_LOOPS`)
    :param require_tasks: ``ValueError`` unless the env has the task API
    :param replay_buffer_class: must be ``None`` or :class:`MultiTaskReplayBuffer`
    :param precision: arithmetic of the gradient steps (:data:`PRECISIONS`)
    :param max_grad_norm: clip the joint gradient norm of each optimizer step to this (``None``: no clipping)
    :param _init_setup_model: build the networks now
    :param algorithm_kwargs: the SB3 algorithm's own arguments
    """

    policy: Any
    env: VecEnv | None
    n_envs: int
    seed: int | None
    device: th.device
    replay_buffer: MultiTaskReplayBuffer
    replay_buffer_kwargs: dict[str, Any]
    _last_obs: Any
    _vec_normalize_env: Any
    policy_aliases: dict[str, Any]
    #: whether ``batch_size`` counts RL transitions per task of the meta-batch (PEARL) instead of in all
    batch_size_per_task: bool = False
    #: class default for models saved before the option existed (``load`` sets the saved value)
    test_context_update: str | None = None
    #: class default for models saved before the option existed
    max_grad_norm: float | None = None

    def __init__(
        self,
        policy: Any,
        env: Any,
        *,
        episodes_per_task: int,
        context_update: str,
        task_batch_size: int,
        context_batch_size: int,
        context_capacity: int | None,
        require_tasks: bool,
        context_sampling: str = "uniform",
        inner_loop: str = "multitask",
        test_context_update: str | None = None,
        replay_buffer_class: type | None = None,
        precision: str = "float32",
        max_grad_norm: float | None = None,
        _init_setup_model: bool = True,
        **algorithm_kwargs: Any,
    ) -> None:
        policy, env = policy_and_env(policy, env, self.policy_aliases)
        check_precision(precision)
        check_max_grad_norm(max_grad_norm)
        name = type(self).__name__
        if replay_buffer_class not in (None, MultiTaskReplayBuffer):
            raise ValueError(f"{name} needs MultiTaskReplayBuffer (per-task buffers), got {replay_buffer_class}")
        check_meta_arguments(
            episodes_per_task,
            context_update,
            task_batch_size,
            context_batch_size,
            context_capacity,
            algorithm_kwargs.get("batch_size", 256) * (task_batch_size if self.batch_size_per_task else 1),
            context_sampling,
            inner_loop,
            test_context_update,
        )
        env = maybe_make_env(env, algorithm_kwargs.get("verbose", 0))
        if env is not None:
            check_flat_box(env.observation_space, name)
            check_flat_box(env.action_space, name, "action")
        super().__init__(  # type: ignore[call-arg]
            policy, env, replay_buffer_class=MultiTaskReplayBuffer, _init_setup_model=False, **algorithm_kwargs
        )
        self.episodes_per_task = int(episodes_per_task)
        self.context_update = context_update
        self.test_context_update = test_context_update
        self.task_batch_size = int(task_batch_size)
        self.context_batch_size = int(context_batch_size)
        self.context_sampling = context_sampling
        self.inner_loop = inner_loop
        self.precision = precision
        self.max_grad_norm = None if max_grad_norm is None else float(max_grad_norm)
        self.episode_length = episode_length_of(self.env) or DEFAULT_EPISODE_LENGTH
        self.context_capacity = int(context_capacity or self.episodes_per_task * self.episode_length)
        #: training tasks (``None``: a single-task env without the task API)
        self.train_tasks: list[Task] | None = train_tasks_of(self.env, require=require_tasks)
        self._check_buffer_size()
        if _init_setup_model:
            self._setup_model()

    # ----- set-up --------------------------------------------------------------------------------------------------
    def _check_arguments(self) -> None:
        """The constructor's checks on the current attributes: ``_setup_model`` runs them, so that ``load(...,
        **overrides)`` (and the Zoo's ``-i``) cannot set values the constructor refuses."""
        check_meta_arguments(
            self.episodes_per_task,
            self.context_update,
            self.task_batch_size,
            self.context_batch_size,
            self.context_capacity,
            self.batch_size * (self.task_batch_size if self.batch_size_per_task else 1),  # type: ignore[attr-defined]
            self.context_sampling,
            self.inner_loop,
            self.test_context_update,
        )
        for name in ("tau", "gamma"):
            value = check_finite(name, getattr(self, name))
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must lie in [0, 1], got {value}")
        if not callable(self.learning_rate):  # type: ignore[attr-defined]
            check_non_negative("learning_rate", self.learning_rate)  # type: ignore[attr-defined] (0: the Zoo's enjoy)
        check_precision(self.precision)
        warn_if_slow_precision(self.precision, self.device)
        check_max_grad_norm(self.max_grad_norm)

    def train_precision(self) -> AbstractContextManager:
        """The context of the gradient steps: nothing in float32, bfloat16 autocast with ``precision="bf16"``."""
        if self.precision == "bf16":
            return th.autocast(device_type=self.device.type, dtype=th.bfloat16)
        return nullcontext()

    def _check_buffer_size(self) -> None:
        """``ValueError`` unless every task's share of ``buffer_size`` holds one task's share of a batch (checked by
        the constructor and ``learn()``: a model loaded only to act may have a tiny buffer)."""
        n_tasks = len(self.train_tasks) if self.train_tasks else 1
        batch_size = self.batch_size  # type: ignore[attr-defined]
        per_task_batch = batch_size if self.batch_size_per_task else max(batch_size // self.task_batch_size, 1)
        if int(self.buffer_size) // n_tasks < per_task_batch:  # type: ignore[attr-defined]
            raise ValueError(
                f"buffer_size {self.buffer_size} split over {n_tasks} training tasks leaves "  # type: ignore[attr-defined]
                f"{int(self.buffer_size) // n_tasks} transitions per task, fewer than the {per_task_batch} that a "  # type: ignore[attr-defined]
                f"gradient step samples from each: raise buffer_size to at least {n_tasks * per_task_batch}"
            )

    def _setup_model(self) -> None:
        self._check_arguments()
        if self.train_tasks is not None:  # after load() they come back from JSON, with lists for tuples
            self.train_tasks = [canonical_task(task) for task in self.train_tasks]
        # independent streams: the buffer's is spawned from the seed; the schedule's is default_rng(seed) itself, the
        # stream with which every learning test and benchmark so far was measured (see docs/pointnav_investigation.md:
        # short PointNav runs diverge in about half of the seeds with other schedule streams)
        buffer_seed, schedule_seed = np.random.SeedSequence(self.seed).spawn(1)[0], self.seed
        self.replay_buffer_kwargs = {
            **self.replay_buffer_kwargs,
            "tasks": self.train_tasks,
            "context_capacity": self.context_capacity,
            "seed": buffer_seed,
        }
        self._before_networks()
        super()._setup_model()  # type: ignore[misc]
        self._after_networks()
        if getattr(self, "task_schedule", None) is None:  # load() restores the saved schedule and its generator
            n_tasks = len(self.train_tasks) if self.train_tasks else 1
            self.task_schedule = TaskSchedule(
                n_tasks, self.episodes_per_task, schedule_seed, initial_episodes=self.initial_sweep_episodes()
            )
        self.task_posterior = TaskPosterior(self.n_envs, self.z_c_dim, self.context_update, self.device)

    def initial_sweep_episodes(self) -> int:
        """Episodes per task of the schedule's initial sweep over every training task (default 0: no sweep)."""
        return 0

    def _before_networks(self) -> None:
        """Hook: adjust the policy kwargs (or anything SB3's ``_setup_model`` reads) before the networks exist."""

    def _after_networks(self) -> None:
        """Hook: build what needs the networks (DTS-Infer: its meta-parameters)."""

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "task_posterior"]  # type: ignore[misc]

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfMetaRLAlgorithm],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: Any = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfMetaRLAlgorithm:
        """SB3's ``load``, after :func:`check_saved_model`; ``kwargs`` pass the constructor's checks (see
        :meth:`_check_arguments`)."""
        check_saved_model(cls, path, env, custom_objects)
        return super().load(  # type: ignore[misc]
            path, env, device, custom_objects, print_system_info, force_reset, **kwargs
        )

    def load_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase, truncate_last_traj: bool = True) -> None:
        """Load a replay buffer saved by ``save_replay_buffer``: ``ValueError`` (and the current buffer kept) unless it
        is a :class:`MultiTaskReplayBuffer` of this model's training tasks and spaces.

        :param path: the pickle file
        :param truncate_last_traj: unused (SB3's, for HER buffers)
        """
        buffer = load_from_pkl(path, self.verbose)  # type: ignore[attr-defined]
        if not isinstance(buffer, MultiTaskReplayBuffer):
            raise ValueError(f"{path} holds a {type(buffer).__name__}, not a MultiTaskReplayBuffer")
        mismatches = [
            name
            for name, saved, own in (
                ("observation space", buffer.observation_space, self.observation_space),  # type: ignore[attr-defined]
                ("action space", buffer.action_space, self.action_space),  # type: ignore[attr-defined]
                ("training tasks", [canonical_task(t) for t in buffer.task_index.tasks], self.train_tasks or []),
            )
            if saved != own
        ]
        if mismatches:
            raise ValueError(
                f"The replay buffer at {path} was saved for another model: its {', '.join(mismatches)} differ"
            )
        buffer.device = self.device
        self.replay_buffer = buffer

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, tensors = super()._get_torch_save_params()  # type: ignore[misc]
        state_dicts += [f"{name}.optimizer" for name in self._extra_optimized_modules()]
        return state_dicts, tensors

    def _extra_optimized_modules(self) -> list[str]:
        """Dotted names of the modules besides SB3's with an optimizer of their own (saved with the model)."""
        return ["policy.task_encoder"] if self.uses_task_inference else []

    @property
    def uses_task_inference(self) -> bool:
        return self.policy.task_encoder is not None

    @property
    def z_c_dim(self) -> int:
        """Size of ``z_c`` (0 without task inference)."""
        return self.policy.z_c_dim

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

        The task schedule (:class:`MetaTaskCallback`) is attached in front of ``callback``. Each call starts every
        env on a fresh visit (running episodes are cut short), with the posterior at the prior. ``tb_log_name``
        defaults to the class name.
        """
        assert self.env is not None, "learn() needs an env: pass env= to the constructor or to load()"
        self._check_buffer_size()
        self.reset_task_inference(self.env.num_envs)
        return super().learn(  # type: ignore[misc]
            total_timesteps,
            callback=CallbackList([MetaTaskCallback(), *self._user_callbacks(callback)]),
            log_interval=log_interval,
            tb_log_name=type(self).__name__ if tb_log_name is None else tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    @staticmethod
    def _user_callbacks(callback: MaybeCallback) -> list[BaseCallback]:
        if callback is None:
            return []
        if isinstance(callback, list):
            return list(callback)
        return [callback if isinstance(callback, BaseCallback) else ConvertCallback(callback)]

    # ----- acting: the posterior glue of the schedule and of adaptation ------------------------------------------
    def visit_phase(
        self, visit_episode: np.ndarray, in_sweep: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """How the episodes of a task visit collect data, by their index inside the visit.

        :param visit_episode: index of each running episode inside its visit (0 .. ``episodes_per_task - 1``)
        :param in_sweep: whether each episode's visit belongs to the schedule's initial sweep (default: none)
        :return: ``(acts_on_prior, collects_context)``: whether the episode acts on a prior sample (instead of the
            posterior of the visit's context so far), and whether its transitions enter the context buffer and the
            posterior. Default: every episode acts on the posterior and collects context
        """
        return np.zeros(len(visit_episode), dtype=bool), np.ones(len(visit_episode), dtype=bool)

    def end_task_visit(self, env_index: int, task_id: int) -> None:
        """Hook of the outer loop: environment ``env_index`` finished its visit of training task ``task_id``."""

    def clear_contexts(self, task_ids: np.ndarray) -> None:
        self.replay_buffer.clear_context(task_ids)

    def restart_episodes(self) -> None:
        """Reset the training env (scheduled tasks take effect) and SB3's record of the last observation."""
        assert self.env is not None
        self._last_obs = self.env.reset()
        self._last_episode_starts = np.ones((self.env.num_envs,), dtype=bool)
        if self._vec_normalize_env is not None:
            self._last_original_obs = self._vec_normalize_env.get_original_obs()

    @property
    def adaptation_context_update(self) -> str:
        """How the posterior is updated at meta-test: ``test_context_update``, or else ``context_update``."""
        return self.test_context_update or self.context_update

    def reset_task_inference(self, n_envs: int, context_update: str | None = None) -> None:
        """A fresh :attr:`task_posterior` for ``n_envs`` environments, all at the prior.

        :param context_update: its update mode (default: training's ``context_update``)
        """
        self.task_posterior = TaskPosterior(n_envs, self.z_c_dim, context_update or self.context_update, self.device)

    def reset_posterior(self, env_indices: Sequence[int] | np.ndarray | None = None) -> None:
        """Forget the context of the given environments (all by default)."""
        self.task_posterior.reset(env_indices)

    def reset_task(self) -> None:
        """Back to the prior: forget every context and let ``predict()`` act on the prior mean."""
        self.reset_posterior()
        self.policy.reset_task_latent()

    def start_episodes(
        self, env_indices: Sequence[int] | np.ndarray, from_prior: np.ndarray | None = None, sample: bool = True
    ) -> None:
        """New episodes: freeze the posterior they start from and draw their sampling noise (see
        :meth:`TaskPosterior.start_episode`)."""
        self.task_posterior.start_episode(env_indices, sample=sample, from_prior=from_prior)

    def start_training_episodes(self, env_indices: np.ndarray, from_prior: np.ndarray) -> None:
        """New training episodes (the task schedule's call): by default :meth:`start_episodes` with posterior
        sampling."""
        self.start_episodes(env_indices, from_prior=from_prior)

    def refresh_acting_latent(self) -> None:
        """Let the policy act on the posterior's current ``z_c`` (one row per environment)."""
        if self.uses_task_inference:
            self.policy.set_task_latent(self.task_posterior.latent())

    def posterior(self) -> tuple[th.Tensor, th.Tensor]:
        """Mean and variance of each environment's current posterior ``q(z_c | c)``."""
        return self.task_posterior.distribution()

    def posterior_means(self) -> np.ndarray:
        return self.task_posterior.distribution()[0].cpu().numpy()

    @contextmanager
    def separate_task_inference(self) -> Iterator[None]:
        """Inside, the posterior and the acting ``z_c`` are copies: adaptation leaves training's untouched."""
        posterior, task_latent = self.task_posterior.copy(), self.policy.task_latent.clone()
        try:
            yield
        finally:
            self.task_posterior = posterior
            self.policy.set_task_latent(task_latent)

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
        if not self.uses_task_inference:
            return
        active = np.ones(len(dones), dtype=bool) if env_mask is None else np.asarray(env_mask, dtype=bool)
        if not active.any():
            return
        next_obs = np.array(new_obs, dtype=np.float32, copy=True)
        for env_index in np.flatnonzero(dones):
            terminal = infos[env_index].get("terminal_observation")
            if terminal is not None:
                next_obs[env_index] = (
                    self._vec_normalize_env.normalize_obs(terminal) if self._vec_normalize_env is not None else terminal
                )
        self.observe_context(self._last_obs, actions, rewards, next_obs, np.flatnonzero(active))

    @th.no_grad()
    def observe_context(
        self, obs: Any, actions: Any, rewards: Any, next_obs: Any, env_indices: np.ndarray | None = None
    ) -> None:
        """Multiply the factors of transitions ``(s, a, r, s')`` (one row per environment, buffer-scaled actions) into
        the posteriors of ``env_indices`` (all by default; the rows are those of every environment)."""
        if not self.uses_task_inference:
            return
        parts = [th.as_tensor(np.asarray(part), dtype=th.float32, device=self.device) for part in (obs, actions)]
        n_rows = len(parts[0])
        rows = context_rows(
            parts[0].reshape(n_rows, -1),
            parts[1].reshape(n_rows, -1),
            th.as_tensor(np.asarray(rewards), dtype=th.float32, device=self.device).reshape(n_rows),
            th.as_tensor(np.asarray(next_obs), dtype=th.float32, device=self.device).reshape(n_rows, -1),
        )
        if env_indices is not None:
            rows = rows[th.as_tensor(np.asarray(env_indices), dtype=th.long, device=self.device)]
        self.task_posterior.observe(*self.policy.task_encoder(rows), env_indices)

    # ----- adaptation (meta-test) ----------------------------------------------------------------------------------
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
        """See :func:`~sb3_dtsinfer.common.adaptation.run_posterior_episodes` (the posteriors are left in
        :attr:`task_posterior`)."""
        return run_posterior_episodes(
            self, env, tasks, n_episodes, deterministic, sample_latent, exploration_episodes, fine_tune_steps
        )

    def fine_tune(self, transitions: Sequence[tuple[np.ndarray, ...]], gradient_steps: int) -> None:
        """``gradient_steps`` steps of the training loss on one task's ``transitions`` ``(s, a, r, s', done)``
        (buffer-scaled actions), which serve as both its RL batch and its context (meta-test fine-tuning from the
        meta-parameters, paper section IV)."""
        if not transitions:
            raise ValueError("fine_tune needs at least one transition")
        buffer = MultiTaskReplayBuffer(
            len(transitions),
            self.observation_space,  # type: ignore[attr-defined]
            self.action_space,  # type: ignore[attr-defined]
            self.device,
            context_capacity=len(transitions),
            seed=self.replay_buffer.rng.integers(2**32),
        )
        for obs, action, reward, next_obs, done in transitions:
            buffer.add(obs[None], next_obs[None], action[None], np.array([reward]), np.array([done]), [{}])
        if not hasattr(self, "_logger"):
            self.set_logger(configure(None, []))  # type: ignore[attr-defined]
        saved = self.replay_buffer, self.inner_loop
        self.replay_buffer, self.inner_loop = buffer, "multitask"
        try:
            self.train(gradient_steps, self.batch_size)  # type: ignore[attr-defined]
        finally:
            self.replay_buffer, self.inner_loop = saved

    @contextmanager
    def restored_parameters(self) -> Iterator[None]:
        """Inside, fine-tuning may change every network and optimizer: they are put back on exit."""
        policy = copy.deepcopy(self.policy.state_dict())
        optimizers = [copy.deepcopy(optimizer.state_dict()) for optimizer in self._optimizers()]
        n_updates = self._n_updates  # type: ignore[has-type]
        try:
            yield
        finally:
            self.policy.load_state_dict(policy)
            for optimizer, state in zip(self._optimizers(), optimizers, strict=True):
                optimizer.load_state_dict(state)
            self._n_updates = n_updates

    def adapt(
        self,
        env: gym.Env | VecEnv,
        n_episodes: int = 2,
        task: Task | None = None,
        deterministic: bool = False,
        sample_latent: bool = True,
        gradient_steps: int = 0,
    ) -> np.ndarray:
        """Adapt to a task: run episodes on it from the prior, keep all their transitions as context.

        Afterwards ``predict()`` acts on the mean of the posterior over every collected transition (of all sub-envs
        of a VecEnv) until :meth:`reset_task` or the next ``learn()``. Works on a freshly loaded model. The posterior is
        not saved with the model: a model saved after ``adapt`` acts on the prior once loaded, until it adapts again.

        :param env: a plain env or a VecEnv with the task API (wrappers such as the noise models are fine)
        :param n_episodes: episodes to run, one after another, with the posterior carried over
        :param task: the task to adapt to (default: the env's current task)
        :param deterministic: deterministic actions while adapting
        :param sample_latent: explore by posterior sampling (PEARL: ``z_c = mean + std * eps``, a fresh ``eps`` per
            episode, the first episode on a prior sample); ``False``: act on the posterior mean. From the fixed start
            state of PointNav the prior mean gives the same first trajectory for every task, which may leave the
            task ambiguous
        :param gradient_steps: besides inferring ``z_c``, fine-tune the networks (from the meta-parameters they
            hold) for that many gradient steps on the transitions of the first episode (:meth:`fine_tune`); the later
            episodes and ``predict()`` act with the fine-tuned networks
        :return: ``(n_episodes,)`` episode returns (averaged over the sub-envs of a VecEnv)
        """
        if n_episodes < 1 or gradient_steps < 0:
            raise ValueError(f"n_episodes must be >= 1 and gradient_steps >= 0, got {n_episodes}, {gradient_steps}")
        vec_env = as_vec_env(env)
        tasks = [task] * vec_env.num_envs
        returns = self.run_adaptation_episodes(
            vec_env, tasks, n_episodes, deterministic, sample_latent, fine_tune_steps=gradient_steps
        )
        self.task_posterior = self.task_posterior.combined()
        self.refresh_acting_latent()
        return returns.mean(axis=0)

    # ----- training ------------------------------------------------------------------------------------------------
    def sample_meta_batch(self, batch_size: int) -> tuple[np.ndarray, int, TaskBatch]:
        """A meta-batch: ``task_batch_size`` tasks (at most ``batch_size``) with ``batch_size // n_tasks`` RL
        transitions each. The tasks are random tasks with data (``inner_loop="multitask"``) or the tasks the
        environments visit now, repeated (``"paper"``: each visit's inner loop trains on its own ``B_Tj``; at the one
        step between two visits, before the new task has data, random tasks).

        :return: ``(task_ids, per_task, batch)``
        """
        n_tasks = min(self.task_batch_size, batch_size)
        per_task = batch_size // n_tasks
        visited = self.task_schedule.task_ids if self.inner_loop == "paper" else np.zeros(0, dtype=np.int64)
        visited = visited[self.replay_buffer.transitions.sizes[visited] > 0]  # a visit's first step: none yet
        task_ids = np.resize(visited, n_tasks) if len(visited) else self.replay_buffer.sample_tasks(n_tasks)
        return task_ids, per_task, self.replay_buffer.sample_task_batch(task_ids, per_task, self._vec_normalize_env)

    def acting_context_sizes(self, task_ids: np.ndarray) -> np.ndarray:
        """How many of its visit's first transitions each task's training posterior uses: sizes the agent acts on.

        ``context_update="episode"``: a whole number of episodes, uniform from 1 to as many as the task's context
        holds (a visit still in its first episode: what it has); ``"step"``: uniform from 0 to all of it.
        """
        stored = self.replay_buffer.context.sizes[task_ids]
        rng = self.replay_buffer.rng
        if self.context_update == "step":
            return (rng.random(len(stored)) * (stored + 1)).astype(np.int64)
        episodes = stored // self.episode_length
        drawn = 1 + (rng.random(len(stored)) * np.maximum(episodes, 1)).astype(np.int64)
        return np.where(episodes >= 1, drawn * self.episode_length, stored)

    def sample_batch_posterior(self, task_ids: np.ndarray) -> LatentGaussian:
        """Eq. (1): ``q(z_c | c)`` of each task from a context of its buffer ``B_C``, with the encoder's gradient.

        ``context_sampling="visit"``: the context is the visit's first ``k`` transitions, ``k`` from
        :meth:`acting_context_sizes`, so that training sees the posteriors the agent acts on; at most
        ``context_batch_size`` of them are drawn without replacement and each counts ``k / drawn`` times (the
        natural parameters of the product are then those of all ``k`` in expectation). ``"uniform"``:
        ``context_batch_size`` transitions with replacement, each counted once (with ``context_update="step"`` a
        random number of them, 0 to all).

        :return: the posterior of each task, mean ``(n_tasks, z_c_dim)``
        """
        n_rows, device = self.context_batch_size, self.device
        if self.context_sampling == "visit":
            sizes = self.acting_context_sizes(task_ids)
            context, n_drawn = self.replay_buffer.sample_visit_context(task_ids, n_rows, sizes, self._vec_normalize_env)
            counts = th.as_tensor(sizes / np.maximum(n_drawn, 1), dtype=th.float32, device=device).unsqueeze(1)
            drawn = th.as_tensor(n_drawn, device=device).unsqueeze(1)
            weights = (th.arange(n_rows, device=device) < drawn).float() * counts
        else:
            context = self.replay_buffer.sample_context(task_ids, n_rows, self._vec_normalize_env)
            weights = None
            if self.context_update == "step":
                sizes = th.randint(0, n_rows + 1, (len(task_ids), 1), device=device)
                weights = (th.arange(n_rows, device=device) < sizes).float()
        return self.policy.task_encoder.posterior(context.context_rows(), weights)

    def infer_batch_task_latent(self, task_ids: np.ndarray) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """``z_c ~ q(z_c | c)`` per task (:meth:`sample_batch_posterior`), its KL to the prior and the mean std.

        :return: ``(z_c, KL to the prior per task, mean posterior std)``; ``z_c`` is ``(n_tasks, z_c_dim)``, with the
            gradient into the encoder
        """
        if not self.uses_task_inference:
            n_tasks = len(task_ids)
            empty = th.zeros(n_tasks, 0, device=self.device)
            return empty, th.zeros(n_tasks, device=self.device), th.zeros((), device=self.device)
        posterior = self.sample_batch_posterior(task_ids)
        return posterior.rsample(), posterior.kl_to_standard_normal(), posterior.variance.sqrt().mean()

    def _critic_side_modules(self) -> list[th.nn.Module]:
        """The modules stepped together with the critics on the critic loss (plus their own losses): the critics and
        Encoder1, whose gradient comes through ``z_c``."""
        modules = [self.critic, self.policy.task_encoder]  # type: ignore[attr-defined]
        return [module for module in modules if module is not None]

    def _optimizers(self) -> list[th.optim.Optimizer]:
        """Every optimizer of a gradient step (their learning rates follow the schedule)."""
        return [self.actor.optimizer, *(module.optimizer for module in self._critic_side_modules())]  # type: ignore

    def step_critic_side(self, loss: th.Tensor) -> None:
        """One optimizer step of every critic-side module (:meth:`_critic_side_modules`) on ``loss``, their joint
        gradient norm clipped to ``max_grad_norm`` when it is set."""
        modules = self._critic_side_modules()
        optimizers = [module.optimizer for module in modules]
        for optimizer in optimizers:
            optimizer.zero_grad()
        loss.backward()
        clip_gradients((parameter for module in modules for parameter in module.parameters()), self.max_grad_norm)
        for optimizer in optimizers:
            optimizer.step()

    def _record_train_logs(self, sums: dict[str, th.Tensor], counts: dict[str, int]) -> None:
        """Log ``train/<key>`` = ``sums[key] / counts[key]`` for every key with a count (one device sync)."""
        values = {key: value.item() for key, value in sums.items()}
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")  # type: ignore[attr-defined]
        for key, count in counts.items():
            if count:
                self.logger.record(f"train/{key}", values[key] / count)  # type: ignore[attr-defined]
