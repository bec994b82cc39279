"""Saved DTSInfer (or PEARL) models evaluated with the posterior re-inferred between episodes and after every step.

Usage: ``python benchmarks/test_context_updates.py NAME=MODEL.zip [NAME=MODEL.zip ...] --env ENV_ID
[--algo dtsinfer|pearl] [--n-episodes 5] [--out benchmarks/results/fidelity/test_updates.json]``

For each model, on all held-out tasks of ``--env`` (``--n-episodes`` episodes from the prior, posterior sampling,
deterministic actions, torch seed 0): the returns by episode and the task read-out R^2 of the final posterior means,
once with ``test_context_update="episode"`` and once with ``"step"`` (training is not touched: the option acts at
meta-test only). Results are merged into ``--out`` under ``NAME``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th

from sb3_dtsinfer import evaluate_adaptation
from sb3_dtsinfer.common.base_class import MetaRLAlgorithm
from sb3_dtsinfer.common.evaluation import task_readout_r2
from sb3_dtsinfer.registry import ALGORITHMS


def evaluate_both_updates(model: MetaRLAlgorithm, env_id: str, n_episodes: int) -> dict[str, dict[str, object]]:
    """Returns by episode and read-out R^2 of ``model`` with each meta-test update mode."""
    env = gym.make(env_id)
    tasks = env.unwrapped.test_tasks
    task_arrays = np.array([env.unwrapped.task_to_array(task) for task in tasks])
    record = {}
    for mode in ("episode", "step"):
        model.test_context_update = mode
        th.manual_seed(0)
        result = evaluate_adaptation(model, env, n_episodes=n_episodes, tasks=tasks)
        record[mode] = {
            "returns_by_episode": result.mean.round(2).tolist(),
            "readout_r2": task_readout_r2(result.latents[0], task_arrays),
        }
    return record


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("models", nargs="+", help="NAME=PATH of a saved model zip")
    parser.add_argument("--env", required=True)
    parser.add_argument("--algo", default="dtsinfer", choices=["dtsinfer", "pearl"])
    parser.add_argument("--n-episodes", type=int, default=5)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/fidelity/test_updates.json"))
    args = parser.parse_args()
    th.set_num_threads(1)
    results = json.loads(args.out.read_text()) if args.out.exists() else {}
    for item in args.models:
        name, _, path = item.partition("=")
        if not path:
            parser.error(f"expected NAME=PATH, got {item!r}")
        model = ALGORITHMS[args.algo].load(path, device="cpu")
        measured = evaluate_both_updates(model, args.env, args.n_episodes)
        record = {"env": args.env, "steps": model.num_timesteps, **measured}
        results[name] = record
        print(name, json.dumps(record))
        args.out.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
