"""The reproduction command: a smoke run end to end, resume, the planned runs, the report's tables, Ray."""

from __future__ import annotations

import csv
import json
import re
import shutil
import socket
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import rl_zoo3.utils
import yaml
from stable_baselines3 import TD3

from sb3_dtsinfer import AdaptationResult, DTSInfer
from sb3_dtsinfer.noise_evaluation import NOISE_MODELS
from sb3_dtsinfer.registry import ALGORITHMS
from sb3_dtsinfer.reproduce import (
    ANT,
    BUDGET_STEPS,
    CHECKPOINT_STEPS,
    CHEETAH_VEL,
    EXPERIMENTS,
    N_REPEATS,
    POINT,
    VARIANTS,
    RunResult,
    RunSpec,
    latest_zoo_run,
    load_result,
    main,
    mean_and_ci,
    outlier_linthresh,
    plan_runs,
    run_config,
    write_report,
)
from sb3_dtsinfer.reproduce.cli import parse_args
from sb3_dtsinfer.reproduce.locks import LOCK, claim_run, lock_holder
from sb3_dtsinfer.reproduce.measurement import held_out_fields
from sb3_dtsinfer.reproduce.plan import planned_runs_in
from sb3_dtsinfer.reproduce.report import exploration_sentence, write_results_csv
from sb3_dtsinfer.reproduce.results import LearningCurve, logged_task_readouts
from sb3_dtsinfer.zoo import default_config

SMOKE = ["--experiment", "navigation", "--budget", "smoke", "--seeds", "1", "--algos", "dtsinfer", "td3"]


@pytest.fixture(scope="module")
def smoke(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[RunResult]]:
    """One smoke reproduction (DTSInfer and TD3 on PointNav, two runs side by side), shared by this module's tests.

    :param tmp_path_factory: pytest's temporary folders
    :return: its output folder (tests that run the command on it again work on a copy) and its results
    """
    out = tmp_path_factory.mktemp("smoke")
    return out, main([*SMOKE, "--out", str(out), "--workers", "2"])


def _copy(smoke: tuple[Path, list[RunResult]], tmp_path: Path) -> Path:
    """A copy of the shared smoke output folder (file times kept), for a test that writes into it.

    :param smoke: the :func:`smoke` fixture
    :param tmp_path: the test's temporary folder
    :return: the copy
    """
    return Path(shutil.copytree(smoke[0], tmp_path / "out"))


def test_smoke_run_writes_results_report_and_plots(smoke) -> None:
    out, results = smoke
    assert [r.spec.algo for r in results] == ["dtsinfer", "td3"]
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert [(row["algo"], row["env"], row["seed"], row["steps"]) for row in rows] == [
        ("dtsinfer", POINT, "0", "1200"),
        ("td3", POINT, "0", "1200"),
    ]
    for row in rows:
        assert float(row["return_ep3"]) < 0 and float(row["train_return_ep3"]) < 0 and float(row["wall_seconds"]) > 0
        assert {"gaussian_ep3", "stride_ep3", "dropout_ep3"} <= set(row)
    report = (out / "report.md").read_text()
    assert "## navigation (budget smoke: PointNav 1,200 steps; 1 seed)" in report
    held_out, train = report.split("Held-out (meta-test) tasks:")[1].split("Training tasks (")
    for table in (held_out, train):
        assert "| dtsinfer† |" in table and "| td3 |" in table and "not measured" not in table
    for name in ("learning", "adaptation", "noise"):
        assert (out / f"{name}_PointNav.png").read_bytes()[:4] == b"\x89PNG"
    run = out / "runs" / "dtsinfer" / POINT / "seed0"
    assert np.load(run / "evaluations.npz")["results"].shape[1:] == (3, 3), "5 evaluations of 3 tasks x 3 episodes"
    assert (run / "train.log").stat().st_size > 0


def test_result_json_keeps_its_format(smoke) -> None:
    out, results = smoke
    saved = json.loads((out / results[0].spec.folder / "result.json").read_text())
    assert list(saved) == [
        "spec",
        "steps",
        "wall_seconds",
        "returns",
        "n_tasks",
        "curve",
        "train_returns",
        "repeat_returns",
        "torch_threads",
        "action_l2",
    ]
    assert saved["spec"] == {"algo": "dtsinfer", "env": POINT, "seed": 0, "budget": "smoke"}
    assert saved["action_l2"] == 1.0, "DTSInfer's default action penalty, recorded with the run"
    assert "action_l2" not in json.loads((out / results[1].spec.folder / "result.json").read_text()), "td3 has none"
    assert list(saved["returns"]) == ["none", "gaussian", "stride", "dropout"] and saved["n_tasks"] == 3
    assert len(saved["train_returns"]) == 3 and saved["train_returns"] != saved["returns"]["none"]
    assert list(saved["repeat_returns"]) == list(saved["returns"])
    for noise, repeats in saved["repeat_returns"].items():
        assert len(repeats) == N_REPEATS and len(set(repeats)) > 1, "separate evaluations"
        assert np.mean(repeats) == pytest.approx(saved["returns"][noise][-1]), "the returns are their mean"
    assert saved["steps"] == 1200 and list(saved["curve"]) == ["timesteps", "results"]
    assert load_result(out, results[0].spec) == RunResult.from_json(json.dumps(saved)) == results[0]
    del saved["torch_threads"], saved["action_l2"]
    assert RunResult.from_json(json.dumps(saved)).torch_threads == 1, "results from before the option: one thread"
    assert RunResult.from_json(json.dumps(saved)).action_l2 is None, "results from before it was recorded"


def test_threads_sets_the_torch_threads_of_each_run_and_the_csv_records_them(smoke, tmp_path) -> None:
    out = _copy(smoke, tmp_path)
    shutil.rmtree(out / "runs" / "td3")
    results = main([*SMOKE, "--out", str(out), "--threads", "2"])
    assert [(r.spec.algo, r.torch_threads) for r in results] == [("dtsinfer", 1), ("td3", 2)]
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert [(row["algo"], row["torch_threads"]) for row in rows] == [("dtsinfer", "1"), ("td3", "2")]


