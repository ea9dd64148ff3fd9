"""The Gymnasium layer: the one composed env, its robot models and sensing modes, registration."""

from octscan_env.envs.octscan import OCTScanEnv, check_action
from octscan_env.envs.registration import ENV_IDS, MAX_EPISODE_STEPS, PRESETS, register_envs
from octscan_env.envs.robots import ROBOT_MODELS, BacklashRobot, IdealRobot, RobotModel
from octscan_env.envs.sensing import SENSING_MODES, ModelSensing, SensingMode, VisionSensing

__all__ = [
    "ENV_IDS",
    "MAX_EPISODE_STEPS",
    "PRESETS",
    "ROBOT_MODELS",
    "SENSING_MODES",
    "BacklashRobot",
    "IdealRobot",
    "ModelSensing",
    "OCTScanEnv",
    "RobotModel",
    "SensingMode",
    "VisionSensing",
    "check_action",
    "register_envs",
]
