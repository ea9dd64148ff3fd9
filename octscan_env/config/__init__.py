"""One configuration tree of frozen, validated dataclasses (units in comments).

:class:`EnvConfig` is the root of everything an environment needs; the servo
(:class:`baselines.servo.ServoConfig`) and training (:class:`agents.config.TrainConfig`) sections
hang off :class:`agents.config.RunConfig`. Build any section from a nested mapping with
:func:`from_dict` (the nesting follows the field types; unknown keys are rejected at every level)
and change it with :func:`replace`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from octscan_env.config.base import check_types, finite, from_dict, replace, require
from octscan_env.config.robot import JOINT_NAMES, BacklashConfig, CameraConfig, RobotConfig
from octscan_env.config.scenario import ScenarioConfig
from octscan_env.config.scene import ContactConfig, OCTConfig, PathConfig, SurfaceConfig
from octscan_env.config.sensing import (
    BScanConfig,
    Occluder,
    PerceptionConfig,
    RenderConfig,
    VisionConfig,
)
from octscan_env.config.task import RewardConfig, TaskConfig


@dataclass(frozen=True)
class EnvConfig:
    """Everything an ``OCTScan`` environment needs: robot model x sensing mode, scene, task."""

    robot_model: str = "ideal"  # "ideal" | "backlash" (see octscan_env.envs.robots.ROBOT_MODELS)
    sensing: str = "model"  # "model" | "vision" (see octscan_env.envs.sensing.SENSING_MODES)
    camera: CameraConfig = field(default_factory=CameraConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    surface: SurfaceConfig = field(default_factory=SurfaceConfig)
    path: PathConfig = field(default_factory=PathConfig)
    oct: OCTConfig = field(default_factory=OCTConfig)
    contact: ContactConfig = field(default_factory=ContactConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    task: TaskConfig = field(default_factory=TaskConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    backlash: BacklashConfig = field(default_factory=BacklashConfig)  # robot_model="backlash"
    vision: VisionConfig = field(default_factory=VisionConfig)  # sensing="vision"
    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)  # fixed or random scenes

    def __post_init__(self) -> None:
        check_types(self)
        cam = self.camera
        for i, (u, v) in enumerate(self.path.polyline_px if self.path.kind == "polyline" else ()):
            require(
                0 <= u <= cam.width and 0 <= v <= cam.height,
                f"PathConfig.polyline_px[{i}] = {(u, v)} is outside the {cam.width}x{cam.height} "
                "px image",
            )


__all__ = [
    "JOINT_NAMES",
    "BScanConfig",
    "BacklashConfig",
    "CameraConfig",
    "ContactConfig",
    "EnvConfig",
    "OCTConfig",
    "Occluder",
    "PathConfig",
    "PerceptionConfig",
    "RenderConfig",
    "RewardConfig",
    "ScenarioConfig",
    "SurfaceConfig",
    "TaskConfig",
    "VisionConfig",
    "check_types",
    "finite",
    "from_dict",
    "replace",
    "require",
]
