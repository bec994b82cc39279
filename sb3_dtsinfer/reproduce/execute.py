"""Running the planned runs: train and measure each one (a fresh process per run, or a Ray task), save its
``result.json`` and skip the runs already finished."""

from __future__ import annotations

import json
import time
from collections.abc import Iterable, Sequence
from contextlib import redirect_stdout
from dataclasses import asdict, dataclass, replace
from multiprocessing import get_context
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml
from rich.progress import Progress
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.utils import set_random_seed

from sb3_dtsinfer.evaluate import NOISE_MODELS, evaluate_under_noise
from sb3_dtsinfer.reproduce.checkpoints import (
    RESUME_RECORD,
    Checkpoint,
    latest_checkpoint,
    mark_attempt_start,
    partial_name,
    prepare_resume,
    record_interrupted_attempt,
    resume_record,
)
from sb3_dtsinfer.reproduce.locks import LOCK, claim_run, release_run
from sb3_dtsinfer.reproduce.plan import EXPLORATION_EPISODES, N_EPISODES, N_REPEATS, RunSpec, run_hyperparameters

if TYPE_CHECKING:
    from sb3_dtsinfer.common.evaluation import AdaptationResult

#: seconds a Ray instance may take to run its first task before ``--ray`` gives up with an error
RAY_WORKER_TIMEOUT_S = 120.0
#: A run's learning curve (:class:`~sb3_dtsinfer.MetaEvalCallback`'s file), and, while a resumed attempt trains, the
#: evaluations of the attempts before it up to its checkpoint.
EVALUATIONS, EARLIER_EVALUATIONS = "evaluations.npz", "evaluations_before_checkpoint.npz"


@dataclass(frozen=True)
class LearningCurve:
    """A run's learning curve, as :class:`~sb3_dtsinfer.MetaEvalCallback` saves it in ``evaluations.npz``.

    :param timesteps: the step of each evaluation
    :param results: the returns of each evaluation: tasks x adaptation episodes
    """

    timesteps: list[int]
    results: list[list[list[float]]]

    @classmethod
    def load(cls, path: Path) -> LearningCurve:
        """The curve of an ``evaluations.npz``.

        :param path: the file
        """
        with np.load(path) as data:
            return cls(data["timesteps"].tolist(), data["results"].tolist())

    @classmethod
    def load_until(cls, path: Path, steps: int) -> LearningCurve:
        """The evaluations of an ``evaluations.npz`` at or before ``steps`` (none if the file is missing).

        :param path: the file
        :param steps: the last step to keep
        """
        if not path.is_file():
            return cls([], [])
        curve = cls.load(path)
        kept = [i for i, step in enumerate(curve.timesteps) if step <= steps]
        return cls([curve.timesteps[i] for i in kept], [curve.results[i] for i in kept])

    def merged_with(self, other: LearningCurve) -> LearningCurve:
        """The evaluations of both curves in step order; at a step that both have, ``other``'s (a run resumed from a
        checkpoint: the evaluations before it, then those of the attempt that resumed).

        :param other: the curve whose evaluations win
        """
        by_step = {
            step: result for curve in (self, other) for step, result in zip(curve.timesteps, curve.results, strict=True)
        }
        steps = sorted(by_step)
        return LearningCurve(steps, [by_step[step] for step in steps])

    def save(self, path: Path) -> None:
        """Write the curve as an ``evaluations.npz``.

        :param path: the file
        """
        np.savez(path, timesteps=np.array(self.timesteps), results=np.array(self.results))


