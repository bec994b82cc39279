"""RL Zoo hyperparameter files, installed as ``sb3_dtsinfer.zoo_configs`` (see :mod:`sb3_dtsinfer.zoo`)."""
