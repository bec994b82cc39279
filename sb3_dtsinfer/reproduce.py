"""``python -m sb3_dtsinfer.reproduce``: the paper's experiments at a chosen budget, in one command, with a report.

::

    python -m sb3_dtsinfer.reproduce --experiment navigation --budget smoke --seeds 1 --out repro
    python -m sb3_dtsinfer.reproduce --experiment all --budget small --seeds 3 --workers 2 --out repro
    python -m sb3_dtsinfer.reproduce --experiment comparison --budget paper --seeds 5 --ray auto --out repro

Experiments (each a set of algorithms on a set of envs):

- ``comparison`` (Table I, Fig. 6): DTSInfer, PEARL, RL^2 and TD3 on Cheetah-Vel, Cheetah-Fwd-Back and Ant-Goal;
- ``ablation`` (Table II, Fig. 8): DTSInfer without the meta prior, without ``z_c``, without ``z_s``, and TD3, on
  Cheetah-Vel;
- ``navigation`` (Fig. 7): DTSInfer, PEARL, RL^2 and TD3 on the 2-D point navigation;
- ``noise`` (Fig. 9): DTSInfer, PEARL and TD3 on Cheetah-Vel, measured under each sensor-noise model.

Every (algorithm, env, seed) is one run, trained through the Zoo (``python -m sb3_dtsinfer.train``) on its packaged
YAML entry with the budget's overrides, in its own process (``--workers K`` at a time), or as a task on a Ray cluster
(``--ray ADDRESS``; ``--ray local`` starts a local instance of ``--workers`` CPUs). Each run is then measured with
:func:`~sb3_dtsinfer.evaluate_adaptation` on held-out tasks (3 episodes from the prior), clean and under the three
noise models. Finished runs (``DIR/runs/<algo>/<env>/seed<k>/result.json``) are not run again. The command writes
``DIR/results.csv`` (one row per run), ``DIR/report.md`` (tables with the paper's numbers beside ours, the budget in
every heading, mean and a bootstrap 95% CI over seeds) and the plots ``DIR/*.png``.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import redirect_stdout
from dataclasses import asdict, dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from rich.progress import Progress

from sb3_dtsinfer.envs import ENV_IDS

POINT, CHEETAH_VEL, FWD_BACK, ANT = (
    "MultiTaskPointNav-v0",
    "MultiTaskCheetahVel-v0",
    "MultiTaskCheetahFwdBack-v0",
    "MultiTaskAntGoal-v0",
)
#: Algorithm name in the report -> (Zoo ``--algo``, hyperparameters added to its packaged entry).
VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "dtsinfer": ("dtsinfer", {}),
    "dtsinfer_no_prior": ("dtsinfer", {"use_meta_prior": False}),
    "dtsinfer_no_zc": ("dtsinfer", {"use_task_inference": False}),
    "dtsinfer_no_zs": ("dtsinfer", {"use_state_inference": False}),
    "pearl": ("pearl", {}),
    "rl2": ("ppo_lstm", {}),
    "td3": ("td3", {}),
}
#: Experiment -> (algorithms, envs).
EXPERIMENTS: dict[str, tuple[list[str], list[str]]] = {
    "comparison": (["dtsinfer", "pearl", "rl2", "td3"], [CHEETAH_VEL, FWD_BACK, ANT]),
    "ablation": (["dtsinfer", "dtsinfer_no_prior", "dtsinfer_no_zc", "dtsinfer_no_zs", "td3"], [CHEETAH_VEL]),
    "navigation": (["dtsinfer", "pearl", "rl2", "td3"], [POINT]),
    "noise": (["dtsinfer", "pearl", "td3"], [CHEETAH_VEL]),
}
#: Budget -> env -> training steps (``None``: the packaged entry's ``n_timesteps``).
BUDGET_STEPS: dict[str, dict[str, int | None]] = {
    "smoke": dict.fromkeys(ENV_IDS, 1200),
    "small": {POINT: 50_000, CHEETAH_VEL: 100_000, FWD_BACK: 100_000, ANT: 100_000},
    "paper": dict.fromkeys(ENV_IDS, None),
}
#: Smoke runs: tiny nets and warm-ups per Zoo algorithm, so that the whole pipeline runs in seconds.
SMOKE_OVERRIDES: dict[str, dict[str, Any]] = {
    "dtsinfer": {"learning_starts": 200, "batch_size": 32, "context_batch_size": 8},
    "pearl": {"learning_starts": 200, "batch_size": 32, "context_batch_size": 8, "task_batch_size": 4},
    "td3": {"learning_starts": 200, "batch_size": 32},
    "ppo_lstm": {"n_envs": 1, "n_steps": 200, "batch_size": 200},
}
SMOKE_POLICY = {
    "dtsinfer": "dict(net_arch=[32, 32])",
    "pearl": "dict(net_arch=[32, 32], task_encoder_arch=[32])",
    "td3": "dict(net_arch=[32, 32])",
    "ppo_lstm": "dict(net_arch=[32], lstm_hidden_size=16)",
}
NOISES = ("none", "gaussian", "stride", "dropout")
N_EPISODES = 3
#: Evaluations of the learning curve per run (small and smoke budgets).
N_EVALUATIONS = 5
#: The paper's numbers (average return of a 200-step episode after 1M steps, Tables I and II).
PAPER_COMPARISON = {CHEETAH_VEL: (-21.45, -35.76), FWD_BACK: (1612.61, 1356.40), ANT: (-193.36, -292.69)}
PAPER_ABLATION = {"dtsinfer": -21.45, "dtsinfer_no_prior": -37.36, "dtsinfer_no_zc": -62.66, "td3": -113.35}


@dataclass(frozen=True, order=True)
class RunSpec:
    """One training run.

    :param algo: a name of :data:`VARIANTS`
    :param env: an env id of :data:`~sb3_dtsinfer.envs.ENV_IDS`
    :param seed: the run's seed
    :param budget: a name of :data:`BUDGET_STEPS`
    """

    algo: str
    env: str
    seed: int
    budget: str

    @property
    def folder(self) -> Path:
        """The run's folder below the output folder."""
        return Path("runs") / self.algo / self.env / f"seed{self.seed}"


