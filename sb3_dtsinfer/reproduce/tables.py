"""The tables of the report: one per experiment (held-out and training tasks), each cell a statistic over seeds
(:mod:`~sb3_dtsinfer.reproduce.cells`), the paper's numbers beside ours, the per-seed tables, and the sentences naming
each table's budget."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable, Sequence

from sb3_dtsinfer.envs import ENV_IDS
from sb3_dtsinfer.noise_evaluation import NOISE_MODELS
from sb3_dtsinfer.reproduce.cells import (
    REPEATED_EVALUATION_MARK,
    algo_label,
    cell,
    env_label,
    episodes_cell,
    eval_sd,
    info_rates_of,
    mean_and_ci,
    noise_cell,
    repeats_first_evaluation,
    runs_of,
    short_name,
)
from sb3_dtsinfer.reproduce.plan import (
    EXPERIMENTS,
    N_EPISODES,
    N_REPEATS,
    PAPER_ABLATION,
    PAPER_COMPARISON,
    RELABEL_PROBABILITY,
    SHORT_RUNS,
    VARIANTS,
)
from sb3_dtsinfer.reproduce.results import RunResult


def info_rate_table(results: Sequence[RunResult], algos: list[str], envs: list[str], key: str) -> list[str]:
    """Per algorithm and env, the held-out rate of ``key`` in the last adaptation episode at any step and at its last
    step (:func:`mean_and_ci` over the seeds that recorded it).

    :param results: the experiment's results
    :param algos: its algorithms that have results
    :param envs: its envs that have results
    :param key: an info key of :func:`recorded_info_keys`
    :return: the table's markdown lines
    """
    header = ["algo", *(f"{short_name(env)} {kind}" for env in envs for kind in ("any step", "last step"))]
    rows = [
        [
            algo_label(results, algo),
            *(
                mean_and_ci([rates[-1] for rates in info_rates_of(runs_of(results, algo, env), key, final) if rates])
                for env in envs
                for final in (False, True)
            ),
        ]
        for algo in algos
    ]
    return markdown_table(header, rows)


def env_steps(results: Sequence[RunResult], env: str) -> str:
    """``AntGoal 300,000 steps (pearl 45,000)``: the steps most of ``env``'s runs trained, and the algorithms that
    trained another number.

    :param results: runs, some of them on ``env``
    :param env: an env id
    :return: the steps of its runs
    """
    by_algo = {r.spec.algo: r.steps for r in results if r.spec.env == env}
    usual = Counter(by_algo.values()).most_common(1)[0][0]
    others = ", ".join(f"{algo} {n:,}" for algo, n in sorted(by_algo.items()) if n != usual)
    return f"{short_name(env)} {usual:,} steps" + (f" ({others})" if others else "")


def budget_heading(results: Sequence[RunResult]) -> str:
    """``budget small: PointNav 50,000 steps; 2 seeds``: what the numbers of a table were measured at.

    :param results: the table's results (not empty)
    :return: the heading's budget part
    """
    n_seeds = len({r.spec.seed for r in results})
    spent = ", ".join(env_steps(results, env) for env in sorted({r.spec.env for r in results}))
    return f"budget {results[0].spec.budget}: {spent}; {n_seeds} seed{'s' if n_seeds > 1 else ''}"


def short_runs_sentence() -> str:
    """The sentence that names the runs which train fewer steps than their budget (:data:`SHORT_RUNS`)."""
    runs = "; ".join(
        f"{algo} on {short_name(env)} at the {budget} budget: {steps:,} steps"
        + "".join(f", {key} {value}" for key, value in flags.items())
        for (budget, algo, env), (steps, flags) in sorted(SHORT_RUNS.items())
    )
    return f"Runs below their budget's steps, which one CPU session cannot afford (see `reproduce/plan.py`): {runs}."


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    """A markdown table.

    :param header: the column names
    :param rows: the cells of each row
    :return: its lines
    """
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header), *("| " + " | ".join(r) + " |" for r in rows)]


def comparison_table(results: Sequence[RunResult], algos: list[str], envs: list[str], task_split: str) -> list[str]:
    """The comparison (Table I): per env, the last episode's return of each algorithm and the paper's.

    :param results: the experiment's results (see :func:`experiment_results`)
    :param algos: its algorithms that have results
    :param envs: its envs that have results
    :param task_split: ``"test"`` (held-out) or ``"train"`` tasks
    :return: the table's markdown lines
    """
    header = ["env", *(f"{algo_label(results, algo)} (ours)" for algo in algos)]
    header += ["DTS-Infer (paper, 1M)", "PEARL (paper, 1M)"]
    rows = [
        [env_label(results, env, task_split), *(cell(results, algo, env, task_split=task_split) for algo in algos)]
        + [str(value) for value in PAPER_COMPARISON.get(env, ("-", "-"))]
        for env in envs
    ]
    return markdown_table(header, rows)


def ablation_table(results: Sequence[RunResult], algos: list[str], envs: list[str], task_split: str) -> list[str]:
    """The ablation (Table II): per variant, the last episode's return on each env and the paper's.

    :param results: the experiment's results (see :func:`experiment_results`)
    :param algos: its algorithms that have results
    :param envs: its envs that have results
    :param task_split: ``"test"`` (held-out) or ``"train"`` tasks
    :return: the table's markdown lines
    """
    header = ["variant", *(f"{env_label(results, env, task_split)} (ours)" for env in envs), "CheetahVel (paper, 1M)"]
    rows = [
        [
            algo_label(results, algo),
            *(cell(results, algo, env, task_split=task_split) for env in envs),
            str(PAPER_ABLATION.get(algo, "-")),
        ]
        for algo in algos
    ]
    return markdown_table(header, rows)


def navigation_table(results: Sequence[RunResult], algos: list[str], envs: list[str], task_split: str) -> list[str]:
    """The navigation: per algorithm, the return of each adaptation episode on the first env.

    :param results: the experiment's results (see :func:`experiment_results`)
    :param algos: its algorithms that have results
    :param envs: its envs that have results
    :param task_split: ``"test"`` (held-out) or ``"train"`` tasks
    :return: the table's markdown lines
    """
    header = ["algo", *(f"episode {episode}" for episode in range(1, N_EPISODES + 1))]
    rows = [
        [
            algo_label(results, algo),
            *(cell(results, algo, envs[0], episode=e, task_split=task_split) for e in range(N_EPISODES)),
        ]
        for algo in algos
    ]
    return markdown_table(header, rows)


def noise_table(results: Sequence[RunResult], algos: list[str], envs: list[str], task_split: str) -> list[str]:
    """The noise: per algorithm, the last episode's return on the first env under each noise model.

    :param results: the experiment's results (see :func:`experiment_results`)
    :param algos: its algorithms that have results
    :param envs: its envs that have results
    :param task_split: ``"test"`` only: noise is measured on the held-out tasks
    :return: the table's markdown lines
    """
    header = ["algo", *NOISE_MODELS]
    rows = [
        [algo_label(results, algo), *(noise_cell(results, algo, envs[0], noise) for noise in NOISE_MODELS)]
        for algo in algos
    ]
    return markdown_table(header, rows)


#: The algorithms of :func:`summary_table`, beside the paper's two.
SUMMARY_ALGOS = ("dtsinfer", "pearl")
#: What :func:`summary_table` shows, for the report's summary section and the README.
SUMMARY_SENTENCE = (
    "Every family's last adaptation episode of DTSInfer and PEARL on held-out and on training tasks, beside the "
    "paper's Table I (1M steps, training tasks); the README's table is this one."
)


def summary_table(results: Sequence[RunResult]) -> list[str]:
    """Ours against the paper, one row per env with DTSInfer runs: the steps and seeds, the paper's DTS-Infer and
    PEARL, and the last episode's return of DTSInfer and PEARL on held-out and training tasks.

    :param results: the runs' results
    :return: the table's markdown lines
    """
    envs = [env for env in ENV_IDS if runs_of(results, "dtsinfer", env)]
    header = ["env", "steps; seeds", "paper: DTS-Infer / PEARL (1M, training)"]
    header += [f"{algo_label(results, algo)}: {split}" for algo in SUMMARY_ALGOS for split in ("held-out", "training")]
    rows = []
    for env in envs:
        paper = " / ".join(str(value) for value in PAPER_COMPARISON[env]) if env in PAPER_COMPARISON else "none"
        steps = env_steps(results, env).removeprefix(f"{short_name(env)} ")
        row = [env_label(results, env, "train"), f"{steps}; {len(runs_of(results, 'dtsinfer', env))} seeds", paper]
        row += [cell(results, algo, env, task_split=split) for algo in SUMMARY_ALGOS for split in ("test", "train")]
        rows.append(row)
    return markdown_table(header, rows)


def per_seed_table(results: Sequence[RunResult], env: str) -> list[str]:
    """One row per run of ``env`` (algorithms in the order of
    :data:`~sb3_dtsinfer.reproduce.plan.VARIANTS`, then seeds): the clean held-out and training-task returns by
    adaptation episode, episode 3 on the held-out tasks under each noise model, :func:`eval_sd` of the clean episode 3,
    the training wall time and torch threads; a training cell that :func:`repeats_first_evaluation` carries
    :data:`REPEATED_EVALUATION_MARK`.

    :param results: the runs' results
    :param env: an env id
    :return: the table's markdown lines
    """
    runs = sorted(
        (r for r in results if r.spec.env == env), key=lambda r: (list(VARIANTS).index(r.spec.algo), r.spec.seed)
    )
    episodes = " / ".join(str(episode) for episode in range(1, N_EPISODES + 1))
    header = [
        "algo",
        "seed",
        f"held-out, ep. {episodes}",
        f"training, ep. {episodes}",
        f"noise, ep. {N_EPISODES}: {' / '.join(NOISE_MODELS[1:])}",
        f"eval sd, ep. {N_EPISODES}",
        "train s",
        "threads",
    ]
    rows = [
        [
            algo_label(results, r.spec.algo),
            str(r.spec.seed),
            episodes_cell(r.returns["none"]),
            episodes_cell(r.train_returns) + (REPEATED_EVALUATION_MARK if repeats_first_evaluation(r) else ""),
            " / ".join(f"{r.returns[noise][-1]:.1f}" for noise in NOISE_MODELS[1:]),
            "-" if (sd := eval_sd(r, "none")) is None else f"{sd:.1f}",
            f"{r.wall_seconds:.0f}",
            str(r.torch_threads),
        ]
        for r in runs
    ]
    return markdown_table(header, rows)


#: The sentence above the tables of :func:`per_seed_table`.
PER_SEED_SENTENCE = (
    f"Each run's own numbers, one decimal: held-out returns are the mean of its {N_REPEATS} evaluations, "
    "training-task returns one evaluation, noise columns episode "
    f"{N_EPISODES} on the held-out tasks (mean of {N_REPEATS} evaluations), `eval sd` the sample standard deviation "
    f"(ddof 1) of the clean episode {N_EPISODES} over the held-out evaluations, `train s` the training wall time "
    "(`wall_seconds`: the whole training process, its evaluations during training included, which depends on what "
    "ran beside it) and `threads` the torch threads it trained with."
)


#: The sentence above :func:`readout_table`.
READOUT_SENTENCE = (
    "How well the task can be read back from the latent during training: `meta_eval/task_readout_r2`, which "
    "`MetaEvalCallback` logs at every evaluation (each run's `train.log`), the leave-one-out 3-nearest-neighbour "
    "R^2 of the task parameters from the posterior means after the last adaptation episode, on the run's held-out "
    "tasks (1: the latent names the task; 0 or below: it does not). Runs whose evaluations logged none (fewer than "
    "4 tasks, or no task latent) are not listed; an evaluation at the end of a run that stopped before the logger's "
    "next dump has none."
)


def readout_table(results: Sequence[RunResult]) -> list[str]:
    """One row per run with logged task read-outs (envs in order, algorithms in the order of
    :data:`~sb3_dtsinfer.reproduce.plan.VARIANTS`, then seeds): the R^2 at each evaluation, its steps, the last.

    :param results: the runs' results
    :return: the table's markdown lines (none where no run logged a read-out)
    """
    runs = sorted(
        (r for r in results if r.task_readouts),
        key=lambda r: (r.spec.env, list(VARIANTS).index(r.spec.algo), r.spec.seed),
    )
    header = ["run", "env", "seed", "R^2 at each evaluation", "at steps", "last"]
    rows = [
        [
            algo_label(results, r.spec.algo),
            short_name(r.spec.env),
            str(r.spec.seed),
            " / ".join(f"{value:.2f}" for _, value in r.task_readouts),
            " / ".join(f"{int(step) // 1000}k" for step, _ in r.task_readouts),
            f"{r.task_readouts[-1][1]:.2f}",
        ]
        for r in runs
    ]
    return markdown_table(header, rows) if rows else []


#: Experiment -> (table builder, the sentence above the table). Every table is on the held-out tasks; those of
#: :data:`TRAIN_TASK_TABLES` are given on the training tasks too.
TABLES: dict[str, tuple[Callable[[Sequence[RunResult], list[str], list[str], str], list[str]], str]] = {
    "comparison": (
        comparison_table,
        "Return of the last of 3 adaptation episodes, over seeds. The paper's columns are its Table I, after 1M "
        "steps, on training tasks.",
    ),
    "ablation": (
        ablation_table,
        "Last of 3 adaptation episodes; the paper's Table II (1M steps, training tasks) beside it.",
    ),
    "navigation": (
        navigation_table,
        "Return by adaptation episode. The paper gives no number here, only that adaptation begins within 10 "
        "collected trajectories (Fig. 7).",
    ),
    "relabelling": (
        comparison_table,
        "Return of the last of 3 adaptation episodes, over seeds, with hindsight task relabelling "
        f"(`dtsinfer_relabel`: `relabel_probability` {RELABEL_PROBABILITY}) and without; not in the paper, whose "
        "Table I columns stand beside them (PointNav: none).",
    ),
    "noise": (
        noise_table,
        "Last of 3 adaptation episodes clean and under each sensor-noise model (Gaussian std 0.1 at every step, "
        "the same on random strides, dropout p 0.2), on held-out tasks, over seeds of each run's mean over "
        f"{N_REPEATS} evaluations, and `eval sd`, the sample standard deviation (ddof 1) over those evaluations "
        "(mean over seeds): how much one measurement of one trained model varies. The paper shows this as a figure "
        "(Fig. 9), without numbers.",
    ),
}


#: Experiments whose table is given on the training tasks as well as on the held-out ones.
TRAIN_TASK_TABLES = ("comparison", "ablation", "navigation", "relabelling")


#: Task split -> the heading of its table.
SPLIT_HEADINGS = {
    "test": "Held-out (meta-test) tasks",
    "train": "Training tasks (the tasks of the paper's tables; the same protocol and number of tasks)",
}


def experiment_results(results: Sequence[RunResult], experiment: str) -> tuple[list[RunResult], list[str], list[str]]:
    """The results of ``experiment``'s runs, and the algorithms and envs that have any.

    :param results: the runs' results
    :param experiment: a name of :data:`~sb3_dtsinfer.reproduce.plan.EXPERIMENTS`
    :return: its results, and its algorithms and envs that have results (in the experiment's order)
    """
    algos, envs = EXPERIMENTS[experiment]
    subset = [r for r in results if r.spec.algo in algos and r.spec.env in envs]
    present = {(r.spec.algo, r.spec.env) for r in subset}
    return (
        subset,
        [algo for algo in algos if any(pair[0] == algo for pair in present)],
        [env for env in envs if any(pair[1] == env for pair in present)],
    )
