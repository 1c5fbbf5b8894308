"""The agent's names in `vtjax.config`, where AgentConfig, the variants and `validate` live.

    config = vtjax.agents.make_config("mp_drqv2_tac_gate")
    validate(config, sensors=("camera", "tactile", "proprio"))
"""

from vtjax.config import (CAMERA_DROPOUT_P, COMPUTE_DTYPES, DEFAULT_SENSORS, DRTD3_STDDEV, FUSIONS, IMAGE_SENSORS,
                          OBSERVATIONS, SENSORS, STATE_DRQV2, TRAIN_DR, VARIANTS, VECTOR_SENSORS, AgentConfig,
                          make_config, validate)

__all__ = ["CAMERA_DROPOUT_P", "COMPUTE_DTYPES", "DEFAULT_SENSORS", "DRTD3_STDDEV", "FUSIONS", "IMAGE_SENSORS",
           "OBSERVATIONS", "SENSORS", "STATE_DRQV2", "TRAIN_DR", "VARIANTS", "VECTOR_SENSORS", "AgentConfig",
           "make_config", "validate"]