@dataclass(frozen=True)
class RunResult:
    """What one run measured: the content of its ``result.json``.

    :param spec: the run
    :param steps: training steps
    :param wall_seconds: training wall time
    :param returns: noise model (:data:`~sb3_dtsinfer.evaluate.NOISE_MODELS`) -> mean return over the held-out tasks
        by adaptation episode
    :param n_tasks: the number of held-out tasks measured (and of training tasks)
    :param curve: the learning curve
    :param train_returns: the clean mean return over the first ``n_tasks`` training tasks by adaptation episode, with
        the held-out tasks' protocol (the paper's Table I reports training-task returns)
    :param repeat_returns: noise model -> the last episode's mean return over the held-out tasks in each of the
        :data:`~sb3_dtsinfer.reproduce.plan.N_REPEATS` evaluations (``returns`` is their mean)
    :param torch_threads: the torch threads the run trained with (``wall_seconds`` depends on them; results written
        before the option existed trained with one)

    ``train_returns`` and ``repeat_returns`` are ``None`` in results written before they were measured, until
    :func:`add_missing_measurements` measures the run's saved model.
    """

    spec: RunSpec
    steps: int
    wall_seconds: float
    returns: dict[str, list[float]]
    n_tasks: int
    curve: LearningCurve
    train_returns: list[float] | None = None
    repeat_returns: dict[str, list[float]] | None = None
    torch_threads: int = 1

    def to_json(self) -> str:
        """The ``result.json`` text (the spec and the curve as JSON objects)."""
        return json.dumps(asdict(self), indent=1)

    @classmethod
    def from_json(cls, text: str) -> RunResult:
        """The result that :meth:`to_json` wrote.

        :param text: a ``result.json`` text
        """
        data = json.loads(text)
        spec, curve = RunSpec(**data.pop("spec")), LearningCurve(**data.pop("curve"))
        return cls(spec=spec, curve=curve, **data)


def train_and_evaluate(
    spec: RunSpec,
    folder: Path,
    entry: dict[str, Any],
    steps: int,
    noises: Sequence[str],
    n_tasks: int | None,
) -> tuple[float, dict[str, AdaptationResult], AdaptationResult]:
    """Train ``spec`` through the Zoo on ``entry``, load the saved zip and measure it on held-out and training tasks.

    :param spec: the run (its Zoo algorithm, env and seed)
    :param folder: the run's folder: ``hyperparams.yml``, ``train.log`` (the Zoo's output) and the Zoo logs go there
    :param entry: the Zoo entry to train on (see :func:`~sb3_dtsinfer.reproduce.plan.run_hyperparameters`)
    :param steps: training steps
    :param noises: the noise models to measure under (names of :data:`~sb3_dtsinfer.evaluate.NOISE_MODELS`)
    :param n_tasks: measure on the first ``n_tasks`` held-out tasks (``None``: all)
    :return: the training wall time; per noise model, :data:`~sb3_dtsinfer.reproduce.plan.N_EPISODES` adaptation
        episodes per held-out task; the same clean on the training tasks
    """
    folder.mkdir(parents=True, exist_ok=True)
    algo_class = zoo_algo_class(spec)
    checkpoint = latest_checkpoint(folder, issubclass(algo_class, OffPolicyAlgorithm))
    if checkpoint is not None and checkpoint.steps >= steps:  # trained whole, stopped before its result was written
        record_interrupted_attempt(folder, checkpoint)
        restore_earlier_evaluations(folder, steps)
        wall_seconds, model_path = float(resume_record(folder)["carried_seconds"]), checkpoint.model
    else:
        wall_seconds = _train(spec, folder, entry, steps, checkpoint)
        model_path = saved_model(folder, spec)
    model = algo_class.load(model_path, device="cpu")
    if model.num_timesteps < steps:  # the Zoo saves the model of an interrupted run too
        raise RuntimeError(f"{spec.algo} on {spec.env} seed {spec.seed} trained {model.num_timesteps} of {steps} steps")
    held_out = measure(model, spec, entry, noises, n_tasks, "test", N_REPEATS)
    return wall_seconds, held_out, measure(model, spec, entry, ["none"], len(held_out["none"].tasks), "train")["none"]


