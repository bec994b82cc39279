"""How fast is PEARL's gradient step against SB3's SAC at PEARL's batch, and where does PEARL's time go?

Usage: ``python -m benchmarks.speed.pearl_vs_sac [--env MultiTaskCheetahVel-v0] [--threads 1] [--rounds 7]
[--grad-steps 10] [--out benchmarks/results/pearl_vs_sac.json]``

PEARL with the packaged Zoo entry's step settings for ``--env`` (meta-batch of 16 tasks x 256 transitions, its context
batch, KL weight and 300-300-300 nets: ``zoo_configs/pearl.yml``) and SB3's SAC with the same nets and a batch of as
many rows (4096 on Cheetah-Vel), each with one episode per training task of random-action data in its buffer.
Rounds alternate the two: in each, the median seconds of ``--grad-steps`` gradient steps of PEARL (after 3 untimed
ones), then of SAC; the record holds every round, the medians, and ``pearl_over_sac``, the median over rounds of
SAC's step time over PEARL's (PEARL's gradient steps per second as a fraction of SAC's; 1: parity). PEARL's step also
trains its task encoder on the meta-batch's contexts, which SAC has not, so parity is the ceiling. Then
``torch.profiler`` over ``--grad-steps`` steps of each gives its operators with the most self CPU time.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
from stable_baselines3 import SAC

from benchmarks.common import RESULTS, base_parser, parse_args, write_result
from benchmarks.speed.pearl_speed import median_step_seconds, zoo_step_settings
from benchmarks.speed.update_speed import load_average, operator_profile
from sb3_dtsinfer import PEARL


def prepared_models(env_id: str) -> dict[str, Any]:
    """PEARL (the Zoo entry's step settings) and SAC (the same nets, PEARL's batch rows), each with one episode per
    training task of random-action data collected, no gradient step taken.

    :param env_id: the family's env id
    :return: ``{"pearl": ..., "sac": ...}``
    """
    settings = zoo_step_settings(env_id)
    pearl = PEARL(env_id, initial_episodes=1, seed=0, device="cpu", **settings)
    pearl.learn(pearl.learning_starts)
    net_arch = settings["policy_kwargs"]["net_arch"]
    sac = SAC(
        "MlpPolicy",
        env_id,
        batch_size=pearl.batch_size,
        learning_starts=pearl.learning_starts,
        policy_kwargs={"net_arch": net_arch},
        seed=0,
        device="cpu",
    )
    sac.learn(pearl.learning_starts)
    return {"pearl": pearl, "sac": sac}


def alternating_step_seconds(models: dict[str, Any], grad_steps: int, rounds: int) -> dict[str, list[float]]:
    """Each model's median gradient-step seconds in each round, the models taking turns within a round.

    :param models: prepared models (:func:`prepared_models`)
    :param grad_steps: timed gradient steps per model and round
    :param rounds: rounds
    """
    times: dict[str, list[float]] = {name: [] for name in models}
    for _ in range(rounds):
        for name, model in models.items():
            times[name].append(median_step_seconds(model, model.batch_size, grad_steps))
    return times


def main() -> None:
    parser = base_parser(__doc__, RESULTS / "pearl_vs_sac.json", threads=1)
    parser.add_argument("--env", default="MultiTaskCheetahVel-v0")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--grad-steps", type=int, default=10)
    args = parse_args(parser)
    load_start = load_average()
    models = prepared_models(args.env)
    times = alternating_step_seconds(models, args.grad_steps, args.rounds)
    ratios = [sac / pearl for pearl, sac in zip(times["pearl"], times["sac"], strict=True)]
    record = {
        "load_average_start": load_start,
        "batch_rows": models["pearl"].batch_size,
        "pearl_batch": f"{models['pearl'].task_batch_size} tasks x "
        f"{models['pearl'].batch_size // models['pearl'].task_batch_size}",
        "step_seconds_by_round": {name: [round(t, 4) for t in values] for name, values in times.items()},
        "median_step_seconds": {name: round(float(np.median(values)), 4) for name, values in times.items()},
        "pearl_over_sac": round(float(np.median(ratios)), 3),
        "profiles": {name: operator_profile(model, args.grad_steps) for name, model in models.items()},
        "load_average_end": load_average(),
    }
    write_result(args.out, record, args)
    print(json.dumps({key: value for key, value in record.items() if key != "profiles"}, indent=1))
    for name, profile in record["profiles"].items():
        top = ", ".join(f"{row['op']} {row['share']:.0%}" for row in profile["top_operators"][:6])
        print(f"{name}: {profile['aten_calls_per_step']:.0f} aten calls per step; {top}")


if __name__ == "__main__":
    main()