@pytest.mark.parametrize("flag", ["--seeds", "--workers", "--threads"])
def test_a_count_below_one_is_refused_by_name(flag: str, tmp_path, capsys) -> None:
    with pytest.raises(SystemExit) as exit_info:
        parse_args([*SMOKE, "--out", str(tmp_path), flag, "0"])
    assert exit_info.value.code == 2
    assert "--seeds, --workers and --threads must be >= 1" in capsys.readouterr().err
    assert getattr(parse_args([*SMOKE, "--out", str(tmp_path), flag, "1"]), flag[2:]) == 1


def test_a_finished_run_is_not_run_again(smoke, tmp_path, capsys) -> None:
    out = _copy(smoke, tmp_path)
    result_json = out / "runs" / "dtsinfer" / POINT / "seed0" / "result.json"
    stamp = result_json.stat().st_mtime_ns
    capsys.readouterr()
    again = main([*SMOKE, "--out", str(out)])
    assert "2 of 2 runs already finished; running 0" in capsys.readouterr().out
    assert result_json.stat().st_mtime_ns == stamp and again == smoke[1]


def test_results_saved_before_training_tasks_were_measured_get_them_from_their_model(smoke, tmp_path, capsys) -> None:
    out = _copy(smoke, tmp_path)
    for algo in ("dtsinfer", "td3"):
        path = out / "runs" / algo / POINT / "seed0" / "result.json"
        saved = json.loads(path.read_text())
        del saved["train_returns"], saved["repeat_returns"]  # as written before they were measured
        path.write_text(json.dumps(saved))
    shutil.rmtree(out / "runs" / "td3" / POINT / "seed0" / "logs")  # its model is gone
    capsys.readouterr()
    results = main([*SMOKE, "--out", str(out)])
    output = capsys.readouterr().out
    assert (
        f"dtsinfer on {POINT} seed 0: {N_REPEATS} evaluations on the held-out tasks and the training tasks measured "
        "from its saved model" in output
    )
    assert "2 of 2 runs already finished; running 0" in output and "td3 on" not in output
    measured, unmeasured = results
    assert len(measured.train_returns) == 3 and unmeasured.train_returns is None
    assert all(len(repeats) == N_REPEATS for repeats in measured.repeat_returns.values())
    assert unmeasured.repeat_returns is None and unmeasured.returns == smoke[1][1].returns
    assert load_result(out, measured.spec) == measured, "saved"
    train_table = (out / "report.md").read_text().split("Training tasks (")[1].split("##")[0]
    assert "| td3 | not measured | not measured | not measured |" in train_table
    assert "| dtsinfer† | -" in train_table
    again = main([*SMOKE, "--out", str(out)])
    assert again[0] == measured, "seeded by the run's seed: the same model measures the same"


def test_a_truncated_result_is_reported_and_run_again(smoke, tmp_path, capsys) -> None:
    out = _copy(smoke, tmp_path)
    result_json = out / "runs" / "td3" / POINT / "seed0" / "result.json"
    result_json.write_text('{"spec": {"algo"')  # a write cut short
    capsys.readouterr()
    results = main([*SMOKE, "--out", str(out)])
    output = capsys.readouterr().out
    assert "is unreadable" in output and "1 of 2 runs already finished; running 1" in output
    assert json.loads(result_json.read_text())["steps"] == 1200 and len(results) == 2
    assert not list(out.rglob("*.partial")), "results are written whole, then renamed"


def test_a_run_that_another_invocation_trains_is_skipped_and_a_stale_lock_taken_over(smoke, tmp_path, capsys) -> None:
    out = _copy(smoke, tmp_path)
    folder = out / "runs" / "td3" / POINT / "seed0"
    (folder / "result.json").unlink()
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        assert claim_run(folder) is None and claim_run(folder) is None, "a lock of this process is its own"
        (folder / LOCK).write_text(json.dumps({"pid": sleeper.pid, "host": socket.gethostname()}))
        capsys.readouterr()
        results = main([*SMOKE, "--out", str(out)])
        output = capsys.readouterr().out
        assert f"skipping td3 on {POINT} seed 0: process {sleeper.pid} is training it" in output
        assert "1 of 2 runs already finished; running 0" in output and len(results) == 1
        assert not (folder / "result.json").exists() and lock_holder(folder) == sleeper.pid, "left to its holder"
    finally:
        sleeper.kill()
        sleeper.wait()
    assert lock_holder(folder) is None, "the holder died: the lock is stale"
    results = main([*SMOKE, "--out", str(out)])
    assert "1 of 2 runs already finished; running 1" in capsys.readouterr().out and len(results) == 2
    assert (folder / "result.json").is_file() and not (folder / LOCK).exists(), "released when the run ended"


def test_runs_on_a_local_ray_instance(smoke, tmp_path, capsys) -> None:
    pytest.importorskip("ray")
    out = _copy(smoke, tmp_path)
    shutil.rmtree(out / "runs" / "td3")
    capsys.readouterr()
    results = main([*SMOKE, "--out", str(out), "--ray", "local", "--workers", "2"])
    assert "1 of 2 runs already finished; running 1" in capsys.readouterr().out
    assert [r.spec.algo for r in results] == ["dtsinfer", "td3"]
    assert json.loads((out / "runs" / "td3" / POINT / "seed0" / "result.json").read_text())["steps"] == 1200


