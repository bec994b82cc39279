"""Meta-test evaluation of a saved model from the command line, clean or under the paper's sensor noise.

``python -m sb3_dtsinfer.evaluate --model PATH --env ID [--n-episodes 3] [--noise none|gaussian|stride|dropout|all]
[--tasks test|train] [--std 0.1] [--p 0.2] [--seed 0] [--out results.json]``

For each noise setting it runs :func:`~sb3_dtsinfer.evaluate_adaptation` on the env's test tasks (each task from the
prior, ``--n-episodes`` episodes with the posterior carried over) and prints the mean return (and its standard
deviation over tasks) per adaptation episode in one table. ``--tasks train`` measures the training tasks instead (the
paper's Table I reports those). ``--noise all`` runs clean, per-step Gaussian, random stride and dropout side by side
(the paper's noise experiment). ``--out`` writes JSON and a CSV beside it.
"""

from __future__ import annotations

import argparse
import csv
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
from rich.console import Console
from rich.table import Table
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.utils import check_for_correct_spaces, set_random_seed

from sb3_dtsinfer.common.env_utils import (
    as_vec_env,
    check_same_task_family,
    first_tasks,
    model_zip,
    positive_int,
    train_tasks_of,
)
from sb3_dtsinfer.common.evaluation import AdaptationResult, evaluate_adaptation
from sb3_dtsinfer.envs import GaussianObservationNoise, ObservationDropout, RandomStrideObservationNoise
from sb3_dtsinfer.registry import ALGORITHMS

#: The noise settings of ``--noise`` (``all`` runs every one of them, as :mod:`sb3_dtsinfer.reproduce` does).
NOISE_MODELS = ("none", "gaussian", "stride", "dropout")
#: The task splits of ``--tasks``: the held-out (meta-test) tasks, or the training tasks.
TASK_SPLITS = ("test", "train")


def noise_wrapper(noise: str, std: float, p: float) -> Callable[[gym.Env], gym.Env]:
    """The function that wraps an env in the noise model ``noise`` (identity for ``"none"``)."""
    wrappers: dict[str, Callable[[gym.Env], gym.Env]] = {
        "none": lambda env: env,
        "gaussian": lambda env: GaussianObservationNoise(env, std),
        "stride": lambda env: RandomStrideObservationNoise(env, std),
        "dropout": lambda env: ObservationDropout(env, p),
    }
    if noise not in wrappers:
        raise ValueError(f"noise must be one of {NOISE_MODELS} or 'all', got {noise!r}")
    return wrappers[noise]


def evaluate_under_noise(
    model: Any,
    env_id: str,
    noises: list[str],
    n_episodes: int = 3,
    std: float = 0.1,
    p: float = 0.2,
    seed: int = 0,
    n_tasks: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    env_wrapper: Callable[[gym.Env], gym.Env] | None = None,
    exploration_episodes: int = 0,
    task_split: str = "test",
    n_repeats: int = 1,
) -> dict[str, AdaptationResult]:
    """:func:`evaluate_adaptation` of ``model`` on the test (or training) tasks of ``env_id`` under each noise setting.

    :param model: a loaded meta-RL model (or a baseline, see :func:`~sb3_dtsinfer.evaluate_adaptation`)
    :param env_id: a registered multi-task env id
    :param noises: noise settings (names of :data:`NOISE_MODELS`)
    :param n_episodes: adaptation episodes per task
    :param std: noise std of ``gaussian`` and ``stride``
    :param p: dropout probability of ``dropout``
    :param seed: seed of the env resets and of the noise
    :param n_tasks: evaluate the first ``n_tasks`` test tasks (``None``: all)
    :param env_kwargs: extra ``gym.make`` keyword arguments
    :param env_wrapper: a wrapper put around the noisy env (e.g. :class:`~sb3_dtsinfer.envs.RL2Wrapper` for RL^2)
    :param exploration_episodes: episodes that only explore before the posterior is inferred (PEARL's: 2)
    :param task_split: ``"test"``: the held-out (meta-test) tasks; ``"train"``: the training tasks (the paper's Table I
        reports training-task returns)
    :param n_repeats: evaluations of each setting, one after another (see :func:`evaluate_adaptation`)
    :return: one :class:`AdaptationResult` per noise setting
    """
    if task_split not in TASK_SPLITS:
        raise ValueError(f"task_split must be one of {TASK_SPLITS}, got {task_split!r}")
    results = {}
    for noise in noises:
        env = noise_wrapper(noise, std, p)(gym.make(env_id, **(env_kwargs or {})))
        if env_wrapper is not None:
            env = env_wrapper(env)
        check_model_fits_env(model, env)
        env.reset(seed=seed)
        tasks = first_tasks(getattr(env.unwrapped, f"{task_split}_tasks"), n_tasks)
        results[noise] = evaluate_adaptation(
            model,
            env,
            n_episodes=n_episodes,
            tasks=tasks,
            exploration_episodes=exploration_episodes,
            n_repeats=n_repeats,
        )
    return results