def plan_runs(
    experiments: Sequence[str], budget: str, seeds: int, algos: Sequence[str] | None, envs: Sequence[str] | None
) -> list[RunSpec]:
    """The runs of ``experiments`` (each one once), restricted to ``algos`` and ``envs`` when given."""
    runs = {
        RunSpec(algo, env, seed, budget)
        for experiment in experiments
        for algo in EXPERIMENTS[experiment][0]
        for env in EXPERIMENTS[experiment][1]
        for seed in range(seeds)
        if (algos is None or algo in algos) and (envs is None or env in envs)
    }
    return sorted(runs)


def run_hyperparameters(spec: RunSpec, work_dir: Path) -> tuple[dict[str, Any], int]:
    """The run's Zoo entry: the packaged one, the variant's flags, the budget's overrides; and its steps."""
    from sb3_dtsinfer.zoo import default_config

    zoo_algo, flags = VARIANTS[spec.algo]
    entry = dict(yaml.safe_load(default_config(zoo_algo).read_text())[spec.env])
    entry.update(flags)
    steps = BUDGET_STEPS[spec.budget][spec.env] or int(float(entry["n_timesteps"]))
    entry["n_timesteps"] = steps
    if spec.budget == "smoke":
        entry.update(SMOKE_OVERRIDES[zoo_algo])
        entry["policy_kwargs"] = SMOKE_POLICY[zoo_algo]
    (callback_name, callback_kwargs), *_ = entry["callback"][0].items()
    callback_kwargs = {**callback_kwargs, "log_path": str(work_dir), "verbose": 0}
    if spec.budget != "paper":
        callback_kwargs["eval_freq"] = max(steps // N_EVALUATIONS // int(entry.get("n_envs", 1)), 1)
    if spec.budget == "smoke":
        callback_kwargs["n_tasks"] = min(callback_kwargs.get("n_tasks", 3), 3)
    entry["callback"] = [{callback_name: callback_kwargs}]
    return entry, steps


def execute_run(spec: RunSpec, work_dir: str) -> dict[str, Any]:
    """Train one run through the Zoo and measure it (in a worker process or a Ray task).

    :param spec: the run
    :param work_dir: its folder (Zoo logs, the zip, ``evaluations.npz``, ``train.log``), on the worker's node
    :return: the run's result, with its learning curve, so that it can be written where the driver runs
    """
    import rl_zoo3.utils
    import torch as th

    from sb3_dtsinfer.common.adaptation import class_by_name
    from sb3_dtsinfer.evaluate import evaluate_under_noise
    from sb3_dtsinfer.train import main as zoo_train
    from sb3_dtsinfer.zoo import register_with_zoo

    th.set_num_threads(1)
    register_with_zoo()
    folder = Path(work_dir)
    folder.mkdir(parents=True, exist_ok=True)
    entry, steps = run_hyperparameters(spec, folder)
    config = folder / "hyperparams.yml"
    config.write_text(yaml.safe_dump({spec.env: entry}))
    zoo_algo = VARIANTS[spec.algo][0]
    argv = ["--algo", zoo_algo, "--env", spec.env, "-n", str(steps), "-f", str(folder / "logs")]
    with (folder / "train.log").open("w") as log, redirect_stdout(log):  # the Zoo's output, kept per run
        start = time.perf_counter()
        zoo_train([*argv, "--seed", str(spec.seed), "-conf", str(config)])
        wall_seconds = time.perf_counter() - start
    model_path = latest_zoo_run(folder / "logs" / zoo_algo, spec.env) / f"{spec.env}.zip"
    model = rl_zoo3.utils.ALGOS[zoo_algo].load(model_path, device="cpu")
    wrapper = class_by_name(entry["env_wrapper"]) if "env_wrapper" in entry else None
    n_tasks = next(iter(entry["callback"][0].values())).get("n_tasks")
    results = evaluate_under_noise(
        model, spec.env, list(NOISES), N_EPISODES, seed=spec.seed, n_tasks=n_tasks, env_wrapper=wrapper
    )
    curve = np.load(folder / "evaluations.npz")
    return {
        "spec": asdict(spec),
        "steps": steps,
        "wall_seconds": wall_seconds,
        "returns": {noise: result.mean.tolist() for noise, result in results.items()},
        "n_tasks": len(results["none"].tasks),
        "curve": {"timesteps": curve["timesteps"].tolist(), "results": curve["results"].tolist()},
    }


def latest_zoo_run(folder: Path, env_id: str) -> Path:
    """The Zoo's newest run folder ``<env_id>_<n>`` in ``folder`` (an interrupted earlier attempt has a lower n)."""
    runs = list(folder.glob(f"{env_id}_*"))
    if not runs:
        raise FileNotFoundError(f"No Zoo run of {env_id} in {folder}")
    return max(runs, key=lambda run: int(run.name.rsplit("_", 1)[1]))


def save_result(out: Path, result: dict[str, Any]) -> None:
    """Write a run's ``result.json`` and ``evaluations.npz`` (its learning curve) below ``out``."""
    folder = out / RunSpec(**result["spec"]).folder
    folder.mkdir(parents=True, exist_ok=True)
    curve = result["curve"]
    np.savez(folder / "evaluations.npz", timesteps=np.array(curve["timesteps"]), results=np.array(curve["results"]))
    (folder / "result.json").write_text(json.dumps(result, indent=1))


def load_result(out: Path, spec: RunSpec) -> dict[str, Any] | None:
    """The saved result of ``spec`` (``None``: not run yet)."""
    path = out / spec.folder / "result.json"
    return json.loads(path.read_text()) if path.is_file() else None


def run_all(
    specs: Sequence[RunSpec], out: Path, workers: int, ray_address: str | None, report_only: bool = False
) -> list[dict[str, Any]]:
    """Run the specs not finished yet (skipping the others), with a progress bar; return the finished results.

    :param report_only: run nothing, return the results of the runs already finished
    """
    results = {spec: load_result(out, spec) for spec in specs}
    pending = [spec for spec, result in results.items() if result is None]
    finished = len(specs) - len(pending)
    if report_only:
        pending = []
    print(f"{finished} of {len(specs)} runs already finished; running {len(pending)}")
    with Progress() as progress:
        bar = progress.add_task("runs", total=len(pending))
        for result in _execute(pending, out, workers, ray_address):
            save_result(out, result)
            spec = RunSpec(**result["spec"])
            results[spec] = result
            progress.console.print(
                f"{spec.algo} on {spec.env} seed {spec.seed}: return by episode "
                f"{np.round(result['returns']['none'], 1).tolist()} ({result['wall_seconds']:.0f} s)"
            )
            progress.advance(bar)
    return [results[spec] for spec in specs if results[spec] is not None]


def _execute(specs: Sequence[RunSpec], out: Path, workers: int, ray_address: str | None) -> Iterable[dict[str, Any]]:
    """Yield the results of ``specs`` as they finish: one fresh process per run, or Ray tasks."""
    if not specs:
        return
    if ray_address is not None:
        yield from _execute_on_ray(specs, out, workers, ray_address)
        return
    # a fresh process per run (spawned: no torch state shared with this one)
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn"), max_tasks_per_child=1) as pool:
        futures = [pool.submit(execute_run, spec, str((out / spec.folder).resolve())) for spec in specs]
        for future in as_completed(futures):
            yield future.result()


def _execute_on_ray(specs: Sequence[RunSpec], out: Path, workers: int, address: str) -> Iterable[dict[str, Any]]:
    try:
        import ray
    except ImportError as error:
        raise ImportError("--ray needs the ray extra: pip install 'sb3-dtsinfer[ray]'") from error
    if address == "local":
        ray.init(num_cpus=workers, include_dashboard=False)
    else:
        ray.init(address=address)
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(execute_run)
        pending = [task.remote(spec, str((out / spec.folder).resolve())) for spec in specs]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        ray.shutdown()


# ----- report --------------------------------------------------------------------------------------------------------
def write_results_csv(results: Sequence[dict[str, Any]], path: Path) -> Path:
    """One row per run: algo, env, seed, budget, steps, the clean return by adaptation episode, the last episode's
    return under each noise model, the number of tasks and the training wall time."""
    episodes = [f"return_ep{episode}" for episode in range(1, N_EPISODES + 1)]
    noisy = [f"{noise}_ep{N_EPISODES}" for noise in NOISES[1:]]
    with path.open("w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(["algo", "env", "seed", "budget", "steps", *episodes, *noisy, "n_tasks", "wall_seconds"])
        for result in results:
            spec = result["spec"]
            clean = [f"{value:.6g}" for value in result["returns"]["none"]]
            last = [f"{result['returns'][noise][-1]:.6g}" for noise in NOISES[1:]]
            row = [spec["algo"], spec["env"], spec["seed"], spec["budget"], result["steps"], *clean, *last]
            writer.writerow([*row, result["n_tasks"], f"{result['wall_seconds']:.1f}"])
    return path


def mean_and_ci(values: Sequence[float]) -> str:
    """``mean [low, high]``: the mean over seeds and its bootstrap 95% CI (scipy); ``mean (1 seed)`` for one."""
    values = np.asarray(values, dtype=np.float64)
    if len(values) == 0:
        return "not run"
    if len(values) == 1:
        return f"{values[0]:.2f} (1 seed)"
    from scipy.stats import bootstrap

    ci = bootstrap((values,), np.mean, confidence_level=0.95, n_resamples=2000, random_state=0).confidence_interval
    return f"{values.mean():.2f} [{ci.low:.2f}, {ci.high:.2f}]"


def returns_of(
    results: Sequence[dict[str, Any]], algo: str, env: str, noise: str = "none", episode: int = -1
) -> list[float]:
    """One value per seed: the return of adaptation episode ``episode`` of ``algo`` on ``env`` under ``noise``."""
    return [r["returns"][noise][episode] for r in results if r["spec"]["algo"] == algo and r["spec"]["env"] == env]


def short_name(env: str) -> str:
    """``MultiTaskCheetahVel-v0`` -> ``CheetahVel``."""
    return env.removeprefix("MultiTask").removesuffix("-v0")


def budget_heading(results: Sequence[dict[str, Any]]) -> str:
    """``budget small: PointNav 50,000 steps; 2 seeds``: what the numbers of a table were measured at."""
    steps = {r["spec"]["env"]: r["steps"] for r in results}
    n_seeds = len({r["spec"]["seed"] for r in results})
    spent = ", ".join(f"{short_name(env)} {n:,} steps" for env, n in sorted(steps.items()))
    return f"budget {results[0]['spec']['budget']}: {spent}; {n_seeds} seed{'s' if n_seeds > 1 else ''}"


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header), *("| " + " | ".join(r) + " |" for r in rows)]


