"""What the reproduction runs: the experiments, the algorithm variants, the budgets and their overrides, the paper's
numbers, and the planned runs (their hyperparameters: :mod:`~sb3_dtsinfer.reproduce.run_config`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sb3_dtsinfer.envs import ENV_IDS

POINT, CHEETAH_VEL, FWD_BACK, ANT = (
    "MultiTaskPointNav-v0",
    "MultiTaskCheetahVel-v0",
    "MultiTaskCheetahFwdBack-v0",
    "MultiTaskAntGoal-v0",
)
#: The ``relabel_probability`` of the ``dtsinfer_relabel`` variant: half of each meta-batch's tasks relabelled.
RELABEL_PROBABILITY = 0.5
#: Algorithm name in the report -> (Zoo ``--algo``, hyperparameters added to its packaged entry).
#: ``dtsinfer_paper_loss``: DTSInfer with the paper's actor loss, without the action penalty (``action_l2``, 1.0 by
#: default) that the other DTSInfer variants add to it. ``dtsinfer_relabel``: DTSInfer with hindsight task
#: relabelling (:mod:`~sb3_dtsinfer.common.relabelling`, after HTR), not in the paper.
VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "dtsinfer": ("dtsinfer", {}),
    "dtsinfer_no_prior": ("dtsinfer", {"use_meta_prior": False}),
    "dtsinfer_no_zc": ("dtsinfer", {"use_task_inference": False}),
    "dtsinfer_no_zs": ("dtsinfer", {"use_state_inference": False}),
    "dtsinfer_paper_loss": ("dtsinfer", {"action_l2": 0.0}),
    "dtsinfer_relabel": ("dtsinfer", {"relabel_probability": RELABEL_PROBABILITY}),
    "pearl": ("pearl", {}),
    "maml": ("maml", {}),
    "promp": ("promp", {}),
    "rl2": ("ppo_lstm", {}),
    "td3": ("td3", {}),
    "oracle": ("td3", {}),
}
#: Variant -> ``gym.make`` keyword arguments of its training and evaluation envs. ``oracle``: TD3 that observes the
#: task (``oracle=True``), the upper bound of every table where it applies.
VARIANT_ENV_KWARGS: dict[str, dict[str, Any]] = {"oracle": {"oracle": True}}
#: Experiment -> (algorithms, envs).
EXPERIMENTS: dict[str, tuple[list[str], list[str]]] = {
    "comparison": (["dtsinfer", "pearl", "maml", "promp", "rl2", "td3", "oracle"], [CHEETAH_VEL, FWD_BACK, ANT]),
    "ablation": (
        ["dtsinfer", "dtsinfer_no_prior", "dtsinfer_no_zc", "dtsinfer_no_zs", "dtsinfer_paper_loss", "td3", "oracle"],
        [CHEETAH_VEL],
    ),
    "navigation": (["dtsinfer", "pearl", "maml", "rl2", "td3", "oracle"], [POINT]),
    "noise": (["dtsinfer", "pearl", "td3"], [CHEETAH_VEL]),
    "relabelling": (["dtsinfer", "dtsinfer_relabel", "td3", "oracle"], [ANT, CHEETAH_VEL, POINT]),
}
#: Budget -> env -> training steps (``None``: the packaged entry's ``n_timesteps``).
BUDGET_STEPS: dict[str, dict[str, int | None]] = {
    "smoke": dict.fromkeys(ENV_IDS, 1200),
    "small": {POINT: 50_000, CHEETAH_VEL: 100_000, FWD_BACK: 100_000, ANT: 100_000},
    "medium": {POINT: 100_000, CHEETAH_VEL: 300_000, FWD_BACK: 300_000, ANT: 300_000},
    "paper": dict.fromkeys(ENV_IDS, None),
}
#: Budget -> env steps between a run's checkpoints (model and replay buffer; ``None``: none), from which an
#: interrupted run resumes (:mod:`~sb3_dtsinfer.reproduce.checkpoints`).
CHECKPOINT_STEPS: dict[str, int | None] = {"smoke": None, "small": None, "medium": 10_000, "paper": 100_000}
#: Smoke runs: tiny nets and warm-ups per Zoo algorithm, so that the whole pipeline runs in seconds.
SMOKE_OVERRIDES: dict[str, dict[str, Any]] = {
    "dtsinfer": {"learning_starts": 200, "batch_size": 32, "context_batch_size": 8},
    "pearl": {
        "initial_episodes": 0,
        "tasks_per_iteration": 1,
        "train_steps_per_iteration": 50,
        "batch_size": 32,  # 8 per task (batch_size counts all tasks)
        "context_batch_size": 8,
        "task_batch_size": 4,
    },
    "td3": {"learning_starts": 200, "batch_size": 32},
    "ppo_lstm": {"n_envs": 1, "n_steps": 200, "batch_size": 200},
    "maml": {"meta_batch_size": 1, "rollouts_per_task": 2, "n_envs": 2},
    "promp": {"meta_batch_size": 1, "rollouts_per_task": 2, "n_envs": 2},
}
SMOKE_POLICY = {
    "dtsinfer": "dict(net_arch=[32, 32])",
    "pearl": "dict(net_arch=[32, 32], task_encoder_arch=[32])",
    "td3": "dict(net_arch=[32, 32])",
    "ppo_lstm": "dict(net_arch=[32], lstm_hidden_size=16)",
    "maml": "dict(net_arch=[16])",
    "promp": "dict(net_arch=[16])",
}
#: MAML and ProMP below the paper's budget: one iteration of the references' 40 tasks x 20 trajectories is 320k
#: steps, more than a small budget; 5 tasks x 10 trajectories (20k steps) give the small budgets 2-5 iterations.
GRADIENT_META_SHORT = {"meta_batch_size": 5, "rollouts_per_task": 10, "n_envs": 10}
#: PEARL on the budgets below 300k steps: initial episodes per training task (the reference's 2000 steps on each of
#: the 100 Cheetah-Vel tasks are 200k steps, which a 100k-step run would spend without training). From ``medium`` on
#: PEARL collects the reference's initial data, and trains fewer iterations than one initial episode would give (the
#: hours each takes: docs/pearl_reference.md and docs/results.md).
PEARL_SHORT_INITIAL_EPISODES = 1
PEARL_SHORT_INITIAL_BUDGETS = ("smoke", "small")
#: (budget, variant, env) -> (training steps, hyperparameters added): runs that train fewer steps than their budget
#: because one CPU session cannot afford it. PEARL on Ant-Goal: the reference's initial data (2000 steps on each of
#: the 150 training tasks) is the medium budget's whole 300k steps, so the run would never train; and one reference
#: iteration (5000 env steps, then 4000 gradient steps of 10 tasks x 256 transitions) is slow on one CPU thread
#: (``benchmarks/results/pearl_speed_antgoal_threads1.json``, docs/results.md), so 300k steps after one initial
#: episode per task (54 iterations) are out of reach. The medium run collects one episode per task and trains 3
#: iterations: 45k steps, 12k gradient steps.
SHORT_RUNS: dict[tuple[str, str, str], tuple[int, dict[str, Any]]] = {
    ("medium", "pearl", ANT): (45_000, {"initial_episodes": PEARL_SHORT_INITIAL_EPISODES}),
}
N_EPISODES = 3
#: Of them, how many only explore before the posterior is first inferred (see ``evaluate_adaptation``).
EXPLORATION_EPISODES = 0
#: Evaluations of each run on the held-out tasks, clean and under each noise model (the noise experiment's spread
#: over evaluations; the returns are their mean).
N_REPEATS = 3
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

    @property
    def zoo_algo(self) -> str:
        """The Zoo ``--algo`` that trains the run (see :data:`VARIANTS`)."""
        return VARIANTS[self.algo][0]

    @property
    def env_kwargs(self) -> dict[str, Any]:
        """``gym.make`` keyword arguments of the run's envs (see :data:`VARIANT_ENV_KWARGS`)."""
        return dict(VARIANT_ENV_KWARGS.get(self.algo, {}))


