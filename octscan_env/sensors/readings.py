"""Raw sensor data of one step, as handed to a perception (no simulator objects inside)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from octscan_env.sensors.camera_frame import CameraFrame
from octscan_env.sim.simulator import SimState


@dataclass
class StateReading:
    """Model mode: the true state and the true surface normal at the current target.

    Model-mode perception adds calibrated noise to these (no rendering).
    """

    state: SimState
    normal: np.ndarray  # (3,) true m at the current target


@dataclass
class ImageReading:
    """Vision mode: the endoscopic frame (lazy: rendered view by view) and the OCT B-scan."""

    frame: CameraFrame  # full / region / downsampled views, each rendered on first request
    bscan: np.ndarray  # (rows, n_alines) uint8 polar B-scan

    @property
    def camera(self) -> np.ndarray:
        """(H, W, 3) uint8 RGB frame at full resolution (rendered on first access)."""
        return self.frame.full()
