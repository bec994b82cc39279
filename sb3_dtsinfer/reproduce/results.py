"""What a run measured: its learning curve and its ``result.json`` (:class:`RunResult`), written whole or not at
all, and read back."""

from __future__ import annotations

import json
import re
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from sb3_dtsinfer.reproduce.checkpoints import partial_name
from sb3_dtsinfer.reproduce.plan import RunSpec

#: A run's learning curve (:class:`~sb3_dtsinfer.MetaEvalCallback`'s file).
EVALUATIONS = "evaluations.npz"
#: A run's console output (the Zoo's, with SB3's logger tables), appended to by every attempt.
TRAIN_LOG = "train.log"
#: The rows of an SB3 logger table that :func:`logged_task_readouts` reads.
_READOUT_ROW = re.compile(r"^\|\s+task_readout_r2\s+\|\s+(\S+)\s+\|$")
_STEPS_ROW = re.compile(r"^\|\s+total_timesteps\s+\|\s+(\d+)\s+\|$")
#: The Zoo's lines of an attempt that resumed from a checkpoint: the steps it has left, then the load.
_STEPS_LEFT_ROW = re.compile(r"^Overwriting n_timesteps with n=(\d+)$")
_RESUMED_ROW = "Loading pretrained agent"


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
    :param returns: noise model (:data:`~sb3_dtsinfer.noise_evaluation.NOISE_MODELS`) -> mean return over the
        held-out tasks by adaptation episode
    :param n_tasks: the number of held-out tasks measured (and of training tasks)
    :param curve: the learning curve
    :param train_returns: the clean mean return over the first ``n_tasks`` training tasks by adaptation episode, with
        the held-out tasks' protocol (the paper's Table I reports training-task returns)
    :param repeat_returns: noise model -> the last episode's mean return over the held-out tasks in each of the
        :data:`~sb3_dtsinfer.reproduce.plan.N_REPEATS` evaluations (``returns`` is their mean)
    :param torch_threads: the torch threads the run trained with (``wall_seconds`` depends on them; results written
        before the option existed trained with one)
    :param info_rates: info key (e.g. ``success``) -> clean rate over the held-out tasks by adaptation episode of the
        key true at any step (``None``: no info key recorded)
    :param final_info_rates: info key -> the same at the episode's last step
    :param action_l2: the weight of DTSInfer's action penalty (``action_l2``, not in the paper's actor loss) the run
        trained with (``None``: not a DTSInfer run, or a result written before it was recorded)
    :param task_readouts: ``[step, R^2]`` of each ``meta_eval/task_readout_r2`` that
        :class:`~sb3_dtsinfer.MetaEvalCallback` logged in training, in step order (``None``: none logged);
        :func:`load_result` reads them from the run's ``train.log`` where ``result.json`` lacks them

    ``train_returns`` and ``repeat_returns`` are ``None`` in results written before they were measured, until
    :func:`~sb3_dtsinfer.reproduce.measurement.add_missing_measurements` measures the run's saved model.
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
    info_rates: dict[str, list[float]] | None = None
    final_info_rates: dict[str, list[float]] | None = None
    action_l2: float | None = None
    task_readouts: list[list[float]] | None = None

    def to_json(self) -> str:
        """The ``result.json`` text (the spec and the curve as JSON objects; the info rates, ``action_l2`` and the
        task read-outs only when recorded, so a run without them writes the format of before)."""
        fields = asdict(self)
        for name in ("info_rates", "final_info_rates", "action_l2", "task_readouts"):
            if fields[name] is None:
                del fields[name]
        return json.dumps(fields, indent=1)

    @classmethod
    def from_json(cls, text: str) -> RunResult:
        """The result that :meth:`to_json` wrote.

        :param text: a ``result.json`` text
        """
        data = json.loads(text)
        spec, curve = RunSpec(**data.pop("spec")), LearningCurve(**data.pop("curve"))
        return cls(spec=spec, curve=curve, **data)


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


def load_result(out: Path, spec: RunSpec) -> RunResult | None:
    """The saved result of ``spec`` (``None``: not run yet, or its ``result.json`` is unreadable).

    :param out: the output folder
    :param spec: the run
    """
    path = out / spec.folder / "result.json"
    if not path.is_file():
        return None
    try:
        result = RunResult.from_json(path.read_text())
    except (ValueError, KeyError, TypeError) as error:  # json.JSONDecodeError is a ValueError
        print(f"{path} is unreadable ({error}): the run is done again")
        return None
    if result.task_readouts is None:
        readouts = logged_task_readouts(path.parent / TRAIN_LOG, result.steps, result.curve.timesteps)
        result = replace(result, task_readouts=readouts)
    return result


def logged_task_readouts(path: Path, steps: int, evaluation_steps: list[int]) -> list[list[float]] | None:
    """``[step, R^2]`` of each ``meta_eval/task_readout_r2`` in a run's ``train.log``, at the step of the evaluation
    of ``evaluation_steps`` (the run's learning curve) that logged it, in step order.

    SB3's logger prints the read-out in the table of the next dump at or after its evaluation, beside that dump's
    ``time/total_timesteps``. Every attempt of a run appends to the log; an attempt that resumed from a checkpoint
    (``Loading pretrained agent``, with ``n_timesteps`` the steps it had left of ``steps``) replaces what earlier
    attempts logged after that checkpoint.

    :param path: the ``train.log``
    :param steps: the run's training steps
    :param evaluation_steps: the steps of the run's evaluations
    :return: the read-outs, or ``None`` where the file is missing or logged none
    """
    if not path.is_file() or not evaluation_steps:
        return None
    logged: list[tuple[int, float]] = []
    readout, steps_left = None, 0
    for line in path.read_text(errors="replace").splitlines():
        if match := _STEPS_LEFT_ROW.match(line):
            steps_left = int(match.group(1))
        elif line == _RESUMED_ROW:
            logged = [(step, value) for step, value in logged if step <= steps - steps_left]
        elif match := _READOUT_ROW.match(line):
            readout = float(match.group(1))
        elif (match := _STEPS_ROW.match(line)) and readout is not None:
            logged.append((int(match.group(1)), readout))
            readout = None
    by_evaluation = {}
    for step, value in logged:
        done = [evaluation for evaluation in evaluation_steps if evaluation <= step]
        if done:
            by_evaluation[max(done)] = value
    return [[step, by_evaluation[step]] for step in sorted(by_evaluation)] or None