def _train(spec: RunSpec, folder: Path, entry: dict[str, Any], steps: int, checkpoint: Checkpoint | None) -> float:
    """Train ``spec`` through the Zoo for ``steps`` steps, from ``checkpoint`` if it has fewer.

    :param spec: the run
    :param folder: the run's folder
    :param entry: the Zoo entry to train on
    :param steps: training steps in all
    :param checkpoint: the run's latest checkpoint (``None``: none)
    :return: the training wall time of every attempt together
    """
    from sb3_dtsinfer.train import main as zoo_train

    resumed = checkpoint is not None
    argv = ["--algo", spec.zoo_algo, "--env", spec.env, "-f", str(folder / "logs"), "--seed", str(spec.seed)]
    if resumed:
        keep_evaluations_before(folder, checkpoint.steps)
        argv += ["-i", str(prepare_resume(folder, checkpoint)), "-n", str(steps - checkpoint.steps)]
    else:
        for record in (RESUME_RECORD, EARLIER_EVALUATIONS):
            (folder / record).unlink(missing_ok=True)
        argv += ["-n", str(steps)]
    if spec.env_kwargs:
        argv += ["--env-kwargs", *(f"{key}:{value!r}" for key, value in spec.env_kwargs.items())]
    config = folder / "hyperparams.yml"
    config.write_text(yaml.safe_dump({spec.env: entry}))
    mark_attempt_start(folder)
    with (folder / "train.log").open("a" if resumed else "w") as log, redirect_stdout(log):  # the Zoo's output
        start = time.perf_counter()
        zoo_train([*argv, "-conf", str(config)], continue_step_count=True)
        wall_seconds = time.perf_counter() - start + float(resume_record(folder)["carried_seconds"])  # 0 unless resumed
    restore_earlier_evaluations(folder, steps)
    return wall_seconds


def keep_evaluations_before(folder: Path, steps: int) -> None:
    """Before a resumed attempt: the run's evaluations up to its checkpoint at ``steps``, from every earlier attempt,
    saved in :data:`EARLIER_EVALUATIONS` (the attempt's callback rewrites ``evaluations.npz`` with its own, so an
    attempt interrupted in turn would otherwise lose them). The evaluations after the checkpoint are dropped: they
    belong to the interrupted training that the attempt replaces.

    :param folder: the run's folder
    :param steps: the checkpoint's step count
    """
    earlier = LearningCurve.load_until(folder / EARLIER_EVALUATIONS, steps)
    earlier.merged_with(LearningCurve.load_until(folder / EVALUATIONS, steps)).save(folder / EARLIER_EVALUATIONS)
    (folder / EVALUATIONS).unlink(missing_ok=True)


def restore_earlier_evaluations(folder: Path, steps: int) -> None:
    """After a resumed attempt trained: merge the evaluations that :func:`keep_evaluations_before` kept with the
    attempt's own (up to ``steps``) into ``evaluations.npz``; nothing if it kept none. A run stopped after its last
    checkpoint but before this merge is measured without training again (:func:`train_and_evaluate`) and merges
    them then.

    :param folder: the run's folder
    :param steps: the run's training steps
    """
    earlier = folder / EARLIER_EVALUATIONS
    if not earlier.is_file():
        return
    attempt_curve = LearningCurve.load_until(folder / EVALUATIONS, steps)
    LearningCurve.load(earlier).merged_with(attempt_curve).save(folder / EVALUATIONS)
    earlier.unlink()


def zoo_algo_class(spec: RunSpec) -> type[BaseAlgorithm]:
    """The class that the Zoo trains ``spec`` with (this package's algorithms registered with the Zoo first).

    :param spec: the run
    """
    import rl_zoo3.utils

    from sb3_dtsinfer.zoo import register_with_zoo

    register_with_zoo()
    return rl_zoo3.utils.ALGOS[spec.zoo_algo]


def saved_model(folder: Path, spec: RunSpec) -> Path:
    """The zip that the Zoo saved at the end of ``spec``'s training in its run folder ``folder``.

    :param folder: the run's folder
    :param spec: the run
    """
    return latest_zoo_run(folder / "logs" / spec.zoo_algo, spec.env) / f"{spec.env}.zip"


