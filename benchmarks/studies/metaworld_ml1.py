"""How often do DTSInfer, PEARL and task-blind TD3 succeed on Meta-World ML1's held-out variations, per adaptation
episode? Success rate and return per adaptation episode; resumable. Cited by ``docs/results.md``.

Usage (in the metaworld venv, ``bash .ci/setup-metaworld``)::

    .venv-metaworld/bin/python -m benchmarks.studies.metaworld_ml1 --algo dtsinfer --task reach-v3 --steps 200000 \\
        --seed 0 --threads 1 --run-dir runs/metaworld

The models take the packaged Zoo entries' values for ``MetaWorldML1-v0`` (``zoo_configs/*.yml``: 400-300 nets for
DTSInfer and TD3, 300-300-300 for PEARL, a warm-up of ``--learning-starts`` steps); TD3 is SB3's with Gaussian
exploration noise 0.1 on a random training variation per episode (:class:`~sb3_dtsinfer.envs.RandomTrainTask`),
DTSInfer and PEARL keep their other defaults; ``dtsinfer_blind`` is DTSInfer without ``z_c``, ``z_s`` and the
meta-prior (:data:`BLIND`), the task-blind control with DTSInfer's action penalty; ``dtsinfer_rank_one`` is DTSInfer
with rank-one Encoder1 factors (``task_factor="rank_one"``, PointNav's packaged setting: one reward gives the
distance to a hidden goal, which a diagonal factor cannot hold).

Training runs in chunks of ``--eval-every`` env steps; after each, the model and its replay buffer are saved in the
run folder and :func:`~sb3_dtsinfer.evaluate_adaptation` runs ``--episodes`` adaptation episodes from the prior,
``info_keys=("success",)``, on the first ``--curve-tasks`` held-out variations (the learning curve). A run started
again with the same settings (only ``--steps`` and ``--run-dir`` may differ) resumes from its last chunk. At the end
it evaluates all 50 held-out variations and ``--train-eval-tasks`` training variations (to tell a failure to learn
from a failure to generalise). PEARL is evaluated with its
reference's 2 exploration episodes before the reported ones, the others with none (DTSInfer re-infers after every
step; TD3 and ``dtsinfer_blind`` have nothing to infer).

Writes ``benchmarks/results/metaworld_ml1_<algo>_<task>_seed<seed>.json`` after every chunk (``"complete": false``
until the final evaluation): the settings, the learning curve, the final success (any step, last step) and return
per adaptation episode on test and training variations, the training seconds, env-steps/s and the machine.
``--table`` prints the finished runs' final evaluations as a markdown table (for ``docs/results.md``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3 import TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.noise import NormalActionNoise

from benchmarks.common import RESULTS, base_parser, parse_args, run_settings, write_result
from sb3_dtsinfer import PEARL, DTSInfer, evaluate_adaptation
from sb3_dtsinfer.common.evaluation import AdaptationResult
from sb3_dtsinfer.envs import RandomTrainTask

ENV_ID = "MetaWorldML1-v0"
ALGOS: dict[str, type[BaseAlgorithm]] = {
    "dtsinfer": DTSInfer,
    "dtsinfer_rank_one": DTSInfer,
    "dtsinfer_blind": DTSInfer,
    "pearl": PEARL,
    "td3": TD3,
}
#: Episodes before the reported ones in which the agent only collects context (PEARL's reference protocol).
EXPLORATION_EPISODES = {"dtsinfer": 0, "dtsinfer_rank_one": 0, "dtsinfer_blind": 0, "pearl": 2, "td3": 0}
#: ``dtsinfer_blind``: DTSInfer without ``z_c``, ``z_s`` and the meta-prior, a task-blind TD3 with DTSInfer's
#: ``action_l2`` penalty (SB3's TD3 has none, and its actor can saturate).
BLIND = {"use_task_inference": False, "use_state_inference": False, "use_meta_prior": False}
#: Settings that a run may change and still resume: the budget, the checkpoints' folder (``table``: recorded as a
#: setting by the runs before the shared harness).
RESUMABLE_CHANGES = ("steps", "run_dir", "table")


def make_env(algo: str, task: str, max_path_length: int) -> gym.Env:
    """The ML1 env; for TD3, on a random training variation per episode.

    :param algo: a key of :data:`ALGOS`
    :param task: the ML1 task name
    :param max_path_length: the episode length
    """
    env = gym.make(ENV_ID, task_name=task, max_path_length=max_path_length)
    return RandomTrainTask(env) if algo == "td3" else env


def make_model(algo: str, env: gym.Env, learning_starts: int, seed: int) -> BaseAlgorithm:
    """The model with the packaged Zoo entries' values.

    :param algo: a key of :data:`ALGOS`
    :param env: the training env
    :param learning_starts: random-action steps before training (DTSInfer, TD3); PEARL's initial data is one
        episode per training variation (``initial_episodes=1``, its entry's value)
    :param seed: the seed
    """
    if algo == "pearl":
        return PEARL("MlpPolicy", env, initial_episodes=1, policy_kwargs={"net_arch": [300, 300, 300]}, seed=seed)
    common = {"learning_starts": learning_starts, "policy_kwargs": {"net_arch": [400, 300]}, "seed": seed}
    if algo in ("dtsinfer", "dtsinfer_rank_one"):
        if algo == "dtsinfer_rank_one":  # a reward tells the distance to the hidden goal: a rank-one factor holds it
            common["policy_kwargs"] = {**common["policy_kwargs"], "task_factor": "rank_one"}
        return DTSInfer("MlpPolicy", env, context_batch_size=100, **common)
    if algo == "dtsinfer_blind":
        return DTSInfer("MlpPolicy", env, **BLIND, **common)
    n_actions = env.action_space.shape[0]
    noise = NormalActionNoise(np.zeros(n_actions), 0.1 * np.ones(n_actions))
    return TD3("MlpPolicy", env, action_noise=noise, **common)


def adaptation_record(result: AdaptationResult) -> dict[str, list[float]]:
    """Success (any step, last step) and mean return per adaptation episode, over the evaluated variations."""
    return {
        "success_any_step_by_episode": result.info_rate("success").tolist(),
        "success_last_step_by_episode": result.info_rate("success", final=True).tolist(),
        "return_by_episode": result.mean.tolist(),
    }


def evaluate(model: BaseAlgorithm, args: argparse.Namespace, tasks: list[Any]) -> dict[str, Any]:
    """:func:`evaluate_adaptation` on ``tasks`` with ``info_keys=("success",)``, as a JSON record.

    :param model: the model
    :param args: the command line
    :param tasks: the variations
    """
    env = gym.make(ENV_ID, task_name=args.task, max_path_length=args.max_path_length)
    env.reset(seed=args.seed)
    exploration = EXPLORATION_EPISODES[args.algo]
    result = evaluate_adaptation(
        model,
        env,
        n_episodes=exploration + args.episodes,
        tasks=tasks,
        exploration_episodes=exploration,
        info_keys=("success",),
    )
    return {"tasks": len(tasks), "exploration_episodes": exploration, **adaptation_record(result)}


def previous_record(out: Path, args: argparse.Namespace) -> dict[str, Any]:
    """The measurements of the run's result file where it was written with the same settings (less
    :data:`RESUMABLE_CHANGES`), else those of a new run.

    :param out: the result file
    :param args: the command line
    """
    record = json.loads(out.read_text()) if out.exists() else {}

    def fixed(settings: dict[str, Any]) -> dict[str, Any]:
        return {key: value for key, value in settings.items() if key not in RESUMABLE_CHANGES}

    if fixed(record.get("settings", {})) != fixed(run_settings(args)):
        return {"env": ENV_ID, "curve": [], "train_seconds": 0.0}
    return {key: value for key, value in record.items() if key not in ("settings", "machine")}


def resume_or_start(args: argparse.Namespace, folder: Path, record: dict[str, Any]) -> BaseAlgorithm:
    """The model of the run's last chunk with its replay buffer, or a new one.

    :param args: the command line
    :param folder: the run folder
    :param record: the run's record (its ``curve`` says which chunk the checkpoint holds)
    """
    env = make_env(args.algo, args.task, args.max_path_length)
    checkpoint = folder / "model.zip"
    if not record["curve"] or not checkpoint.exists():
        record["curve"] = []
        return make_model(args.algo, env, args.learning_starts, args.seed)
    model = ALGOS[args.algo].load(checkpoint, env=env)
    model.load_replay_buffer(folder / "replay_buffer.pkl")
    print(f"resumed at {model.num_timesteps} steps from {checkpoint}")
    return model


def save_checkpoint(model: BaseAlgorithm, folder: Path) -> None:
    """The model and its replay buffer, each written under a temporary name first."""
    for name, save in (("model.zip", model.save), ("replay_buffer.pkl", model.save_replay_buffer)):
        partial = folder / f"partial_{name}"
        save(partial)
        partial.replace(folder / name)


def fractions(values: list[float]) -> str:
    """``a / b / c`` with two decimals."""
    return " / ".join(f"{value:.2f}" for value in values)


def markdown_table(results: Path = RESULTS) -> str:
    """The finished runs' final evaluations as a markdown table (``--table``), one row per run and split."""
    lines = [
        "| run | split (variations) | success, any step, ep. 1 / 2 / 3 | success, last step | return | env-steps/s |",
        "|---|---|---|---|---|---|",
    ]
    for path in sorted(results.glob("metaworld_ml1_*.json")):
        record = json.loads(path.read_text())
        if not record.get("complete"):
            continue
        settings = record["settings"]
        name = f"{settings['algo']} {settings['task']} seed {settings['seed']}, {record['steps'] // 1000}k"
        for split in ("test", "train"):
            result = record[split]
            returns = " / ".join(f"{value:.0f}" for value in result["return_by_episode"])
            lines.append(
                f"| {name} | {split} ({result['tasks']}) | {fractions(result['success_any_step_by_episode'])} | "
                f"{fractions(result['success_last_step_by_episode'])} | {returns} | {record['env_steps_per_s']} |"
            )
    return "\n".join(lines)