def comparison_table(results: Sequence[dict[str, Any]], algos: list[str], envs: list[str]) -> list[str]:
    header = ["env", *(f"{algo} (ours)" for algo in algos), "DTS-Infer (paper, 1M)", "PEARL (paper, 1M)"]
    rows = [
        [short_name(env), *(mean_and_ci(returns_of(results, algo, env)) for algo in algos)]
        + [str(value) for value in PAPER_COMPARISON[env]]
        for env in envs
    ]
    return markdown_table(header, rows)


def ablation_table(results: Sequence[dict[str, Any]], algos: list[str], envs: list[str]) -> list[str]:
    header = ["variant", *(f"{short_name(env)} (ours)" for env in envs), "CheetahVel (paper, 1M)"]
    rows = [
        [algo, *(mean_and_ci(returns_of(results, algo, env)) for env in envs), str(PAPER_ABLATION.get(algo, "-"))]
        for algo in algos
    ]
    return markdown_table(header, rows)


def navigation_table(results: Sequence[dict[str, Any]], algos: list[str], envs: list[str]) -> list[str]:
    header = ["algo", *(f"episode {episode}" for episode in range(1, N_EPISODES + 1))]
    rows = [
        [algo, *(mean_and_ci(returns_of(results, algo, envs[0], episode=e)) for e in range(N_EPISODES))]
        for algo in algos
    ]
    return markdown_table(header, rows)