def test_plans_and_run_configurations(tmp_path) -> None:
    runs = plan_runs(["comparison", "noise"], "small", 2, None, None)
    assert len(runs) == 7 * 3 * 2, "noise runs are comparison runs: each once"
    assert plan_runs(["ablation"], "small", 1, ["td3"], None) == [RunSpec("td3", "MultiTaskCheetahVel-v0", 0, "small")]
    config = run_config(RunSpec("dtsinfer_no_zc", "MultiTaskCheetahVel-v0", 0, "small"), tmp_path)
    assert config.steps == BUDGET_STEPS["small"]["MultiTaskCheetahVel-v0"] == 100_000
    assert config.hyperparameters["use_task_inference"] is False and config.n_tasks == 10
    callback = config.callbacks[0]["sb3_dtsinfer.MetaEvalCallback"]
    assert callback["eval_freq"] == 20_000 and callback["log_path"] == str(tmp_path) and callback["n_tasks"] == 10
    config = run_config(RunSpec("maml", POINT, 0, "small"), tmp_path)
    assert (config.hyperparameters["meta_batch_size"], config.hyperparameters["rollouts_per_task"]) == (5, 10)
    assert config.n_envs == 10 and config.callbacks[0]["sb3_dtsinfer.MetaEvalCallback"]["eval_freq"] == 1_000
    config = run_config(RunSpec("promp", POINT, 0, "paper"), tmp_path)
    assert config.steps == 320_000_000 and "meta_batch_size" not in config.hyperparameters
    config = run_config(RunSpec("pearl", "MultiTaskCheetahVel-v0", 0, "small"), tmp_path)
    assert config.steps == 100_000 and config.hyperparameters["initial_episodes"] == 1, "below 300k: short initial"
    config = run_config(RunSpec("pearl", "MultiTaskCheetahVel-v0", 0, "medium"), tmp_path)
    assert config.steps == 300_000 and "initial_episodes" not in config.hyperparameters, "the reference's data"
    config = run_config(RunSpec("pearl", ANT, 0, "medium"), tmp_path)
    assert config.steps == 45_000 and config.hyperparameters["initial_episodes"] == 1, "Ant-Goal's data is 300k"
    assert run_config(RunSpec("dtsinfer", ANT, 0, "medium"), tmp_path).steps == 300_000, "only PEARL is short"
    config = run_config(RunSpec("oracle", POINT, 0, "medium"), tmp_path)
    assert config.steps == 100_000 and config.callbacks[0]["sb3_dtsinfer.MetaEvalCallback"]["env_kwargs"] == {
        "oracle": True
    }
    assert config.callbacks[1] == {
        "sb3_dtsinfer.reproduce.checkpoints.LatestCheckpointCallback": {
            "save_freq": 10_000,
            "save_path": str(tmp_path / "checkpoints"),
        }
    }
    config = run_config(RunSpec("rl2", POINT, 0, "paper"), tmp_path)
    assert config.steps == 50_000 and config.env_wrapper == "sb3_dtsinfer.envs.RL2Wrapper" and config.n_envs == 4
    assert run_config(RunSpec("dtsinfer", POINT, 0, "smoke"), tmp_path).n_tasks == 3, "a smoke run measures 3"
    with pytest.raises(SystemExit, match="No run matches these experiments"):
        main(["--experiment", "ablation", "--envs", POINT, "--out", str(tmp_path)])


class _Built(Exception):
    """Raised by :func:`_constructor_arguments`'s stand-in model once the Zoo has built its arguments."""


def _constructor_arguments(spec: RunSpec, folder: Path, monkeypatch: pytest.MonkeyPatch) -> dict:
    """The keyword arguments with which reproduce's training constructs the model of ``spec``.

    :param spec: the run
    :param folder: its folder
    :param monkeypatch: pytest's monkeypatch (the Zoo's class of the run is replaced by a recorder)
    :return: the arguments, the env aside
    """
    from sb3_dtsinfer.reproduce.training import train_run

    seen: dict = {}

    def recording_constructor(**kwargs):
        seen.update(kwargs)
        raise _Built

    monkeypatch.setitem(rl_zoo3.utils.ALGOS, spec.zoo_algo, recording_constructor)
    if spec.zoo_algo in ALGORITHMS:  # the training registers this package's algorithms with the Zoo again
        monkeypatch.setitem(ALGORITHMS, spec.zoo_algo, recording_constructor)
    folder.mkdir()
    with pytest.raises(_Built):
        train_run(run_config(spec, folder), folder, checkpoint=None)
    del seen["env"]
    return seen


@pytest.mark.parametrize(
    ("spec", "overrides"),
    [
        (RunSpec("dtsinfer_no_zc", CHEETAH_VEL, 1, "small"), {"use_task_inference": False}),
        (RunSpec("pearl", CHEETAH_VEL, 0, "medium"), {}),
        (RunSpec("pearl", ANT, 0, "medium"), {"initial_episodes": 1}),
        (RunSpec("maml", POINT, 0, "small"), {"meta_batch_size": 5, "rollouts_per_task": 10}),
        (
            RunSpec("dtsinfer", POINT, 0, "smoke"),
            {
                "learning_starts": 200,
                "batch_size": 32,
                "context_batch_size": 8,
                "policy_kwargs": {"net_arch": [32] * 2},
            },
        ),
    ],
)
def test_the_model_is_built_with_the_packaged_entry_and_the_runs_overrides(spec, overrides, tmp_path, monkeypatch):
    packaged = yaml.safe_load(default_config(spec.zoo_algo).read_text())[spec.env]
    expected = {key: value for key, value in packaged.items() if key not in ("n_timesteps", "n_envs", "callback")}
    if "policy_kwargs" in expected:
        expected["policy_kwargs"] = eval(expected["policy_kwargs"])  # the Zoo's own reading of the YAML's string
    expected |= overrides
    arguments = _constructor_arguments(spec, tmp_path / "run", monkeypatch)
    assert arguments == {**expected, "seed": spec.seed, "tensorboard_log": None, "verbose": 1, "device": "auto"}


def test_maml_smoke_run_end_to_end(tmp_path) -> None:
    argv = ["--experiment", "navigation", "--budget", "smoke", "--seeds", "1", "--algos", "maml"]
    results = main([*argv, "--out", str(tmp_path)])
    assert [r.spec.algo for r in results] == ["maml"] and len(results[0].returns["none"]) == 3
    assert "| maml |" in (tmp_path / "report.md").read_text()


def test_oracle_smoke_run_trains_and_is_measured_on_envs_that_show_the_task(tmp_path) -> None:
    argv = ["--experiment", "navigation", "--budget", "smoke", "--seeds", "1", "--algos", "oracle"]
    results = main([*argv, "--out", str(tmp_path)])
    assert [r.spec.algo for r in results] == ["oracle"] and len(results[0].returns["none"]) == 3
    run = tmp_path / results[0].spec.folder
    model = TD3.load(next((run / "logs").rglob(f"{POINT}.zip")), device="cpu")
    assert model.observation_space.shape == (4,), "position and goal"
    config = yaml.load(next((run / "logs").rglob("config.yml")).read_text(), Loader=yaml.UnsafeLoader)
    assert dict(config)["callback"][0]["sb3_dtsinfer.MetaEvalCallback"]["env_kwargs"] == {"oracle": True}
    assert "| oracle |" in (tmp_path / "report.md").read_text()


