"""Same seed, same steps: held-out returns and a parameter checksum of DTSInfer and PEARL, to compare two checkouts.

Usage: ``python benchmarks/same_seed_returns.py > out.json`` in each checkout (``PYTHONPATH=<checkout>``), then
compare the files: a refactoring that keeps the behaviour gives identical numbers. One torch thread, PointNav,
3000 steps (500 random), nets 64-64, seed 3; 5 held-out goals x 3 adaptation episodes.
Result of the architecture refactor: ``benchmarks/results/refactor_same_seed.json``.
"""

from __future__ import annotations

import inspect
import json
import time

import gymnasium as gym
import torch as th

from sb3_dtsinfer import PEARL, DTSInfer, evaluate_adaptation

POINT = "MultiTaskPointNav-v0"


def main() -> None:
    th.set_num_threads(1)
    out = {}
    pearl_extra: dict = {"task_batch_size": 4}
    if "schedule" in inspect.signature(PEARL).parameters:  # since the PEARL-reference issue (its default trains later)
        pearl_extra["schedule"] = "interleaved"
    for name, algorithm, extra in (("dtsinfer", DTSInfer, {}), ("pearl", PEARL, pearl_extra)):
        model = algorithm(
            POINT,
            learning_starts=500,
            batch_size=64,
            context_batch_size=16,
            context_capacity=400,
            policy_kwargs={"net_arch": [64, 64]},
            seed=3,
            **extra,
        )
        start = time.perf_counter()
        model.learn(3000)
        seconds = time.perf_counter() - start
        env = gym.make(POINT)
        result = evaluate_adaptation(model, env, n_episodes=3, tasks=env.unwrapped.test_tasks[:5])
        with th.no_grad():
            checksum = float(sum(p.double().sum() for p in model.policy.parameters()))
        out[name] = {"returns": result.returns.round(6).tolist(), "seconds": round(seconds, 1), "param_sum": checksum}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
