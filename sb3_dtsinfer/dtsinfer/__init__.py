from sb3_dtsinfer.dtsinfer.dtsinfer import DEFAULT_TOTAL_TIMESTEPS, DTSInfer
from sb3_dtsinfer.dtsinfer.policies import DTSInferPolicy, MlpPolicy, StateVAE

__all__ = ["DEFAULT_TOTAL_TIMESTEPS", "DTSInfer", "DTSInferPolicy", "MlpPolicy", "StateVAE"]