def test_a_cell_gives_a_bootstrap_interval_only_from_three_seeds() -> None:
    assert mean_and_ci([-3.0]) == "-3.00 (1 seed)" and mean_and_ci([]) == "not run"
    assert mean_and_ci([-30.1, -31.0]) == "-30.55 (2 seeds: -30.10 / -31.00)", "both values in the order given"
    assert mean_and_ci([-3.0, -3.0]) == "-3.00 (2 seeds: -3.00 / -3.00)"
    assert mean_and_ci([-3.0, -3.0, -3.0]) == "-3.00 [-3.00, -3.00]"
    for values in ([1.0, 2.0, 6.0], [1.0, 2.0, 3.0, 4.0]):
        mean, interval = mean_and_ci(values).split(" [")
        low, high = (float(v) for v in interval.rstrip("]").split(", "))
        assert float(mean) == pytest.approx(np.mean(values)) and min(values) <= low < float(mean) < high <= max(values)


def _synthetic_run(algo: str, env: str, seed: int, last: float, train_last: float | None = None) -> RunResult:
    """A result whose clean return is ``last`` in every episode, with 3 held-out evaluations around it and, where
    given, ``train_last`` on the training tasks.

    :param algo: the algorithm
    :param env: the env
    :param seed: the seed
    :param last: the held-out return
    :param train_last: the training-task return (``None``: not measured)
    """
    returns = {noise: [last] * 3 for noise in NOISE_MODELS}
    repeats = {noise: [last - 1.0, last, last + 1.0] for noise in NOISE_MODELS}
    train = None if train_last is None else [train_last] * 3
    spec = RunSpec(algo, env, seed, "medium")
    return RunResult(spec, 100, 1.0, returns, 3, LearningCurve([], []), train, repeats)


def test_the_report_gives_an_interval_from_three_seeds_both_values_with_two_and_the_value_with_one(tmp_path) -> None:
    table = {"dtsinfer": [-10.0, -20.0, -60.0], "pearl": [-31.0, -30.1], "td3": [-140.0]}
    runs = [_synthetic_run(algo, POINT, seed, v) for algo, values in table.items() for seed, v in enumerate(values)]
    report = write_report(runs[::-1], ["navigation"], tmp_path).read_text()  # out of seed order
    held_out = report[: report.index("Training tasks")].splitlines()
    rows = {line.split(" | ")[0][2:]: line for line in held_out if line.startswith("| ")}
    assert rows["pearl"] == "| pearl | " + " | ".join(["-30.55 (2 seeds: -31.00 / -30.10)"] * 3) + " |", "seed order"
    assert rows["td3"] == "| td3 | " + " | ".join(["-140.00 (1 seed)"] * 3) + " |"
    low, high = (float(v) for v in re.search(r"-30\.00 \[(\S+), (\S+)\]", rows["dtsinfer"]).groups())
    assert -60.0 <= low < -30.0 < high <= -10.0, "the 3 seeds' mean and its interval"
    assert "[" not in rows["pearl"] + rows["td3"], "no interval below 3 seeds"
    assert "95% bootstrap confidence interval of that mean which resamples the seeds' values" in report
    assert "With 2 seeds a cell is `mean (2 seeds: a / b)`" in report
    assert "## navigation (budget medium: PointNav 100 steps; 3 seeds)" in report


def test_a_training_figure_that_repeats_the_first_held_out_evaluation_is_marked(tmp_path) -> None:
    fwdback, repeated, measured = "MultiTaskCheetahFwdBack-v0", 999.0, -33.0
    runs = [_synthetic_run("dtsinfer", fwdback, seed, 1000.0, repeated) for seed in range(2)]
    runs += [_synthetic_run("dtsinfer", CHEETAH_VEL, seed, -30.0, measured) for seed in range(2)]
    report = write_report(runs, ["comparison"], tmp_path).read_text()
    train = report[report.index("Training tasks") :]
    assert "| CheetahFwdBack‡ | 999.00 (2 seeds: 999.00 / 999.00) |" in train
    assert "| CheetahVel | -33.00 (2 seeds: -33.00 / -33.00) |" in train, "a second measurement: not marked"
    assert "‡ CheetahFwdBack: in every run the training-task figure is bit for bit the last episode" in train
    held_out = report[report.index("## comparison") : report.index("Training tasks")]
    assert "‡" not in held_out, "the held-out table is a measurement of its own"
    summary = report[report.index("## Summary") : report.index("## comparison")]
    assert "| CheetahFwdBack‡ |" in summary and "| CheetahVel |" in summary, "the summary shows training figures too"
    row = (
        "| dtsinfer | 1 | 1000.0 / 1000.0 / 1000.0 | 999.0 / 999.0 / 999.0‡ | 1000.0 / 1000.0 / 1000.0 | 1.0 | 1 | 1 |"
    )
    assert row in report[report.index("## Per seed") :], "and in the per-seed table"
    other = [replace(run, train_returns=[repeated + 1.0] * 3) if run.spec.env == fwdback else run for run in runs]
    assert "‡" not in write_report(other, ["comparison"], tmp_path).read_text()


#: The committed ``medium`` run: its run folders, the report written from them and the results page that cites it.
MEDIUM = Path(__file__).parents[1] / "docs" / "results" / "medium"


def test_the_committed_report_results_page_and_readme_are_what_the_committed_run_folders_give(tmp_path) -> None:
    experiments = ["navigation", "comparison", "ablation", "noise"]  # the report command of docs/results.md
    specs = planned_runs_in(MEDIUM, experiments, "medium", 3, None, None)
    results = [load_result(MEDIUM, spec) for spec in specs]
    assert len(results) == 52 and None not in results
    report = write_report(results, experiments, tmp_path).read_text()
    assert report == (MEDIUM / "report.md").read_text(), "run the report command of docs/results.md again"
    per_seed = report[report.index("## Per seed") : report.index("## Plots")]
    page = (MEDIUM.parent.parent / "results.md").read_text()
    for heading in re.findall(r"^### (.*)$", per_seed, flags=re.MULTILINE):
        assert f':start-after: "### {heading}"' in page, f"results.md: include the report's per-seed {heading!r}"
    summary = report[report.index("## Summary") : report.index("## navigation")]
    (summary_table,) = re.findall(r"(?:^\|.*\|\n)+", summary, flags=re.MULTILINE)
    readme = (MEDIUM.parents[2] / "README.md").read_text()
    assert summary_table in readme, "paste the report's summary table into the README again"


