"""Every number of the pipeline, in one place, with the SPEC's defaults.

Config objects are frozen dataclasses (hashable, so jitted functions can close over them);
``validate()`` turns a bad value into one clear ``ConfigError``.

  base       the error type, the range check, the names of a field's choices
  scene      cell geometry, reward, disturbances, estimator, the reaching environment
  sequence   the scripted pick and place in classic MuJoCo
  cell       the conveyor cell: camera, stream, dispatcher
  training   the learner and the training schedule
  presets    the named schedules (``preset``) and variants (``with_variant``)
  serialize  strict JSON in and out, and ``migrate`` for configs of earlier versions
"""

from mjx_grasp.config.base import (
    BELT_REACHES,
    COMPLETION_RULES,
    EVAL_ACTORS,
    FOREIGN_KINDS,
    ROBUSTNESS_NOISES,
    SERVO_CYCLE,
    ConfigError,
)
from mjx_grasp.config.cell import PLACEMENTS, CameraConfig, CellConfig
from mjx_grasp.config.presets import (
    CONVEYOR_ENV_STEPS,
    CONVEYOR_MAX_SPEED,
    CONVEYOR_RAMP,
    PRESETS,
    TRAINING_DISTURBANCE,
    preset,
    with_variant,
)
from mjx_grasp.config.scene import DisturbanceConfig, EnvConfig, EstimatorConfig, RewardConfig, SceneConfig
from mjx_grasp.config.sequence import SequenceConfig
from mjx_grasp.config.serialize import Migration, from_dict, from_json, migrate, parse_json, to_dict, to_json
from mjx_grasp.config.training import AgentConfig, TrainConfig

__all__ = [
    "BELT_REACHES", "COMPLETION_RULES", "CONVEYOR_ENV_STEPS", "CONVEYOR_MAX_SPEED", "CONVEYOR_RAMP", "EVAL_ACTORS",
    "FOREIGN_KINDS", "PLACEMENTS", "ROBUSTNESS_NOISES",
    "PRESETS", "SERVO_CYCLE", "TRAINING_DISTURBANCE",
    "AgentConfig", "CameraConfig", "CellConfig", "ConfigError", "DisturbanceConfig", "EnvConfig", "EstimatorConfig",
    "RewardConfig", "SceneConfig", "SequenceConfig", "TrainConfig",
    "Migration", "from_dict", "from_json", "migrate", "parse_json", "preset", "to_dict", "to_json", "with_variant",
]