def measure(
    model: Any,
    spec: RunSpec,
    entry: dict[str, Any],
    noises: Sequence[str],
    n_tasks: int | None,
    task_split: str,
    n_repeats: int = 1,
) -> dict[str, AdaptationResult]:
    """:data:`~sb3_dtsinfer.reproduce.plan.N_EPISODES` adaptation episodes per task of ``model`` under each noise
    model, seeded with the run's seed (the same model measures the same).

    :param model: the run's trained model
    :param spec: the run (its env, seed and env keyword arguments)
    :param entry: its Zoo entry (its env wrapper, if any)
    :param noises: names of :data:`~sb3_dtsinfer.evaluate.NOISE_MODELS`
    :param n_tasks: the first ``n_tasks`` tasks (``None``: all)
    :param task_split: ``"test"`` (held-out) or ``"train"`` tasks
    :param n_repeats: evaluations of each noise model
    :return: noise model -> its :class:`~sb3_dtsinfer.common.evaluation.AdaptationResult`
    """
    from sb3_dtsinfer.common.evaluation import class_by_name

    set_random_seed(spec.seed)  # posterior samples and observation noise
    wrapper = class_by_name(entry["env_wrapper"]) if "env_wrapper" in entry else None
    return evaluate_under_noise(
        model,
        spec.env,
        list(noises),
        N_EPISODES,
        seed=spec.seed,
        n_tasks=n_tasks,
        env_kwargs=spec.env_kwargs,
        env_wrapper=wrapper,
        exploration_episodes=EXPLORATION_EPISODES,
        task_split=task_split,
        n_repeats=n_repeats,
    )


def held_out_fields(results: dict[str, AdaptationResult]) -> dict[str, Any]:
    """The :class:`RunResult` fields of the held-out measurement ``results`` (noise model -> result).

    :param results: the measurement, with :data:`~sb3_dtsinfer.reproduce.plan.N_REPEATS` evaluations per noise model
    :return: ``returns`` and ``repeat_returns``
    """
    return {
        "returns": {noise: result.mean.tolist() for noise, result in results.items()},
        "repeat_returns": {
            noise: result.all_returns[:, :, -1].mean(axis=1).tolist() for noise, result in results.items()
        },
    }


def execute_run(spec: RunSpec, work_dir: str, threads: int = 1) -> RunResult:
    """Train one run through the Zoo and measure it clean and under each noise model (in a worker process or a Ray
    task).

    :param spec: the run
    :param work_dir: its folder (Zoo logs, the zip, ``evaluations.npz``, ``train.log``), on the worker's node
    :param threads: torch threads of the run (one per run when several share the cores)
    :return: the run's result, with its learning curve, so that it can be written where the driver runs
    """
    import torch as th

    th.set_num_threads(threads)
    folder = Path(work_dir)
    entry, steps = run_hyperparameters(spec, folder)
    n_tasks = next(iter(entry["callback"][0].values())).get("n_tasks")
    wall_seconds, results, train = train_and_evaluate(spec, folder, entry, steps, NOISE_MODELS, n_tasks)
    return RunResult(
        spec=spec,
        steps=steps,
        wall_seconds=wall_seconds,
        n_tasks=len(results["none"].tasks),
        curve=LearningCurve.load(folder / EVALUATIONS),
        train_returns=train.mean.tolist(),
        **held_out_fields(results),
        torch_threads=th.get_num_threads(),
    )


def latest_zoo_run(folder: Path, env_id: str) -> Path:
    """The Zoo's newest run folder ``<env_id>_<n>`` in ``folder`` (an interrupted earlier attempt has a lower n).

    :param folder: the Zoo's log folder of one algorithm (``<logs>/<zoo algo>``)
    :param env_id: the env
    :return: the run folder
    :raises FileNotFoundError: when ``folder`` has no run of ``env_id``
    """
    runs = list(folder.glob(f"{env_id}_*"))
    if not runs:
        raise FileNotFoundError(f"No Zoo run of {env_id} in {folder}")
    return max(runs, key=lambda run: int(run.name.rsplit("_", 1)[1]))


def save_result(out: Path, result: RunResult) -> None:
    """Write a run's ``result.json`` and ``evaluations.npz`` (its learning curve) below ``out``.

    :param out: the output folder
    :param result: the run's result
    """
    folder = out / result.spec.folder
    folder.mkdir(parents=True, exist_ok=True)
    result.curve.save(folder / EVALUATIONS)
    final = folder / "result.json"
    partial = Path(partial_name(str(final)))
    partial.write_text(result.to_json())
    partial.replace(final)  # atomic: a result is there whole or not at all