def test_the_noise_table_shows_the_spread_over_repeated_evaluations(smoke, tmp_path) -> None:
    seeds = [
        replace(smoke[1][0], spec=RunSpec("dtsinfer", CHEETAH_VEL, seed, "smoke"), repeat_returns=repeats)
        for seed, repeats in enumerate([{noise: [-10.0, -12.0, -14.0] for noise in NOISE_MODELS}, None])
    ]
    report = write_report(seeds, ["noise"], tmp_path).read_text()
    row = next(line for line in report.splitlines() if line.startswith("| dtsinfer† |"))
    assert row.count("; eval sd 2.00") == len(NOISE_MODELS), "the sd of the one seed with repeats"
    assert f"mean over {N_REPEATS} evaluations" in report


def test_the_report_shows_success_rates_where_the_results_have_them(smoke, tmp_path) -> None:
    plain = [replace(smoke[1][0], spec=RunSpec("dtsinfer", POINT, seed, "smoke")) for seed in range(2)]
    rates = ({"success": [0.0, 0.5, 1.0]}, {"success": [0.0, 0.0, 0.5]})
    with_success = [replace(plain[0], info_rates=rates[0], final_info_rates=rates[1]), plain[1]]
    report = write_report(with_success, ["navigation"], tmp_path).read_text()
    assert "Rate of `success` in the last adaptation episode" in report
    row = next(line for line in report.splitlines() if line.startswith("| dtsinfer† | 1.00"))
    assert row == "| dtsinfer† | 1.00 (1 seed) | 0.50 (1 seed) |", "the one seed that recorded it"
    rows = list(csv.DictReader(write_results_csv(with_success, tmp_path / "results.csv").open()))
    assert [rows[0][f"success_ep{e}"] for e in (1, 2, 3)] == ["0", "0.5", "1"]
    assert [rows[0][f"final_success_ep{e}"] for e in (1, 2, 3)] == ["0", "0", "0.5"]
    assert rows[1]["success_ep3"] == "", "a run without it"
    plain_report = write_report(plain, ["navigation"], tmp_path).read_text()
    success_block = re.compile(r"Rate of `success`[^\n]*\n\n(\|[^\n]*\n)+\n")
    assert len(success_block.findall(report)) == 1
    assert plain_report == success_block.sub("", report), "unchanged otherwise"
    assert "success" not in (write_results_csv(plain, tmp_path / "plain.csv")).read_text()


def test_held_out_fields_hold_the_clean_info_rates() -> None:
    returns = np.zeros((2, 3))
    infos = {"success": np.array([[0.0, 1.0, 1.0], [0.0, 0.0, 1.0]])}
    result = AdaptationResult(returns, [{}, {}], returns[None], np.zeros((1, 2, 0)), 0, infos, infos)
    fields = held_out_fields({"none": result, "gaussian": result})
    assert fields["info_rates"] == fields["final_info_rates"] == {"success": [0.0, 0.5, 1.0]}
    plain = AdaptationResult(returns, [{}, {}], returns[None], np.zeros((1, 2, 0)))
    assert set(held_out_fields({"none": plain})) == {"returns", "repeat_returns"}, "unchanged otherwise"


def test_a_run_below_its_budget_is_named_in_its_table_heading_and_the_protocol(smoke, tmp_path) -> None:
    runs = [
        replace(smoke[1][0], spec=RunSpec(algo, ANT, 0, "medium"), steps=steps)
        for algo, steps in [("dtsinfer", 300_000), ("pearl", 45_000), ("td3", 300_000)]
    ]
    report = write_report(runs, ["comparison"], tmp_path).read_text()
    assert "## comparison (budget medium: AntGoal 300,000 steps (pearl 45,000); 1 seed)" in report
    assert "pearl on AntGoal at the medium budget: 45,000 steps, initial_episodes 1." in report


def test_report_only_reports_the_finished_runs(smoke, tmp_path, capsys) -> None:
    out = _copy(smoke, tmp_path)
    capsys.readouterr()
    results = main([*SMOKE, "rl2", "--out", str(out), "--report-only"])
    assert [r.spec.algo for r in results] == ["dtsinfer", "td3"], "rl2 was not run"
    assert "2 of 3 runs already finished; running 0" in capsys.readouterr().out
    assert "| td3 |" in (out / "report.md").read_text() and "| rl2 |" not in (out / "report.md").read_text()
    with pytest.raises(ValueError, match="No finished run"):
        main([*SMOKE, "--out", str(tmp_path / "empty"), "--report-only"])


def test_latest_zoo_run_skips_an_interrupted_attempt(tmp_path) -> None:
    for number in (1, 2, 10):
        (tmp_path / f"{POINT}_{number}").mkdir()
    assert latest_zoo_run(tmp_path, POINT).name == f"{POINT}_10"
    with pytest.raises(FileNotFoundError):
        latest_zoo_run(tmp_path, "MultiTaskAntGoal-v0")


def test_a_symmetric_log_axis_only_when_a_run_diverged() -> None:
    assert outlier_linthresh([np.array([-200.0, -80.0, -150.0])]) is None
    assert outlier_linthresh([np.array([-200.0, -80.0, -150.0]), np.array([-17000.0])]) == 175.0


def test_an_interrupted_run_is_not_recorded(tmp_path, monkeypatch) -> None:
    """Ctrl-C inside a run's training: the Zoo saves the partial model, ``train`` exits with 130 and the run fails
    instead of writing a result that a rerun would skip."""
    from sb3_dtsinfer import DTSInfer
    from sb3_dtsinfer.reproduce.execute import execute_run

    learn = DTSInfer.learn

    def interrupted_learn(self, total_timesteps, **kwargs):
        learn(self, 300, **kwargs)
        raise KeyboardInterrupt

    monkeypatch.setattr(DTSInfer, "learn", interrupted_learn)
    with pytest.raises(SystemExit) as exit_info:
        execute_run(RunSpec("dtsinfer", POINT, 0, "smoke"), str(tmp_path / "run"))
    assert exit_info.value.code == 130
    assert not list(tmp_path.rglob("result.json"))


