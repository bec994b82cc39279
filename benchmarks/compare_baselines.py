"""DTSInfer, PEARL, RL^2 and TD3 side by side on one env, through the Zoo configs, at one budget.

Usage::

    python benchmarks/compare_baselines.py --env MultiTaskPointNav-v0 --steps 30000 --seed 0
    python benchmarks/compare_baselines.py --algos dtsinfer pearl --steps 30000

Each algorithm trains with ``python -m sb3_dtsinfer.train --algo A --env ENV -n STEPS`` on its packaged YAML entry
(``zoo_configs/``; RL^2 is the Zoo's ``ppo_lstm`` on ``RL2Wrapper``), one after the other, in this process. The
saved model is then measured with :func:`~sb3_dtsinfer.evaluate_adaptation` on the first ``--eval-tasks`` held-out
tasks (3 episodes per task from the prior; the eval env gets the entry's ``env_wrapper``, so RL^2 keeps its hidden
state through the trial). Writes ``benchmarks/results/compare_<env>_<steps>_seed<seed>.json``: the mean return by
adaptation episode and the wall time of each algorithm.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import rl_zoo3.utils
import torch as th
import yaml

from sb3_dtsinfer.common.adaptation import class_by_name, evaluate_adaptation
from sb3_dtsinfer.reproduce import latest_zoo_run
from sb3_dtsinfer.train import main as zoo_train
from sb3_dtsinfer.zoo import default_config, register_with_zoo

RESULTS = Path(__file__).with_name("results")
#: Display name -> Zoo ``--algo`` name.
ALGOS = {"dtsinfer": "dtsinfer", "pearl": "pearl", "rl2": "ppo_lstm", "td3": "td3"}


def train_and_evaluate(name: str, env_id: str, steps: int, seed: int, eval_tasks: int, folder: Path) -> dict[str, Any]:
    """Train ``name`` through the Zoo, load its zip and measure adaptation on held-out tasks."""
    algo = ALGOS[name]
    start = time.perf_counter()
    zoo_train(["--algo", algo, "--env", env_id, "-n", str(steps), "-f", str(folder), "--seed", str(seed)])
    train_seconds = time.perf_counter() - start
    model = rl_zoo3.utils.ALGOS[algo].load(latest_zoo_run(folder / algo, env_id) / f"{env_id}.zip", device="cpu")
    entry = yaml.safe_load(default_config(algo).read_text())[env_id]
    env = gym.make(env_id)
    if "env_wrapper" in entry:
        env = class_by_name(entry["env_wrapper"])(env)
    env.reset(seed=seed)
    result = evaluate_adaptation(model, env, n_episodes=3, tasks=env.unwrapped.test_tasks[:eval_tasks])
    return {
        "zoo_algo": algo,
        "return_by_episode": result.mean.tolist(),
        "std_over_tasks": result.std.tolist(),
        "train_seconds": train_seconds,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="MultiTaskPointNav-v0")
    parser.add_argument("--algos", nargs="+", choices=list(ALGOS), default=list(ALGOS))
    parser.add_argument("--steps", type=int, default=30_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-tasks", type=int, default=20)
    parser.add_argument("--logs", type=Path, default=Path("logs/compare"))
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1: leave a core to other work)")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    register_with_zoo()
    RESULTS.mkdir(exist_ok=True)
    out = RESULTS / f"compare_{args.env}_{args.steps}_seed{args.seed}.json"
    results: dict[str, Any] = json.loads(out.read_text()) if out.exists() else {}
    for name in args.algos:
        results[name] = train_and_evaluate(name, args.env, args.steps, args.seed, args.eval_tasks, args.logs)
        out.write_text(json.dumps(results, indent=2))
        print(name, np.round(results[name]["return_by_episode"], 1).tolist(), f"{results[name]['train_seconds']:.0f}s")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