def add_missing_measurements(out: Path, result: RunResult) -> RunResult:
    """``result`` with what it lacks (training-task returns, repeated held-out evaluations: see :class:`RunResult`)
    measured from the run's saved model and saved; ``result`` unchanged when it lacks nothing or the model is gone.

    :param out: the output folder
    :param result: a finished run's result (perhaps written before some measurement existed)
    """
    if result.train_returns is not None and result.repeat_returns is not None:
        return result
    spec, folder = result.spec, out / result.spec.folder
    try:
        path = saved_model(folder, spec)
    except FileNotFoundError:  # the Zoo's logs are gone (a copied or committed run folder)
        return result
    if not path.is_file():
        return result
    model = zoo_algo_class(spec).load(path, device="cpu")
    entry, _ = run_hyperparameters(spec, folder)
    changes: dict[str, Any] = {}
    if result.repeat_returns is None:
        changes.update(held_out_fields(measure(model, spec, entry, NOISE_MODELS, result.n_tasks, "test", N_REPEATS)))
    if result.train_returns is None:
        train = measure(model, spec, entry, ["none"], result.n_tasks, "train")["none"]
        changes["train_returns"] = train.mean.tolist()
    measured = replace(result, **changes)
    save_result(out, measured)
    what = {"repeat_returns": f"{N_REPEATS} evaluations on the held-out tasks", "train_returns": "the training tasks"}
    print(
        f"{spec.algo} on {spec.env} seed {spec.seed}: {' and '.join(what[key] for key in what if key in changes)} "
        "measured from its saved model"
    )
    return measured


def load_result(out: Path, spec: RunSpec) -> RunResult | None:
    """The saved result of ``spec`` (``None``: not run yet, or its ``result.json`` is unreadable).

    :param out: the output folder
    :param spec: the run
    """
    path = out / spec.folder / "result.json"
    if not path.is_file():
        return None
    try:
        return RunResult.from_json(path.read_text())
    except (ValueError, KeyError, TypeError) as error:  # json.JSONDecodeError is a ValueError
        print(f"{path} is unreadable ({error}): the run is done again")
        return None


def run_all(
    specs: Sequence[RunSpec],
    out: Path,
    workers: int,
    ray_address: str | None,
    report_only: bool = False,
    threads: int = 1,
) -> list[RunResult]:
    """Run the specs not finished yet (skipping the others), with a progress bar; return the finished results.

    A finished run saved before some measurement existed gets it from its saved model
    (:func:`add_missing_measurements`).

    :param specs: the planned runs
    :param out: the output folder (each run's result below it in :attr:`~sb3_dtsinfer.reproduce.plan.RunSpec.folder`)
    :param workers: runs at a time (processes, or the CPUs of a local Ray instance)
    :param ray_address: run as tasks on the Ray cluster at this address (``"local"``: start one); ``None``: processes
    :param report_only: run nothing, return the results of the runs already finished
    :param threads: torch threads per run (a Ray task asks for as many CPUs)
    :return: the results of the finished runs, in the order of ``specs``
    """
    results = {spec: load_result(out, spec) for spec in specs}
    pending = [spec for spec, result in results.items() if result is None]
    finished = len(specs) - len(pending)
    if report_only:
        pending = []
    else:
        results = {spec: None if r is None else add_missing_measurements(out, r) for spec, r in results.items()}
    pending = claim_runs(out, pending)
    print(f"{finished} of {len(specs)} runs already finished; running {len(pending)}")
    try:
        with Progress() as progress:
            bar = progress.add_task("runs", total=len(pending))
            for result in _execute(pending, out, workers, ray_address, threads):
                save_result(out, result)
                spec = result.spec
                results[spec] = result
                progress.console.print(
                    f"{spec.algo} on {spec.env} seed {spec.seed}: return by episode "
                    f"{np.round(result.returns['none'], 1).tolist()} ({result.wall_seconds:.0f} s)"
                )
                progress.advance(bar)
    finally:
        for spec in pending:
            release_run(out / spec.folder)
    return [results[spec] for spec in specs if results[spec] is not None]