def test_merged_learning_curves_are_in_step_order_and_the_other_curve_wins_a_shared_step() -> None:
    from sb3_dtsinfer.reproduce.results import LearningCurve

    earlier = LearningCurve([480, 240], [[[2.0]], [[1.0]]])
    merged = earlier.merged_with(LearningCurve([720, 480], [[[4.0]], [[3.0]]]))
    assert merged == LearningCurve([240, 480, 720], [[[1.0]], [[3.0]], [[4.0]]])


def test_a_checkpoint_holds_the_update_that_follows_its_rollout(tmp_path) -> None:
    """Rollouts of 100 steps, then 10 gradient steps: the checkpoint due at step 200 is written after the update
    of that rollout (written inside the rollout, it would lack it and a resumed run would skip it)."""
    from sb3_dtsinfer.reproduce.checkpoints import LatestCheckpointCallback

    model = TD3(
        "MlpPolicy",
        "Pendulum-v1",
        learning_starts=100,
        train_freq=100,
        gradient_steps=10,
        policy_kwargs={"net_arch": [8]},
    )
    model.learn(300, callback=LatestCheckpointCallback(200, str(tmp_path)))
    saved = TD3.load(tmp_path / "checkpoint_200_steps.zip")
    assert saved.num_timesteps == 200 and saved._n_updates == 10
    assert sorted(path.name for path in tmp_path.iterdir()) == [
        "checkpoint_200_steps.zip",
        "checkpoint_replay_buffer_200_steps.pkl",
    ]


def test_a_checkpoint_stopped_while_written_is_not_taken_for_one(tmp_path, monkeypatch) -> None:
    """Stopped while the second checkpoint's replay buffer is written (a truncated file, then Ctrl-C): the files
    written so far keep their temporary names, so the first checkpoint is still the latest and still on disk."""
    from sb3_dtsinfer.reproduce.checkpoints import LatestCheckpointCallback, latest_checkpoint

    model = TD3("MlpPolicy", "Pendulum-v1", learning_starts=100, train_freq=100, policy_kwargs={"net_arch": [8]})
    save_replay_buffer = model.save_replay_buffer

    def stopped_at_the_second(path: str) -> None:
        if model.num_timesteps < 400:
            return save_replay_buffer(path)
        Path(path).write_bytes(b"trunc")
        raise KeyboardInterrupt

    monkeypatch.setattr(model, "save_replay_buffer", stopped_at_the_second)
    folder = tmp_path / "checkpoints"
    with pytest.raises(KeyboardInterrupt):
        model.learn(500, callback=LatestCheckpointCallback(200, str(folder)))
    checkpoint = latest_checkpoint(tmp_path, needs_replay_buffer=True)
    assert checkpoint is not None and checkpoint.steps == 200
    assert TD3.load(checkpoint.model).num_timesteps == 200
    assert sorted(path.name for path in folder.iterdir()) == [
        "checkpoint_200_steps.zip",
        "checkpoint_400_steps.zip.partial",
        "checkpoint_replay_buffer_200_steps.pkl",
        "checkpoint_replay_buffer_400_steps.pkl.partial",
    ]


def test_an_interrupted_run_resumes_from_its_latest_checkpoint(tmp_path, monkeypatch) -> None:
    """Interrupted twice, at 400 and at 700 of 1200 steps, with a checkpoint every 300: each rerun trains on from
    the latest checkpoint (model and replay buffer, the step count carried on), and the finished run's curve has
    the evaluations of the uninterrupted run, those made before each checkpoint kept and those after it redone."""
    from sb3_dtsinfer import DTSInfer
    from sb3_dtsinfer.reproduce.execute import execute_run

    monkeypatch.setitem(CHECKPOINT_STEPS, "smoke", 300)
    spec, folder = RunSpec("dtsinfer", POINT, 0, "smoke"), tmp_path / "run"
    learn = DTSInfer.learn

    def interrupted_learn(self, total_timesteps, **kwargs):
        learn(self, 400, **kwargs)
        raise KeyboardInterrupt

    monkeypatch.setattr(DTSInfer, "learn", interrupted_learn)
    for checkpoint in (300, 600):
        with pytest.raises(SystemExit):
            execute_run(spec, str(folder))
        assert sorted(path.name for path in (folder / "checkpoints").iterdir()) == [
            f"checkpoint_{checkpoint}_steps.zip",
            f"checkpoint_replay_buffer_{checkpoint}_steps.pkl",
        ]
    monkeypatch.setattr(DTSInfer, "learn", learn)
    result = execute_run(spec, str(folder))
    assert result.steps == 1200 and result.curve.timesteps == [240, 480, 720, 960, 1200]
    log = (folder / "train.log").read_text()
    assert log.count("Loading pretrained agent") == 2 and log.count("Loading replay buffer") == 2
    record = json.loads((folder / "resume.json").read_text())
    assert record["resumed_from"] == [300, 600] and 0 < record["carried_seconds"] < result.wall_seconds
    assert sorted(path.name for path in folder.iterdir() if path.suffix == ".npz") == ["evaluations.npz"]
    assert sorted(path.name for path in (folder / "checkpoints").iterdir()) == [
        "checkpoint_1200_steps.zip",
        "checkpoint_replay_buffer_1200_steps.pkl",
    ], "only the newest checkpoint is kept"


def test_a_run_stopped_after_its_last_checkpoint_is_measured_without_training_again(tmp_path, monkeypatch) -> None:
    """Stopped between training and its result (here: its measurement fails): the rerun measures the checkpoint
    that has every step instead of training from scratch."""
    from sb3_dtsinfer import DTSInfer
    from sb3_dtsinfer.reproduce import execute

    monkeypatch.setitem(CHECKPOINT_STEPS, "smoke", 600)
    spec, folder = RunSpec("dtsinfer", POINT, 0, "smoke"), tmp_path / "run"

    def failing_measure(*args, **kwargs):
        raise RuntimeError("stopped")

    with monkeypatch.context() as stopped:
        stopped.setattr(execute, "measure", failing_measure)
        with pytest.raises(RuntimeError, match="stopped"):
            execute.execute_run(spec, str(folder))

    def no_learn(self, total_timesteps, **kwargs):
        raise AssertionError("trained again")

    monkeypatch.setattr(DTSInfer, "learn", no_learn)
    result = execute.execute_run(spec, str(folder))
    assert result.steps == 1200 and result.curve.timesteps == [240, 480, 720, 960, 1200]
    assert json.loads((folder / "resume.json").read_text())["resumed_from"] == [1200] and result.wall_seconds > 0


