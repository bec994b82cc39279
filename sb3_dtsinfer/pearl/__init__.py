from sb3_dtsinfer.pearl.pearl import PEARL
from sb3_dtsinfer.pearl.policies import MlpPolicy, PEARLPolicy

__all__ = ["PEARL", "MlpPolicy", "PEARLPolicy"]