def noise_table(results: Sequence[dict[str, Any]], algos: list[str], envs: list[str]) -> list[str]:
    header = ["algo", *NOISES]
    rows = [[algo, *(mean_and_ci(returns_of(results, algo, envs[0], noise)) for noise in NOISES)] for algo in algos]
    return markdown_table(header, rows)


#: Experiment -> (table builder, the sentence above the table).
TABLES = {
    "comparison": (
        comparison_table,
        "Return of the last of 3 adaptation episodes on held-out tasks (mean [bootstrap 95% CI] over seeds). The "
        "paper's columns are its Table I, after 1M steps.",
    ),
    "ablation": (ablation_table, "Last of 3 adaptation episodes; the paper's Table II (1M steps) beside it."),
    "navigation": (
        navigation_table,
        "Return by adaptation episode on held-out goals. The paper gives no number here, only that adaptation "
        "begins within 10 collected trajectories (Fig. 7).",
    ),
    "noise": (
        noise_table,
        "Last of 3 adaptation episodes clean and under each sensor-noise model (Gaussian std 0.1 at every step, "
        "the same on random strides, dropout p 0.2). The paper shows this as a figure (Fig. 9), without numbers.",
    ),
}


def experiment_results(
    results: Sequence[dict[str, Any]], experiment: str
) -> tuple[list[dict[str, Any]], list[str], list[str]]:
    """The results of ``experiment``'s runs, and the algorithms and envs that have any."""
    algos, envs = EXPERIMENTS[experiment]
    subset = [r for r in results if r["spec"]["algo"] in algos and r["spec"]["env"] in envs]
    present = {(r["spec"]["algo"], r["spec"]["env"]) for r in subset}
    return (
        subset,
        [algo for algo in algos if any(pair[0] == algo for pair in present)],
        [env for env in envs if any(pair[1] == env for pair in present)],
    )


