"""Short tour of the multi-task environments: ``python -m sb3_dtsinfer.demo``.

For each family it prints the observation and action sizes and the return of one episode of a random policy on
two held-out tasks, with and without the oracle observation: same observations, different rewards, because the
task is hidden.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
from rich.console import Console
from rich.table import Table

from sb3_dtsinfer.envs import ENV_IDS


def episode_return(env: gym.Env, task: dict, seed: int) -> float:
    """Return of one episode of uniformly random actions on ``task``."""
    env.reset(seed=seed, options={"task": task})
    env.action_space.seed(seed)
    total, done = 0.0, False
    while not done:
        _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        total += float(reward)
        done = terminated or truncated
    return total


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seed", type=int, default=0, help="reset and action seed")
    args = parser.parse_args(argv)
    table = Table(title="Multi-task environments (random policy, one 200-step episode per task)")
    for column in ("env id", "obs dim", "oracle obs dim", "action dim", "test task", "return"):
        table.add_column(column)
    for env_id in ENV_IDS:
        env, oracle = gym.make(env_id), gym.make(env_id, oracle=True)
        for task in env.unwrapped.test_tasks[:2]:
            table.add_row(
                env_id,
                str(env.observation_space.shape[0]),
                str(oracle.observation_space.shape[0]),
                str(env.action_space.shape[0]),
                ", ".join(f"{k}={np.round(v, 2).tolist()}" for k, v in task.items()),
                f"{episode_return(env, task, args.seed):.1f}",
            )
    Console(width=120).print(table)


if __name__ == "__main__":
    main()
