"""Robot models: what stands between the commanded and the true joints, drawn per episode.

A robot model is a class behind the small :class:`RobotModel` protocol, registered in
:data:`ROBOT_MODELS` under the name ``EnvConfig.robot_model`` selects. Adding one is a new class
and one line in the table.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar, Protocol

import numpy as np

from octscan_env.config import EnvConfig, RobotConfig
from octscan_env.sim.actuation import Actuation, BacklashActuation, IdealActuation
from octscan_env.sim.model_errors import check_model_error_ranges, sample_episode_model


class RobotModel(Protocol):
    """Per-episode true robot and actuation; ``defaults`` fill the config's ``None`` fields."""

    defaults: ClassVar[Mapping[str, Any]]  # keys: schedule, pixel_noise, q_noise, camera_estimate,
    # charuco_motion

    def __init__(self, cfg: EnvConfig) -> None: ...

    def sample_episode(self, rng: np.random.Generator) -> tuple[RobotConfig, Actuation]:
        """The episode's true robot model and actuation, drawn from ``rng`` only."""
        ...

    def info(self) -> dict[str, Any]:
        """What goes into ``info`` (never into an observation)."""
        ...


class IdealRobot:
    """The nominal model, exactly; joints follow the commands."""

    defaults: ClassVar[Mapping[str, Any]] = {
        "schedule": "timed",
        "pixel_noise": 0.0,
        "q_noise": (0.0, 0.0, 0.0, 0.0, 0.0),
        "camera_estimate": "true",
        "charuco_motion": 0.0,  # [mm] the command is the camera: ChArUco on its period only
    }

    def __init__(self, cfg: EnvConfig) -> None:
        self.nominal = cfg.robot
        self.actuation = IdealActuation()

    def sample_episode(self, rng: np.random.Generator) -> tuple[RobotConfig, Actuation]:
        return self.nominal, self.actuation

    def info(self) -> dict[str, Any]:
        return {}


class BacklashRobot:
    """Tendon backlash on every joint and robot model errors, drawn per episode.

    Widths and model errors are drawn from :class:`~octscan_env.config.BacklashConfig` with the
    env's RNG; the draws are in ``info["backlash"]``.
    """

    # std of the estimate [rad, rad, mm, mm, mm]: instrument joints from the markers; the camera
    # translation from the board, as the vision pipeline estimates it (ChArUco fused with the
    # camera play: 0.149 mm mean / 0.133 median 2D error on OCTScanBacklashVision-v0, `octscan
    # perception --env OCTScanBacklashVision-v0 --episodes 3 --seed 10000`, i.e. 0.12 mm per axis;
    # 0.047 mm mean since the tracker regresses J_c and the board is fitted on camera motion,
    # 2026-12-15: this default is kept, the model-mode results were measured with it).
    # "commanded" (the encoders alone, blind to the camera tendons' play) biases probe_px by the
    # play: the QP servo's coverage falls from 0.96 to 0.71 (10 seeds from 10000, paper's servo).
    defaults: ClassVar[Mapping[str, Any]] = {
        "schedule": "gated",
        "pixel_noise": 1.0,  # [px] std of the marker-based probe image position
        "q_noise": (0.005, 0.005, 0.05, 0.12, 0.12),
        "camera_estimate": "board",
        # [mm] vision: a ChArUco frame also after 4 mm of commanded camera motion (the play and
        # J_c error grow with it). Selected on random scenes (QP servo, gated, seeds 9000-9099 /
        # 30000-30099, median coverage): 0 (period only) 0.971 / 0.969, 1 0.981 / -, 2 0.982 /
        # 0.976, 4 0.986 / 0.983, 8 0.982 / 0.982 (former tracker, 0: 0.965 / 0.965); with the
        # period counted from the last fit (the default) 4 mm: 0.987 / 0.984
        "charuco_motion": 4.0,
    }

    def __init__(self, cfg: EnvConfig) -> None:
        check_model_error_ranges(cfg.backlash, cfg.robot)  # not at a later reset
        self.cfg = cfg.backlash
        self.nominal = cfg.robot
        self.draws: dict[str, Any] = {}
        self.actuation: BacklashActuation | None = None

    def sample_episode(self, rng: np.random.Generator) -> tuple[RobotConfig, Actuation]:
        robot, actuation, draws = sample_episode_model(self.cfg, self.nominal, rng)
        self.actuation, self.draws = actuation, draws
        return robot, actuation

    def info(self) -> dict[str, Any]:
        assert self.actuation is not None, "sample_episode() first"
        return {
            "backlash": dict(self.draws),
            "backlash_offset0": self.actuation.offset0.tolist(),
            "joint_gap": self.actuation.gap.copy(),  # (5,) x_cmd - x_true
        }


ROBOT_MODELS: dict[str, type[RobotModel]] = {
    "ideal": IdealRobot,
    "backlash": BacklashRobot,
}