def outlier_linthresh(values: Sequence[np.ndarray], factor: float = 20.0) -> float | None:
    """A symmetric-log threshold (the median magnitude) when some value is ``factor`` times beyond it, else ``None``.

    One run that diverged (a point running away scores -10^4) would otherwise flatten every other curve.
    """
    magnitudes = np.abs(np.concatenate([np.ravel(value) for value in values]))
    typical = float(np.median(magnitudes))
    return typical if typical > 0 and magnitudes.max() > factor * typical else None


def write_plots(results: Sequence[dict[str, Any]], out: Path) -> list[Path]:
    """Per env: learning curves (seed bands) and adaptation curves; per env with noise results: noise bars."""
    from sb3_dtsinfer.plots import plot_adaptation, plot_learning_curves, plot_noise_bars

    paths = []
    for env in sorted({r["spec"]["env"] for r in results}):
        runs = [r for r in results if r["spec"]["env"] == env]
        algos = sorted({r["spec"]["algo"] for r in runs})
        curves = {
            algo: [out / RunSpec(**r["spec"]).folder / "evaluations.npz" for r in runs if r["spec"]["algo"] == algo]
            for algo in algos
        }
        by_seed = {algo: np.array([r["returns"]["none"] for r in runs if r["spec"]["algo"] == algo]) for algo in algos}
        linthresh = outlier_linthresh([np.ravel(r["curve"]["results"]) for r in runs] + list(by_seed.values()))
        paths.append(plot_learning_curves(curves, out / f"learning_{short_name(env)}.png", symlog_linthresh=linthresh))
        paths.append(plot_adaptation(by_seed, out / f"adaptation_{short_name(env)}.png", symlog_linthresh=linthresh))
        noise = {algo: {n: returns_of(runs, algo, env, n) for n in NOISES} for algo in algos}
        paths.append(plot_noise_bars(noise, out / f"noise_{short_name(env)}.png", ylabel="return, last episode"))
    return paths


