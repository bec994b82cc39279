"""RL Zoo integration: this package's algorithms in ``rl_zoo3.ALGOS`` and its hyperparameter files as defaults."""

from __future__ import annotations

from collections.abc import Sequence
from importlib import resources
from pathlib import Path

import rl_zoo3.utils

import sb3_dtsinfer.envs  # noqa: F401  (registers the environments)
from sb3_dtsinfer.registry import ALGORITHMS

CONFIG_FLAGS = ("-conf", "--conf-file")


def register_with_zoo() -> None:
    """Add this package's algorithms to the Zoo's ``ALGOS`` (the Zoo builds its ``--algo`` choices from it)."""
    rl_zoo3.utils.ALGOS.update(ALGORITHMS)


def default_config(algo: str) -> Path:
    """The packaged hyperparameter file of ``algo`` (``sb3_dtsinfer/zoo_configs/<algo>.yml``)."""
    path = Path(str(resources.files("sb3_dtsinfer.zoo_configs") / f"{algo}.yml"))
    if not path.is_file():
        raise FileNotFoundError(f"No hyperparameter file for {algo!r} in sb3_dtsinfer.zoo_configs")
    return path


def with_default_config(argv: Sequence[str]) -> list[str]:
    """``argv`` with ``-conf <packaged file>`` added when it names one of this package's algorithms and no config."""
    argv = list(argv)
    if any(flag in argv for flag in CONFIG_FLAGS) or "--algo" not in argv:
        return argv
    algo = argv[argv.index("--algo") + 1] if argv.index("--algo") + 1 < len(argv) else None
    if algo not in ALGORITHMS:
        return argv
    return [*argv, "-conf", str(default_config(algo))]
