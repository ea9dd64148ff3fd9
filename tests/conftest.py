from __future__ import annotations

import numpy as np
import pytest

from octscan_env.config import CameraConfig, RobotConfig
from octscan_env.sim.kinematics import Kinematics


@pytest.fixture
def kin() -> Kinematics:
    return Kinematics(RobotConfig(), CameraConfig())


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)
