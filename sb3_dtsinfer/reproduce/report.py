"""Writing the report of the finished runs: ``results.csv``, ``report.md`` (its tables:
:mod:`~sb3_dtsinfer.reproduce.tables`) and the plots."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from sb3_dtsinfer.noise_evaluation import NOISE_MODELS
from sb3_dtsinfer.reproduce.cells import (
    CELL_LEGEND,
    action_l2_note,
    eval_sd,
    info_rates_of,
    recorded_info_keys,
    repeated_evaluation_note,
    returns_of,
    short_name,
)
from sb3_dtsinfer.reproduce.plan import (
    EXPLORATION_EPISODES,
    GRADIENT_META_SHORT,
    N_EPISODES,
    PEARL_SHORT_INITIAL_BUDGETS,
    PEARL_SHORT_INITIAL_EPISODES,
)
from sb3_dtsinfer.reproduce.results import EVALUATIONS, RunResult
from sb3_dtsinfer.reproduce.tables import (
    PER_SEED_SENTENCE,
    READOUT_SENTENCE,
    SPLIT_HEADINGS,
    SUMMARY_SENTENCE,
    TABLES,
    TRAIN_TASK_TABLES,
    budget_heading,
    env_steps,
    experiment_results,
    info_rate_table,
    per_seed_table,
    readout_table,
    short_runs_sentence,
    summary_table,
)


def write_results_csv(results: Sequence[RunResult], path: Path) -> Path:
    """One row per run: algo, env, seed, budget, steps, the clean return by adaptation episode on the held-out tasks
    and on the training tasks (empty where not measured), the last held-out episode's return under each noise model,
    the sample standard deviation (``ddof=1``) of the last episode's return over the repeated evaluations clean and
    under each noise model (empty where not measured), the number of tasks, the training wall time, the torch threads
    it trained with and DTSInfer's ``action_l2`` (empty for the other algorithms and where not recorded); and where
    some run recorded info keys (``success``), per key the clean held-out rate by adaptation episode at any step
    (``<key>_ep<k>``) and at the last step (``final_<key>_ep<k>``), empty for the runs without it.

    :param results: the runs' results
    :param path: the CSV file to write
    :return: ``path``
    """
    episodes = [f"return_ep{episode}" for episode in range(1, N_EPISODES + 1)]
    train_episodes = [f"train_return_ep{episode}" for episode in range(1, N_EPISODES + 1)]
    noisy = [f"{noise}_ep{N_EPISODES}" for noise in NOISE_MODELS[1:]]
    spreads = [f"{noise}_ep{N_EPISODES}_eval_sd" for noise in NOISE_MODELS]
    header = ["algo", "env", "seed", "budget", "steps", *episodes, *train_episodes, *noisy, *spreads]
    header += ["n_tasks", "wall_seconds", "torch_threads", "action_l2"]
    keys = recorded_info_keys(results)
    header += [f"{prefix}{key}_ep{e}" for key in keys for prefix in ("", "final_") for e in range(1, N_EPISODES + 1)]
    with path.open("w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(header)
        for result in results:
            spec = result.spec
            clean = [f"{value:.6g}" for value in result.returns["none"]]
            train = [f"{value:.6g}" for value in result.train_returns] if result.train_returns else [""] * N_EPISODES
            last = [f"{result.returns[noise][-1]:.6g}" for noise in NOISE_MODELS[1:]]
            sds = ["" if (sd := eval_sd(result, noise)) is None else f"{sd:.6g}" for noise in NOISE_MODELS]
            row = [spec.algo, spec.env, spec.seed, spec.budget, result.steps, *clean, *train, *last, *sds]
            row += [result.n_tasks, f"{result.wall_seconds:.1f}", result.torch_threads]
            row += ["" if result.action_l2 is None else f"{result.action_l2:g}", *info_cells(result, keys)]
            writer.writerow(row)
    return path


def info_cells(result: RunResult, keys: Sequence[str]) -> list[str]:
    """The CSV cells of a run's info rates: per key, by adaptation episode at any step and at the last step (empty
    where the run did not record the key).

    :param result: a run's result
    :param keys: the info keys of the CSV's columns
    """
    cells: list[str] = []
    for key in keys:
        for final in (False, True):
            rates = info_rates_of([result], key, final)[0]
            cells += [f"{rate:.6g}" for rate in rates] or [""] * N_EPISODES
    return cells


def outlier_linthresh(values: Sequence[np.ndarray], factor: float = 20.0) -> float | None:
    """A symmetric-log threshold (the median magnitude) when some value is ``factor`` times beyond it, else ``None``.

    One run that diverged (a point running away scores -10^4) would otherwise flatten every other curve.

    :param values: the plotted values
    :param factor: how far beyond the median magnitude a value is an outlier
    :return: the threshold, or ``None`` for a linear axis
    """
    magnitudes = np.abs(np.concatenate([np.ravel(value) for value in values]))
    typical = float(np.median(magnitudes))
    return typical if typical > 0 and magnitudes.max() > factor * typical else None


def write_plots(results: Sequence[RunResult], out: Path) -> list[Path]:
    """Per env: learning curves (seed bands) and adaptation curves; per env with noise results: noise bars.

    :param results: the runs' results
    :param out: the output folder (the runs' ``evaluations.npz`` below it; the PNGs go there)
    :return: the plots' files
    """
    from sb3_dtsinfer.figures import plot_adaptation, plot_learning_curves, plot_noise_bars

    paths = []
    for env in sorted({r.spec.env for r in results}):
        runs = [r for r in results if r.spec.env == env]
        algos = sorted({r.spec.algo for r in runs})
        curves = {algo: [out / r.spec.folder / EVALUATIONS for r in runs if r.spec.algo == algo] for algo in algos}
        by_seed = {algo: np.array([r.returns["none"] for r in runs if r.spec.algo == algo]) for algo in algos}
        linthresh = outlier_linthresh([np.ravel(r.curve.results) for r in runs] + list(by_seed.values()))
        paths.append(plot_learning_curves(curves, out / f"learning_{short_name(env)}.png", symlog_linthresh=linthresh))
        paths.append(plot_adaptation(by_seed, out / f"adaptation_{short_name(env)}.png", symlog_linthresh=linthresh))
        noise = {algo: {n: returns_of(runs, algo, env, n) for n in NOISE_MODELS} for algo in algos}
        paths.append(plot_noise_bars(noise, out / f"noise_{short_name(env)}.png", ylabel="return, last episode"))
    return paths


#: What the bands and error bars of :func:`write_plots`' figures are.
PLOT_SENTENCE = (
    "Bands and error bars: one population standard deviation (ddof 0) over the seeds either side of their mean (with "
    "2 seeds, half the distance between them); they are not confidence intervals."
)


def exploration_sentence(exploration_episodes: int) -> str:
    """How many of the protocol's episodes only explore, in words.

    :param exploration_episodes: the protocol's episodes that only explore
    """
    if exploration_episodes == 0:
        return "every episode is reported, none only explores"
    return f"the first {exploration_episodes} only explore"


def write_report(results: Sequence[RunResult], experiments: Sequence[str], out: Path) -> Path:
    """``out/report.md``: one section per experiment (budget in its heading), the plots, the run list.

    :param results: the runs' results
    :param experiments: names of :data:`~sb3_dtsinfer.reproduce.plan.EXPERIMENTS`, in the report's order
    :param out: the output folder
    :return: the report's file
    """
    lines = [
        "# DTS-Infer reproduction report",
        "",
        "Written by `python -m sb3_dtsinfer.reproduce`. Every number was measured by the runs listed in "
        "`results.csv`; the paper's numbers are quoted from its Tables I and II (1M steps).",
        "",
        f"Evaluation protocol: {N_EPISODES} episodes on each held-out (meta-test) task, one after another from the "
        "prior; DTSInfer re-infers its posterior after every step (its default `test_context_update`), PEARL "
        f"after each episode (the reference's); {exploration_sentence(EXPLORATION_EPISODES)} "
        "(`exploration_episodes`; PEARL's reference explores 2 and reports the next one). The paper's Tables I "
        "and II report training-task returns; each table here is given on held-out tasks and, where it has a "
        "paper counterpart or a navigation curve, on as many training tasks with the same protocol. PEARL runs "
        "the reference's collection schedule and initial data (2000 steps per training task on the MuJoCo envs); "
        f"on the {' and '.join(PEARL_SHORT_INITIAL_BUDGETS)} budgets the initial data is "
        f"{PEARL_SHORT_INITIAL_EPISODES} episode per training task instead. {short_runs_sentence()} "
        "MAML and ProMP adapt by inner gradient steps: their episode k is the mean return of a batch of "
        "trajectories after k - 1 steps; below the paper budget an iteration has "
        f"{GRADIENT_META_SHORT['meta_batch_size']} tasks x {GRADIENT_META_SHORT['rollouts_per_task']} trajectories "
        "instead of the references' 40 x 20. These methods need about 1e8 env steps in their papers (1.6e8 and "
        "3.2e8 in the packaged entries), far beyond the budgets here. `oracle` is TD3 trained and evaluated on envs "
        "that show it the task (`oracle=True`): an upper bound, not a meta-RL method.",
        "",
        CELL_LEGEND,
        "",
    ]
    if any(r.spec.algo == "dtsinfer" for r in results):
        lines += ["## Summary: ours against the paper", "", SUMMARY_SENTENCE, "", *summary_table(results), ""]
        envs = sorted({r.spec.env for r in results})
        for note in (repeated_evaluation_note(results, envs), action_l2_note(results)):
            lines += [] if note is None else [note, ""]
    for experiment in experiments:
        subset, algos, envs = experiment_results(results, experiment)
        if not subset:
            continue
        table, sentence = TABLES[experiment]
        lines += [f"## {experiment} ({budget_heading(subset)})", "", sentence, ""]
        for task_split in ("test", "train") if experiment in TRAIN_TASK_TABLES else ("test",):
            lines += [f"{SPLIT_HEADINGS[task_split]}:", "", *table(subset, algos, envs, task_split), ""]
            repeated = repeated_evaluation_note(subset, envs) if task_split == "train" else None
            lines += [] if repeated is None else [repeated, ""]
        for key in recorded_info_keys(subset):
            lines += [
                f"Rate of `{key}` in the last adaptation episode on the held-out tasks, at any step and at its last "
                "step, over the seeds that recorded it:",
                "",
                *info_rate_table(subset, algos, envs, key),
                "",
            ]
        note = action_l2_note(subset)
        lines += [] if note is None else [note, ""]
    if readouts := readout_table(results):
        lines += ["## Task read-out during training", "", READOUT_SENTENCE, "", *readouts, ""]
    lines += ["## Per seed", "", PER_SEED_SENTENCE, ""]
    for env in sorted({r.spec.env for r in results}):
        lines += [f"### {env_steps(results, env)}", "", *per_seed_table(results, env), ""]
        repeated = repeated_evaluation_note(results, [env])
        lines += [] if repeated is None else [repeated, ""]
    lines += ["## Plots", "", PLOT_SENTENCE, ""]
    for env in sorted({r.spec.env for r in results}):
        name = short_name(env)
        lines += [f"### {name}", "", f"![learning curves](learning_{name}.png)"]
        lines += [f"![adaptation](adaptation_{name}.png)", f"![noise](noise_{name}.png)", ""]
    total = sum(r.wall_seconds for r in results)
    lines += ["## Runs", "", f"{len(results)} runs, {total / 60:.1f} min of training in all (see `results.csv`).", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
