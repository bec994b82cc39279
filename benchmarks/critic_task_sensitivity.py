"""Does DTSInfer's critic use z_c? Q of the same transitions under every training task's posterior latent.

Usage: ``python benchmarks/critic_task_sensitivity.py [--steps 8000]``

Trains DTSInfer on PointNav (no state inference, no meta prior, nets 128-128), then, for the tasks with data, takes
64 RL transitions of each task and evaluates the first critic under the posterior mean of every task. It prints the
spread of Q across latents next to the spread of a reference value ``-|p - goal|^2 / (1 - gamma)`` across goals for
the same states, and their correlation: a critic that ignores z_c has spread 0 and no correlation.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch as th

from sb3_dtsinfer import DTSInfer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=8000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    model = DTSInfer(
        "MultiTaskPointNav-v0",
        seed=args.seed,
        policy_kwargs={"net_arch": [128, 128]},
        use_state_inference=False,
        use_meta_prior=False,
    )
    model.learn(args.steps)
    buffer = model.replay_buffer
    task_ids = buffer.tasks_with_data()
    n_tasks, n_per_task = len(task_ids), 64
    with th.no_grad():
        context = buffer.sample_context(task_ids, model.context_batch_size)
        posterior = model.policy.task_encoder.posterior(context.context_rows())
        means, variances = posterior.mean, posterior.variance
        goals = th.tensor([model.train_tasks[i]["goal"] for i in task_ids], dtype=th.float32)
        batch = buffer.sample_task_batch(task_ids, n_per_task)
        obs, actions = batch.observations.flatten(0, 1), batch.actions.flatten(0, 1)
        q_values = th.zeros(n_tasks, n_tasks)
        reference = th.zeros(n_tasks, n_tasks)
        for latent_task in range(n_tasks):
            decision = th.cat([obs, means[latent_task].expand(len(obs), -1)], dim=-1)
            q = model.critic(decision, actions)[0].reshape(n_tasks, n_per_task).mean(dim=1)
            q_values[:, latent_task] = q
            distance = (obs - goals[latent_task]).square().sum(-1).reshape(n_tasks, n_per_task).mean(dim=1)
            reference[:, latent_task] = -distance / (1 - model.gamma)
    correlation = np.mean([np.corrcoef(q_values[i].numpy(), reference[i].numpy())[0, 1] for i in range(n_tasks)])
    print(f"tasks with data: {n_tasks}")
    print(f"spread of Q across latents (same transitions): {q_values.std(dim=1).mean():.2f}")
    print(f"spread of the reference value across goals (same states): {reference.std(dim=1).mean():.2f}")
    print(f"correlation of the two across latents, mean over tasks: {correlation:.3f}")
    spread, std = means.std(dim=0).mean(), variances.sqrt().mean()
    print(f"posterior means: spread across tasks {spread:.3f}, posterior std {std:.3f}")


if __name__ == "__main__":
    main()