def plan_runs(
    experiments: Sequence[str], budget: str, seeds: int, algos: Sequence[str] | None, envs: Sequence[str] | None
) -> list[RunSpec]:
    """The runs of ``experiments`` (each one once), restricted to ``algos`` and ``envs`` when given.

    :param experiments: names of :data:`EXPERIMENTS`
    :param budget: a name of :data:`BUDGET_STEPS`
    :param seeds: seeds ``0 .. seeds - 1`` per (algorithm, env)
    :param algos: only these algorithms (``None``: all of each experiment)
    :param envs: only these envs (``None``: all of each experiment)
    :return: the runs, sorted
    """
    pairs = planned_algorithms_and_envs(experiments, algos, envs)
    return sorted(RunSpec(algo, env, seed, budget) for algo, env in pairs for seed in range(seeds))


def planned_runs_in(
    out: Path,
    experiments: Sequence[str],
    budget: str,
    seeds: int,
    algos: Sequence[str] | None,
    envs: Sequence[str] | None,
) -> list[RunSpec]:
    """The runs of :func:`plan_runs` whose folder exists below ``out``, found from the folders there instead of by
    enumerating every seed: a report of what exists takes as long as the folders are few, whatever ``seeds``.

    :param out: the output folder
    :param experiments: names of :data:`EXPERIMENTS`
    :param budget: a name of :data:`BUDGET_STEPS`
    :param seeds: seeds ``0 .. seeds - 1`` per (algorithm, env)
    :param algos: only these algorithms (``None``: all of each experiment)
    :param envs: only these envs (``None``: all of each experiment)
    :return: the runs, sorted
    """
    runs = []
    for algo, env in planned_algorithms_and_envs(experiments, algos, envs):
        seed_folders = out / RunSpec(algo, env, 0, budget).folder.parent
        for folder in seed_folders.glob("seed*") if seed_folders.is_dir() else ():
            seed = folder.name.removeprefix("seed")
            if seed.isdigit() and int(seed) < seeds:
                runs.append(RunSpec(algo, env, int(seed), budget))
    return sorted(runs)


def planned_algorithms_and_envs(
    experiments: Sequence[str], algos: Sequence[str] | None, envs: Sequence[str] | None
) -> set[tuple[str, str]]:
    """The ``(algorithm, env)`` pairs of ``experiments``, restricted to ``algos`` and ``envs`` when given.

    :param experiments: names of :data:`EXPERIMENTS`
    :param algos: only these algorithms (``None``: all of each experiment)
    :param envs: only these envs (``None``: all of each experiment)
    """
    return {
        (algo, env)
        for experiment in experiments
        for algo in EXPERIMENTS[experiment][0]
        for env in EXPERIMENTS[experiment][1]
        if (algos is None or algo in algos) and (envs is None or env in envs)
    }