def main() -> None:
    out_help = "the result file (default: benchmarks/results/metaworld_ml1_<algo>_<task>_seed<seed>.json)"
    parser = base_parser(__doc__, None, out_help, seed=0)
    parser.add_argument("--algo", choices=list(ALGOS), default="dtsinfer")
    parser.add_argument("--task", default="reach-v3", help="an ML1 task name")
    parser.add_argument("--steps", type=int, default=200_000)
    parser.add_argument("--learning-starts", type=int, default=25_000, help="DTSInfer, TD3 (the Zoo entries')")
    parser.add_argument("--max-path-length", type=int, default=500, help="episode length (the benchmark's: 500)")
    parser.add_argument("--eval-every", type=int, default=50_000, help="env steps per chunk (checkpoint + curve)")
    parser.add_argument("--curve-tasks", type=int, default=10, help="held-out variations of the learning curve")
    parser.add_argument("--train-eval-tasks", type=int, default=10, help="training variations of the final eval")
    parser.add_argument("--episodes", type=int, default=3, help="reported adaptation episodes per variation")
    parser.add_argument("--run-dir", type=Path, default=Path("runs/metaworld"), help="checkpoints (not committed)")
    parser.add_argument("--table", action="store_true", help="print the finished runs' table and exit")
    args = parse_args(parser)
    if args.table:
        print(markdown_table())
        return
    name = f"{args.algo}_{args.task}_seed{args.seed}"
    folder = args.run_dir / name
    folder.mkdir(parents=True, exist_ok=True)
    out = args.out or RESULTS / f"metaworld_ml1_{name}.json"
    record = previous_record(out, args)
    if record.get("complete") and record["steps"] >= args.steps:
        print(f"{out} is complete at {record['steps']} steps")
        return
    record.update(steps=args.steps, complete=False)
    model = resume_or_start(args, folder, record)
    probe = gym.make(ENV_ID, task_name=args.task, max_path_length=args.max_path_length).unwrapped
    test_tasks, train_tasks = list(probe.test_tasks), list(probe.train_tasks)
    while model.num_timesteps < args.steps:
        chunk = min(args.eval_every, args.steps - model.num_timesteps)
        start = time.perf_counter()
        model.learn(chunk, reset_num_timesteps=model.num_timesteps == 0, progress_bar=False)
        record["train_seconds"] += time.perf_counter() - start
        save_checkpoint(model, folder)
        point = {"steps": model.num_timesteps, **evaluate(model, args, test_tasks[: args.curve_tasks])}
        record["curve"].append(point)
        record["env_steps_per_s"] = round(model.num_timesteps / record["train_seconds"], 2)
        write_result(out, record, args)
        print(json.dumps(point))
    record["test"] = evaluate(model, args, test_tasks)
    record["train"] = evaluate(model, args, train_tasks[: args.train_eval_tasks])
    record["complete"] = True
    write_result(out, record, args)
    print(json.dumps({key: record[key] for key in ("test", "train", "env_steps_per_s")}))


if __name__ == "__main__":
    main()