def claim_runs(out: Path, specs: Sequence[RunSpec]) -> list[RunSpec]:
    """Lock the folders of ``specs`` for this process (:mod:`~sb3_dtsinfer.reproduce.locks`) and return those it
    locked; a run that another live invocation is training is left to it, with a message.

    :param out: the output folder
    :param specs: the runs to train
    """
    claimed = []
    for spec in specs:
        holder = claim_run(out / spec.folder)
        if holder is None:
            claimed.append(spec)
        else:
            print(
                f"skipping {spec.algo} on {spec.env} seed {spec.seed}: process {holder} is training it "
                f"(remove {out / spec.folder / LOCK} if that process is gone)"
            )
    return claimed


def _execute(
    specs: Sequence[RunSpec], out: Path, workers: int, ray_address: str | None, threads: int
) -> Iterable[RunResult]:
    """Yield the results of ``specs`` as they finish: one fresh process per run, or Ray tasks.

    :param specs: the runs
    :param out: the output folder
    :param workers: processes at a time (or the CPUs of a local Ray instance)
    :param ray_address: the Ray cluster's address (``"local"``: start one); ``None``: a local process pool
    :param threads: torch threads per run
    """
    if not specs:
        return
    if ray_address is not None:
        yield from _execute_on_ray(specs, out, workers, ray_address, threads)
        return
    # a fresh process per run (spawned: no torch state shared with this one). multiprocessing's Pool, not
    # concurrent.futures: after a Ctrl-C, ProcessPoolExecutor's manager thread can wait for ever on a cancelled
    # run and keep the interpreter from exiting; Pool.terminate() stops the workers and its threads at once. Pool
    # workers are daemons and cannot start processes of their own: the Zoo's runs step their envs in-process
    pool = get_context("spawn").Pool(workers, maxtasksperchild=1)
    try:
        jobs = [(spec, str((out / spec.folder).resolve()), threads) for spec in specs]
        yield from pool.imap_unordered(_execute_job, jobs, chunksize=1)
    except BaseException:  # Ctrl-C (or a failed run): drop the queued runs and stop the running ones now
        pool.terminate()
        raise
    else:
        pool.close()
    finally:
        pool.join()


def _execute_job(job: tuple[RunSpec, str, int]) -> RunResult:
    """:func:`execute_run` on a ``(spec, work_dir, threads)`` tuple (the form ``Pool.imap_unordered`` passes)."""
    return execute_run(*job)


def _worker_ready() -> bool:
    """A task that does nothing: it finishes once Ray has a worker process running."""
    return True


def _check_ray_starts_workers(ray: Any, timeout_s: float = RAY_WORKER_TIMEOUT_S) -> None:
    """Raise if Ray cannot run a task within ``timeout_s``, rather than wait on the runs for ever.

    :param ray: the ``ray`` module, initialised
    :param timeout_s: how long a worker may take to start
    """
    try:
        ray.get(ray.remote(num_cpus=0)(_worker_ready).remote(), timeout=timeout_s)
    except ray.exceptions.GetTimeoutError as error:
        raise RuntimeError(
            f"Ray started no worker within {timeout_s:.0f} s (resources: {ray.cluster_resources()}); "
            "check its logs under /tmp/ray/session_latest/logs, or run without --ray"
        ) from error


def _execute_on_ray(
    specs: Sequence[RunSpec], out: Path, workers: int, address: str, threads: int
) -> Iterable[RunResult]:
    """Yield the results of ``specs`` as they finish, each run a Ray task of ``threads`` CPUs.

    :param specs: the runs
    :param out: the output folder
    :param workers: the CPUs of a local instance (``address`` ``"local"``)
    :param address: the Ray cluster's address (``"auto"``, ``host:port``), or ``"local"``: start a local instance
    :param threads: torch threads (and Ray CPUs) per run
    """
    try:
        import ray
    except ImportError as error:
        raise ImportError("--ray needs the ray extra: pip install 'sb3-dtsinfer[ray]'") from error
    if address == "local":  # bound to the loopback: nothing of it listens on the host's network addresses
        ray.init(num_cpus=workers, include_dashboard=False, _node_ip_address="127.0.0.1")
    else:
        ray.init(address=address)
    try:
        _check_ray_starts_workers(ray)
        task = ray.remote(num_cpus=threads, max_retries=0)(execute_run)
        pending = [task.remote(spec, str((out / spec.folder).resolve()), threads) for spec in specs]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        ray.shutdown()
