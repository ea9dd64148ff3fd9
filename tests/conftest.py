from __future__ import annotations

import signal
from collections.abc import Callable
from pathlib import Path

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


def _sigint_default() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.fixture
def child_sigint() -> Callable[[], None]:
    """``preexec_fn`` giving a child SIGINT's default disposition: a suite started in the
    background of a non-interactive shell ignores SIGINT, and children inherit that."""
    return _sigint_default


@pytest.fixture
def work(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An empty working directory; Minari datasets go beside it, not into it."""
    d = tmp_path / "work"
    d.mkdir()
    monkeypatch.chdir(d)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    return d