def results_table(results: dict[str, AdaptationResult], title: str) -> Table:
    """A rich table: one row per noise setting, one column per adaptation episode (mean +- std over tasks)."""
    n_episodes = next(iter(results.values())).returns.shape[1]
    table = Table(title=title)
    table.add_column("noise")
    table.add_column("tasks", justify="right")
    for episode in range(1, n_episodes + 1):
        table.add_column(f"episode {episode}", justify="right")
    for noise, result in results.items():
        cells = [f"{mean:.2f} +- {std:.2f}" for mean, std in zip(result.mean, result.std, strict=True)]
        table.add_row(noise, str(len(result.tasks)), *cells)
    return table


def write_results(results: dict[str, AdaptationResult], out: Path, metadata: dict[str, Any]) -> Path:
    """Write ``out`` (JSON: metadata, per-noise summaries and per-task returns) and a CSV beside it; returns the CSV."""
    report = {
        **metadata,
        "results": {
            noise: {**result.summary(), "returns": result.returns.tolist(), "tasks": result.tasks}
            for noise, result in results.items()
        },
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1))
    csv_path = out.with_suffix(".csv")
    with csv_path.open("w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(["noise", "episode", "mean_return", "std_return", "n_tasks"])
        for noise, result in results.items():
            for episode, (mean, std) in enumerate(zip(result.mean, result.std, strict=True), start=1):
                writer.writerow([noise, episode, f"{mean:.6g}", f"{std:.6g}", len(result.tasks)])
    return csv_path


def check_model_fits_env(model: BaseAlgorithm, env: gym.Env) -> None:
    """``ValueError`` when ``model`` was trained on other spaces or another task family than ``env``'s."""
    check_for_correct_spaces(env, model.observation_space, model.action_space)
    check_same_task_family(getattr(model, "train_tasks", None), train_tasks_of(as_vec_env(env), require=False))


def main(argv: list[str] | None = None) -> dict[str, AdaptationResult]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", required=True, type=model_zip, help="a saved model zip")
    parser.add_argument("--env", required=True, help="a multi-task env id, e.g. MultiTaskPointNav-v0")
    parser.add_argument("--algo", default="dtsinfer", choices=sorted(ALGORITHMS))
    parser.add_argument("--n-episodes", type=positive_int, default=3, help="adaptation episodes per task")
    parser.add_argument("--n-tasks", type=positive_int, default=None, help="the first N tasks (default: all)")
    parser.add_argument(
        "--tasks", default="test", choices=TASK_SPLITS, help="the held-out (test) or the training tasks"
    )
    parser.add_argument(
        "--exploration-episodes", type=int, default=0, help="episodes that only explore (PEARL's protocol: 2)"
    )
    parser.add_argument("--noise", default="none", choices=[*NOISE_MODELS, "all"])
    parser.add_argument("--std", type=float, default=0.1, help="noise std (gaussian, stride)")
    parser.add_argument("--p", type=float, default=0.2, help="dropout probability")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="auto")
    parser.add_argument("--out", type=Path, default=None, help="write JSON here and a CSV beside it")
    args = parser.parse_args(argv)
    set_random_seed(args.seed)  # the posterior-sampling noise and the noise models: reproducible runs
    model = ALGORITHMS[args.algo].load(args.model, device=args.device)
    noises = list(NOISE_MODELS) if args.noise == "all" else [args.noise]
    results = evaluate_under_noise(
        model,
        args.env,
        noises,
        args.n_episodes,
        args.std,
        args.p,
        args.seed,
        args.n_tasks,
        exploration_episodes=args.exploration_episodes,
        task_split=args.tasks,
    )
    title = f"{args.model.name} on {args.env} ({args.tasks} tasks): mean return by adaptation episode (std over tasks)"
    Console(width=140).print(results_table(results, title))
    if args.out is not None:
        metadata = {key: str(value) if isinstance(value, Path) else value for key, value in vars(args).items()}
        csv_path = write_results(results, args.out, metadata)
        print(f"wrote {args.out} and {csv_path}")
    return results


if __name__ == "__main__":
    main()
