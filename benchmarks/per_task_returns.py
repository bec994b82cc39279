"""Per-task returns of a saved DTSInfer (or PEARL) model over repeated evaluations, with sampled and mean posteriors.

Usage: ``python benchmarks/per_task_returns.py MODEL.zip --env ENV_ID [--algo dtsinfer|pearl] [--split test|train]
[--n-repeats 10] [--n-episodes 3] [--out benchmarks/results/per_task_returns.json]``

The reproduce report averages the returns over tasks; when its repeated evaluations disagree (Cheetah-FwdBack:
held-out episode 3 of 663.6, 1293.7 and 1282.3 in three evaluations of one model) this tells where the spread comes
from. For each posterior mode (``sampled``: PEARL's posterior sampling, one ``eps`` per episode, as the report;
``mean``: acting on the posterior mean), ``--n-repeats`` evaluations of ``--n-episodes`` episodes from the prior on
every task of the split (deterministic actions, torch seed 0): the returns as ``repeat x task x episode``, the final
posterior means as ``repeat x task x z_c``, and per task the share of repeats whose last episode scores below half
the task's best last-episode return (``failure_share``). Results are merged into ``--out`` under
``<env>/<model file stem>``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th

from sb3_dtsinfer import evaluate_adaptation
from sb3_dtsinfer.common.evaluation import AdaptationResult
from sb3_dtsinfer.registry import ALGORITHMS

POSTERIOR_MODES = {"sampled": True, "mean": False}


def failure_share(all_returns: np.ndarray) -> list[float]:
    """Per task, the share of repeats whose last episode returns less than half the task's best last episode.

    :param all_returns: ``(n_repeats, n_tasks, n_episodes)`` returns
    :return: one share per task (0 where the best last-episode return is not positive)
    """
    last = all_returns[:, :, -1]
    best = last.max(axis=0)
    failed = (last < 0.5 * best) & (best > 0)
    return failed.mean(axis=0).round(3).tolist()


def summarise(result: AdaptationResult) -> dict[str, object]:
    """The JSON record of one posterior mode."""
    return {
        "mean_by_episode": result.all_returns.mean(axis=(0, 1)).round(1).tolist(),
        "repeat_means_last_episode": result.all_returns[:, :, -1].mean(axis=1).round(1).tolist(),
        "failure_share": failure_share(result.all_returns),
        "returns": result.all_returns.round(1).tolist(),
        "posterior_means": result.latents.round(3).tolist(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model", type=Path)
    parser.add_argument("--env", required=True)
    parser.add_argument("--algo", default="dtsinfer", choices=["dtsinfer", "pearl"])
    parser.add_argument("--split", default="test", choices=["test", "train"])
    parser.add_argument("--n-repeats", type=int, default=10)
    parser.add_argument("--n-episodes", type=int, default=3)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/per_task_returns.json"))
    args = parser.parse_args()
    th.set_num_threads(1)
    model = ALGORITHMS[args.algo].load(args.model, device="cpu")
    env = gym.make(args.env)
    tasks = getattr(env.unwrapped, f"{args.split}_tasks")
    record: dict[str, object] = {"steps": model.num_timesteps, "split": args.split, "tasks": [dict(t) for t in tasks]}
    for mode, sample_latent in POSTERIOR_MODES.items():
        th.manual_seed(0)
        result = evaluate_adaptation(
            model, env, args.n_episodes, tasks=tasks, n_repeats=args.n_repeats, sample_latent=sample_latent
        )
        record[mode] = summarise(result)
        print(mode, json.dumps({k: v for k, v in record[mode].items() if k not in ("returns", "posterior_means")}))
    results = json.loads(args.out.read_text()) if args.out.exists() else {}
    results[f"{args.env}/{args.model.stem}"] = record
    args.out.write_text(json.dumps(results, indent=1, default=float))


if __name__ == "__main__":
    main()