def test_a_run_stopped_after_its_last_checkpoint_before_its_evaluations_were_merged_has_all_of_them(
    tmp_path, monkeypatch
) -> None:
    """Interrupted at 400 (checkpoint at 300), then stopped once the resumed attempt trained to the end but before it
    merged the evaluations made before its checkpoint: the rerun measures the last checkpoint and merges them."""
    from sb3_dtsinfer import DTSInfer
    from sb3_dtsinfer.reproduce import training
    from sb3_dtsinfer.reproduce.execute import execute_run
    from sb3_dtsinfer.reproduce.training import EARLIER_EVALUATIONS

    monkeypatch.setitem(CHECKPOINT_STEPS, "smoke", 300)
    spec, folder = RunSpec("dtsinfer", POINT, 0, "smoke"), tmp_path / "run"
    learn, zoo_train = DTSInfer.learn, training.train_zoo_entry

    def interrupted_learn(self, total_timesteps, **kwargs):
        learn(self, 400, **kwargs)
        raise KeyboardInterrupt

    def stopped_after_training(*args, **kwargs):
        zoo_train(*args, **kwargs)
        raise RuntimeError("stopped")

    monkeypatch.setattr(DTSInfer, "learn", interrupted_learn)
    with pytest.raises(SystemExit):
        execute_run(spec, str(folder))
    monkeypatch.setattr(DTSInfer, "learn", learn)
    monkeypatch.setattr(training, "train_zoo_entry", stopped_after_training)
    with pytest.raises(RuntimeError, match="stopped"):
        execute_run(spec, str(folder))
    assert (folder / EARLIER_EVALUATIONS).is_file()
    monkeypatch.setattr(training, "train_zoo_entry", zoo_train)
    result = execute_run(spec, str(folder))
    assert result.curve.timesteps == [240, 480, 720, 960, 1200]
    assert not (folder / EARLIER_EVALUATIONS).exists()
    assert json.loads((folder / "resume.json").read_text())["resumed_from"] == [300, 1200]


def test_ctrl_c_cancels_queued_runs_and_stops_running_ones(tmp_path, request) -> None:
    """The first Ctrl-C while runs train: the queued one never starts and the running worker is gone within seconds."""
    import os
    import signal
    import threading
    import time

    from sb3_dtsinfer.reproduce.execute import _execute

    specs = [RunSpec(algo, POINT, seed, "smoke") for algo in ("dtsinfer", "td3") for seed in (0, 1)]
    # Ctrl-C while the first run trains: a real SIGINT, which wakes the main thread's wait on the pool at once.
    # (``_thread.interrupt_main`` only sets a flag, which the thread blocked on the pool sees when a result arrives,
    # late or never)
    timer = threading.Timer(8.0, os.kill, (os.getpid(), signal.SIGINT))
    # Python's own SIGINT handler: in the full suite an earlier test can leave SIGINT ignored, and the runs would
    # then finish untouched
    previous_handler = signal.signal(signal.SIGINT, signal.default_int_handler)
    request.addfinalizer(lambda: signal.signal(signal.SIGINT, previous_handler))
    request.addfinalizer(timer.cancel)  # a test that fails before the interrupt leaves no SIGINT for the next ones
    timer.start()
    start = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        for _ in _execute(specs, tmp_path, 1, None, threads=1):
            pass
    assert time.perf_counter() - start < 30, "the interrupt does not wait for the queued runs"
    assert not list(tmp_path.rglob("result.json"))
    time.sleep(1)
    import multiprocessing

    assert not [child for child in multiprocessing.active_children() if child.is_alive()], "no worker left running"
    left = [thread for thread in threading.enumerate() if thread is not threading.main_thread() and not thread.daemon]
    assert not left, f"threads that would keep the interpreter from exiting: {left}"


def test_a_local_ray_instance_binds_to_the_loopback(monkeypatch, tmp_path) -> None:
    ray = pytest.importorskip("ray")
    from sb3_dtsinfer.reproduce.execute import _execute_on_ray

    seen: dict = {}

    def recording_init(**kwargs) -> None:
        seen.update(kwargs)
        raise RuntimeError("recorded")

    monkeypatch.setattr(ray, "init", recording_init)
    with pytest.raises(RuntimeError, match="recorded"):
        list(_execute_on_ray([RunSpec("td3", POINT, 0, "smoke")], tmp_path, 1, "local", threads=1))
    assert seen["_node_ip_address"] == "127.0.0.1" and seen["include_dashboard"] is False


def test_ray_that_starts_no_worker_fails_with_a_clear_error(monkeypatch) -> None:
    ray = pytest.importorskip("ray")
    from sb3_dtsinfer.reproduce.execute import _check_ray_starts_workers, _local_ray_instance

    def timing_out_get(*args, timeout: float, **kwargs) -> None:
        raise ray.exceptions.GetTimeoutError(f"no result in {timeout} s")

    with _local_ray_instance(ray, 1):  # on the loopback, its files in a temporary folder
        _check_ray_starts_workers(ray, timeout_s=60)  # a working instance passes
        monkeypatch.setattr(ray, "get", timing_out_get)
        with pytest.raises(RuntimeError, match="Ray started no worker within 5 s"):
            _check_ray_starts_workers(ray, timeout_s=5)


def test_exploration_sentence_names_how_many_episodes_only_explore() -> None:
    assert exploration_sentence(0) == "every episode is reported, none only explores"
    assert exploration_sentence(2) == "the first 2 only explore"


def test_the_paper_loss_variant_trains_dtsinfer_without_the_action_penalty(tmp_path) -> None:
    assert VARIANTS["dtsinfer_paper_loss"] == ("dtsinfer", {"action_l2": 0.0})
    assert "dtsinfer_paper_loss" in EXPERIMENTS["ablation"][0]
    assert parse_args(["--algos", "dtsinfer_paper_loss", "--out", str(tmp_path)]).algos == ["dtsinfer_paper_loss"]
    paper_loss = run_config(RunSpec("dtsinfer_paper_loss", CHEETAH_VEL, 0, "small"), tmp_path)
    assert paper_loss.hyperparameters["action_l2"] == 0.0 and paper_loss.action_l2 == 0.0
    assert run_config(RunSpec("dtsinfer_no_zc", CHEETAH_VEL, 0, "small"), tmp_path).action_l2 == 1.0, "the default"
    assert run_config(RunSpec("pearl", CHEETAH_VEL, 0, "small"), tmp_path).action_l2 is None, "not DTSInfer's"


