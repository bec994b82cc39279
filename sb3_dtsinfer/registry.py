"""The algorithms of this package by their command-line (and RL Zoo) names."""

from __future__ import annotations

from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_dtsinfer.dtsinfer import DTSInfer
from sb3_dtsinfer.maml import MAML
from sb3_dtsinfer.pearl import PEARL
from sb3_dtsinfer.promp import ProMP

#: ``--algo`` name -> algorithm class (the evaluate, plot and Zoo commands load and train these).
ALGORITHMS: dict[str, type[BaseAlgorithm]] = {"dtsinfer": DTSInfer, "pearl": PEARL, "maml": MAML, "promp": ProMP}
