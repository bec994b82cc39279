"""PEARL (Rakelly et al., 2019): SAC with a probabilistic context encoder, on the meta-RL core of ``common/``.

It shares with DTS-Infer everything but the decision networks and their losses: the task encoder and its
product-of-Gaussians posterior, the per-task RL and encoder buffers, the task schedule (:class:`MetaTaskCallback`),
posterior sampling, ``adapt`` and the evaluation protocol.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.sac import SAC
from torch.nn import functional as F

from sb3_dtsinfer.common.base_class import MetaRLAlgorithm
from sb3_dtsinfer.common.buffers import MultiTaskReplayBuffer, TaskBatch
from sb3_dtsinfer.pearl.policies import MlpPolicy, PEARLPolicy


class PEARL(MetaRLAlgorithm, SAC):
    """PEARL: off-policy meta-RL with a probabilistic context variable, on top of SB3's SAC.

    Each visit to a training task (PEARL's data collection for one sampled task, here ``episodes_per_task`` episodes
    in a row) runs ``prior_episodes`` episodes on prior samples ``z ~ N(0, I)`` and ``posterior_episodes`` on
    posterior samples, both added to the RL buffer and to the task's encoder buffer (cleared when the visit starts),
    then ``extra_rl_episodes`` on posterior samples that go into the RL buffer only. The posterior is over the visit's
    encoder-buffer transitions. Training (information bottleneck): ``z`` is sampled from the posterior of a context
    batch of each task's encoder buffer; the critic loss and ``kl_weight * KL(q(z | c) || N(0, I))`` train the encoder;
    the actor and the entropy coefficient see a detached ``z``.

    :param policy: ``"MlpPolicy"``, a policy class, or an env id (then ``MlpPolicy`` and that env)
    :param env: the training env (with the task API, see :mod:`sb3_dtsinfer.envs`), an env id, or ``None``
    :param learning_rate: learning rate of every network (PEARL: 3e-4)
    :param buffer_size: total RL replay capacity, split evenly over the training tasks
    :param learning_starts: steps of uniformly random actions before training (PEARL collects 2000 initial steps on
        each training task with prior samples; a random warm-up over many tasks plays that part)
    :param batch_size: RL transitions per gradient step, split evenly over ``task_batch_size`` tasks
    :param tau: Polyak rate of the target critics
    :param gamma: discount factor
    :param train_freq: update the model every ``train_freq`` steps
    :param gradient_steps: gradient steps per update
    :param ent_coef: SAC's entropy coefficient; PEARL fixes it at 1 and scales the rewards (``reward_scale``);
        ``"auto"`` learns it as SB3's SAC
    :param target_update_interval: update the target critics every this many gradient steps
    :param target_entropy: target entropy of a learned ``ent_coef``
    :param reward_scale: factor on the rewards in the critic targets (PEARL: 5 on the MuJoCo envs); contexts keep
        raw rewards
    :param kl_weight: weight of the KL to the prior in the encoder loss (PEARL: 0.1, 1.0 on ant-goal)
    :param task_batch_size: tasks per gradient step (PEARL's meta-batch: 16)
    :param context_batch_size: context transitions per task per gradient step (PEARL: 100)
    :param context_capacity: transitions kept per task in its encoder buffer (``None``: a whole visit)
    :param context_sampling: ``"uniform"`` (PEARL's reference): ``context_batch_size`` transitions of the encoder
        buffer with replacement; ``"visit"``: as DTSInfer's default (see :class:`~sb3_dtsinfer.DTSInfer`)
    :param prior_episodes: episodes of a visit on prior samples, into both buffers (PEARL: 400 steps = 2)
    :param posterior_episodes: episodes of a visit on posterior samples, into both buffers (PEARL: 0 on most envs)
    :param extra_rl_episodes: episodes of a visit on posterior samples, into the RL buffer only (PEARL: 600 steps = 3)
    :param stats_window_size: window of the rollout statistics
    :param tensorboard_log: tensorboard log folder
    :param policy_kwargs: keyword arguments of :class:`PEARLPolicy` (``net_arch``, ``task_latent_dim``, ...)
    :param verbose: verbosity level
    :param seed: random seed
    :param device: torch device
    :param _init_setup_model: build the networks now
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": MlpPolicy}
    policy: PEARLPolicy
    replay_buffer: MultiTaskReplayBuffer

    def __init__(
        self,
        policy: str | type[PEARLPolicy] = "MlpPolicy",
        env: GymEnv | str | None = None,
        learning_rate: float | Schedule = 3e-4,
        buffer_size: int = 1_000_000,
        learning_starts: int = 10_000,
        batch_size: int = 256,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        ent_coef: str | float = 1.0,
        target_update_interval: int = 1,
        target_entropy: str | float = "auto",
        reward_scale: float = 5.0,
        kl_weight: float = 0.1,
        task_batch_size: int = 16,
        context_batch_size: int = 100,
        context_capacity: int | None = None,
        context_sampling: str = "uniform",
        prior_episodes: int = 2,
        posterior_episodes: int = 0,
        extra_rl_episodes: int = 3,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        if reward_scale <= 0 or kl_weight < 0:
            raise ValueError(f"reward_scale must be > 0 and kl_weight >= 0, got {reward_scale} and {kl_weight}")
        episodes = {"prior": prior_episodes, "posterior": posterior_episodes, "extra_rl": extra_rl_episodes}
        if min(episodes.values()) < 0 or prior_episodes + posterior_episodes < 1:
            raise ValueError(
                "prior_episodes, posterior_episodes and extra_rl_episodes must be >= 0 and a visit must collect "
                f"context (prior_episodes + posterior_episodes >= 1), got {episodes}"
            )
        self.reward_scale = reward_scale
        self.kl_weight = kl_weight
        self.prior_episodes = int(prior_episodes)
        self.posterior_episodes = int(posterior_episodes)
        self.extra_rl_episodes = int(extra_rl_episodes)
        super().__init__(
            policy,
            env,
            episodes_per_task=prior_episodes + posterior_episodes + extra_rl_episodes,
            context_update="episode",
            task_batch_size=task_batch_size,
            context_batch_size=context_batch_size,
            context_capacity=context_capacity,
            require_tasks=True,
            context_sampling=context_sampling,
            _init_setup_model=_init_setup_model,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            replay_buffer_kwargs=replay_buffer_kwargs,
            ent_coef=ent_coef,
            target_update_interval=target_update_interval,
            target_entropy=target_entropy,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
        )

    def visit_phase(self, visit_episode: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Prior-z episodes first, then posterior-z episodes (both collect context), then extra RL-only episodes."""
        visit_episode = np.asarray(visit_episode)
        return visit_episode < self.prior_episodes, visit_episode < self.prior_episodes + self.posterior_episodes

    # ----- training ------------------------------------------------------------------------------------------------
    def _optimizers(self) -> list[th.optim.Optimizer]:
        optimizers = super()._optimizers()
        return optimizers if self.ent_coef_optimizer is None else [*optimizers, self.ent_coef_optimizer]

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self._optimizers())
        keys = ("critic_loss", "actor_loss", "ent_coef", "task_kl", "z_c_posterior_std")
        sums = {key: th.zeros((), device=self.device) for key in keys}
        for gradient_step in range(gradient_steps):
            task_ids, per_task, batch = self.sample_meta_batch(batch_size)
            z_c, task_kl, z_c_std = self.infer_batch_task_latent(task_ids)
            task_kl = task_kl.mean()
            z_c = z_c.repeat_interleave(per_task, dim=0)
            obs = batch.observations.flatten(0, 1)
            detached = self.policy.decision_input(obs, z_c.detach())
            actions, log_prob, ent_coef = self.sample_actions_and_entropy_coefficient(detached)
            critic_loss = self.critic_loss(batch, self.policy.decision_input(obs, z_c), z_c.detach(), ent_coef)
            self.step_critic_side(critic_loss + self.kl_weight * task_kl)  # the information bottleneck
            actor_loss = self.actor_loss(detached, actions, log_prob, ent_coef)
            self.actor.optimizer.zero_grad()
            actor_loss.backward()  # the actor sees a detached z: no gradient reaches the encoder
            self.actor.optimizer.step()
            if gradient_step % self.target_update_interval == 0:
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)
            for key, value in zip(keys, (critic_loss, actor_loss, ent_coef.squeeze(), task_kl, z_c_std), strict=True):
                sums[key] += value.detach()
        self._n_updates += gradient_steps
        self._record_train_logs(sums, dict.fromkeys(keys, gradient_steps))

    def sample_actions_and_entropy_coefficient(self, decision: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """Policy actions on ``[s, z]`` (``z`` detached), their log-probabilities, and the entropy coefficient.

        A learned (``"auto"``) coefficient takes its gradient step here, as in SB3's SAC.

        :return: ``(actions, log_prob (batch, 1), ent_coef)``; the coefficient carries no gradient
        """
        actions, log_prob = self.actor.action_log_prob(decision)
        log_prob = log_prob.reshape(-1, 1)
        if self.ent_coef_optimizer is None:
            return actions, log_prob, self.ent_coef_tensor
        ent_coef_loss = -(self.log_ent_coef * (log_prob + self.target_entropy).detach()).mean()
        self.ent_coef_optimizer.zero_grad()
        ent_coef_loss.backward()
        self.ent_coef_optimizer.step()
        return actions, log_prob, th.exp(self.log_ent_coef.detach())

    def actor_loss(
        self, decision: th.Tensor, actions: th.Tensor, log_prob: th.Tensor, ent_coef: th.Tensor
    ) -> th.Tensor:
        """SAC's actor loss ``E[alpha * log pi(a | s, z) - min_k Q_k(s, z, a)]`` with a detached ``z``."""
        q_values = th.cat(self.critic(decision, actions), dim=1)
        return (ent_coef * log_prob - q_values.min(dim=1, keepdim=True)[0]).mean()

    def critic_loss(self, batch: TaskBatch, decision: th.Tensor, z_c: th.Tensor, ent_coef: th.Tensor) -> th.Tensor:
        """SAC's soft Bellman loss of the twin critics on ``[s, z]``; ``z`` keeps its gradient into the encoder.

        :param batch: the meta-batch of RL transitions
        :param decision: ``[s, z]`` with the encoder's gradient
        :param z_c: the same ``z`` detached, for the targets
        :param ent_coef: the entropy coefficient
        """
        next_decision = self.policy.decision_input(batch.next_observations.flatten(0, 1), z_c)
        rewards, dones = batch.rewards.reshape(-1, 1), batch.dones.reshape(-1, 1)
        with th.no_grad():
            next_actions, next_log_prob = self.actor.action_log_prob(next_decision)
            next_q = th.cat(self.critic_target(next_decision, next_actions), dim=1).min(dim=1, keepdim=True)[0]
            next_q = next_q - ent_coef * next_log_prob.reshape(-1, 1)
            target_q = self.reward_scale * rewards + (1 - dones) * self.gamma * next_q
        current_q = self.critic(decision, batch.actions.flatten(0, 1))
        return 0.5 * sum(F.mse_loss(q, target_q) for q in current_q)
