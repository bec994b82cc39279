from sb3_dtsinfer.common.task_inference import DEFAULT_TOTAL_TIMESTEPS
from sb3_dtsinfer.dtsinfer.dtsinfer import DTSInfer
from sb3_dtsinfer.dtsinfer.policies import DTSInferPolicy, MlpPolicy, StateVAE

__all__ = ["DEFAULT_TOTAL_TIMESTEPS", "DTSInfer", "DTSInferPolicy", "MlpPolicy", "StateVAE"]