def test_tables_mark_the_dtsinfer_runs_trained_with_an_action_penalty(tmp_path) -> None:
    returns = {noise: [-3.0, -2.0, -1.0] for noise in NOISE_MODELS}
    runs = [
        RunResult(RunSpec(algo, CHEETAH_VEL, 0, "small"), 100, 1.0, returns, 3, LearningCurve([], []), action_l2=weight)
        for algo, weight in [("dtsinfer", 1.0), ("dtsinfer_paper_loss", 0.0), ("td3", None)]
    ]
    report = write_report(runs, ["ablation"], tmp_path).read_text()
    assert "| dtsinfer†: held-out |" in report[report.index("## Summary") : report.index("## ablation")]
    body = report[report.index("## ablation") :]
    lines = [line for line in body.splitlines() if line.startswith("| ") and "---" not in line]
    assert {line.split(" | ")[0] for line in lines} == {
        "| variant",
        "| algo",
        "| dtsinfer†",
        "| dtsinfer_paper_loss",
        "| td3",
    }
    assert sum(line.startswith("| dtsinfer† |") for line in lines) == 3, "the ablation's 2 tables and the per-seed one"
    assert "† Trained with DTSInfer's `action_l2` > 0 (dtsinfer 1): an L2 penalty on the actor's actions" in report
    unmarked = write_report([replace(run, action_l2=None) for run in runs], ["ablation"], tmp_path).read_text()
    assert "†" not in unmarked
    rows = list(csv.DictReader(write_results_csv(runs, tmp_path / "results.csv").open()))
    assert [row["action_l2"] for row in rows] == ["1", "0", ""]


def _logger_table(rows: dict[str, str]) -> list[str]:
    """An SB3 logger dump as the Zoo prints it to a run's ``train.log``."""
    return ["-" * 30, *(f"|    {key:<16} | {value:<8} |" for key, value in rows.items()), "-" * 30]


def test_task_readouts_are_read_from_the_log_at_their_evaluations_less_what_a_resume_replaced(tmp_path) -> None:
    log = tmp_path / "train.log"
    first_attempt = [
        "========== MultiTaskPointNav-v0 ==========",
        *_logger_table({"task_readout_r2": "0.1", "total_timesteps": "20600"}),  # dumped after the 20k evaluation
        *_logger_table({"total_timesteps": "21200"}),
        *_logger_table({"task_readout_r2": "0.2", "total_timesteps": "40000"}),
        *_logger_table({"task_readout_r2": "0.9", "total_timesteps": "60000"}),  # after the 50k checkpoint
    ]
    resumed = [
        "========== MultiTaskPointNav-v0 ==========",
        "Overwriting n_timesteps with n=50000",
        "Loading pretrained agent",
        *_logger_table({"task_readout_r2": "-0.3", "total_timesteps": "70600"}),
    ]
    log.write_text("\n".join(first_attempt + resumed) + "\n")
    readouts = logged_task_readouts(log, 100_000, [20_000, 40_000, 70_000])
    assert readouts == [[20_000, 0.1], [40_000, 0.2], [70_000, -0.3]], "0.9 was of the attempt the resume replaced"
    assert logged_task_readouts(tmp_path / "missing.log", 100_000, [20_000]) is None
    log.write_text("\n".join(_logger_table({"total_timesteps": "20000"})))
    assert logged_task_readouts(log, 100_000, [20_000]) is None, "no read-out logged"


def test_the_report_lists_the_task_readouts_of_the_runs_that_logged_them(smoke, tmp_path) -> None:
    plain = [replace(smoke[1][0], spec=RunSpec("dtsinfer", POINT, seed, "smoke")) for seed in range(2)]
    with_readouts = [replace(plain[0], task_readouts=[[10_000, 0.5], [20_000, 0.75]]), plain[1]]
    report = write_report(with_readouts, ["navigation"], tmp_path).read_text()
    section = report[report.index("## Task read-out during training") : report.index("## Per seed")]
    rows = [line for line in section.splitlines() if line.startswith("| dtsinfer")]
    assert rows == ["| dtsinfer† | PointNav | 0 | 0.50 / 0.75 | 10k / 20k | 0.75 |"], "the one run with read-outs"
    assert "## Task read-out" not in write_report(plain, ["navigation"], tmp_path).read_text()
    assert RunResult.from_json(with_readouts[0].to_json()).task_readouts == [[10_000, 0.5], [20_000, 0.75]]
    assert "task_readouts" not in plain[1].to_json(), "the format of before without them"


def test_the_relabel_variant_trains_dtsinfer_with_task_relabelling(tmp_path) -> None:
    assert VARIANTS["dtsinfer_relabel"] == ("dtsinfer", {"relabel_probability": 0.5})
    algos, envs = EXPERIMENTS["relabelling"]
    assert algos == ["dtsinfer", "dtsinfer_relabel", "td3", "oracle"] and envs == [ANT, CHEETAH_VEL, POINT]
    config = run_config(RunSpec("dtsinfer_relabel", ANT, 0, "medium"), tmp_path)
    assert config.hyperparameters["relabel_probability"] == 0.5
    relabel_run = ["--experiment", "relabelling", "--budget", "smoke", "--seeds", "1", "--algos", "dtsinfer_relabel"]
    (result,) = main([*relabel_run, "--envs", POINT, "--out", str(tmp_path)])
    assert result.spec.algo == "dtsinfer_relabel" and result.steps == 1200
    model = DTSInfer.load(next((tmp_path / result.spec.folder / "logs").rglob(f"{POINT}.zip")))
    assert model.relabel_probability == 0.5, "the Zoo trained it with relabelling"
    report = (tmp_path / "report.md").read_text()
    section = report[report.index("## relabelling (budget smoke") : report.index("## Per seed")]
    assert section.count("| PointNav | ") == 2 and section.count(" | - | - |") == 2, "held-out and training; no paper"