def write_report(results: Sequence[dict[str, Any]], experiments: Sequence[str], out: Path) -> Path:
    """``out/report.md``: one section per experiment (budget in its heading), the plots, the run list."""
    lines = [
        "# DTS-Infer reproduction report",
        "",
        "Written by `python -m sb3_dtsinfer.reproduce`. Every number was measured by the runs listed in "
        "`results.csv`; the paper's numbers are quoted from its Tables I and II (1M steps).",
        "",
    ]
    for experiment in experiments:
        subset, algos, envs = experiment_results(results, experiment)
        if not subset:
            continue
        table, sentence = TABLES[experiment]
        lines += [f"## {experiment} ({budget_heading(subset)})", "", sentence, "", *table(subset, algos, envs), ""]
    lines += ["## Plots", ""]
    for env in sorted({r["spec"]["env"] for r in results}):
        name = short_name(env)
        lines += [f"### {name}", "", f"![learning curves](learning_{name}.png)"]
        lines += [f"![adaptation](adaptation_{name}.png)", f"![noise](noise_{name}.png)", ""]
    total = sum(r["wall_seconds"] for r in results)
    lines += ["## Runs", "", f"{len(results)} runs, {total / 60:.1f} min of training in all (see `results.csv`).", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--experiment", nargs="+", choices=[*EXPERIMENTS, "all"], default=["all"])
    parser.add_argument("--budget", choices=list(BUDGET_STEPS), default="small")
    parser.add_argument("--seeds", type=int, default=1, help="seeds 0 .. N-1 per (algo, env)")
    parser.add_argument("--algos", nargs="+", choices=list(VARIANTS), default=None, help="only these algorithms")
    parser.add_argument("--envs", nargs="+", choices=list(ENV_IDS), default=None, help="only these envs")
    parser.add_argument("--out", type=Path, required=True, help="output folder (finished runs in it are kept)")
    parser.add_argument("--workers", type=int, default=1, help="runs at a time (processes, or CPUs of --ray local)")
    parser.add_argument("--ray", default=None, metavar="ADDRESS", help="run on Ray: 'auto', an address or 'local'")
    parser.add_argument("--report-only", action="store_true", help="run nothing: report the finished runs")
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.workers < 1:
        parser.error("--seeds and --workers must be >= 1")
    if "all" in args.experiment:
        args.experiment = list(EXPERIMENTS)
    return args


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Plan, run (or resume) and report; returns the results of every planned run."""
    args = parse_args(argv)
    specs = plan_runs(args.experiment, args.budget, args.seeds, args.algos, args.envs)
    if not specs:
        raise SystemExit("No run matches these experiments, --algos and --envs")
    args.out.mkdir(parents=True, exist_ok=True)
    results = run_all(specs, args.out, args.workers, args.ray, args.report_only)
    if not results:
        raise SystemExit(f"No finished run in {args.out} to report")
    write_results_csv(results, args.out / "results.csv")
    write_plots(results, args.out)
    report = write_report(results, args.experiment, args.out)
    print(f"wrote {args.out / 'results.csv'}, {report} and the plots in {args.out}")
    return results


if __name__ == "__main__":
    main()
