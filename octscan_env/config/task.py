"""Task configuration: schedule, thresholds, start state, reward weights."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import ClassVar

from octscan_env.config.base import check_types, require

MAX_START_NOISE_RAD = 1.0  # [rad] start_noise's joint part; 1.5 measured fine, 3 stalls 3 of 4


@dataclass(frozen=True)
class TaskConfig:
    """Path-tracking task: schedule, thresholds, start state."""

    # "timed" (paper §V) | "gated" (Algorithm 1); None: the robot/sensing default (timed for the
    # ideal robot in model mode, gated otherwise)
    schedule: str | None = None
    positioning_steps: int = 30  # steps on the first target before the timed schedule advances
    e_o_threshold: float = 0.1  # [-] |n.m| gate threshold e_o,t
    # [px] image-error gate threshold e_i,t: the paper's 10 px at its ~8.25 px/mm, i.e. 1.21 mm. Our
    # camera sees the probe at 6.49 px/mm (fx / z over the tracking steps of the backlash vision
    # experiment), so the same gate is 7.9 px here. Measured on OCTScanBacklashVision-v0 (paper's
    # servo, gated, 20 seeds from 10000, python -m baselines.experiment --e-i X, 2026-12-14):
    # 10 px 2.17 px mean / coverage 0.952 (min 0.77); 7.9 px 2.15 / 0.967 (min 0.84). The paper's
    # gate in millimetres is the default; e_i_threshold=10 is its value in pixels.
    e_i_threshold: float = 7.9
    preview: int = 5  # number of future targets in the observation
    coverage_tol: float = 1.0  # [mm] 3D error under which a path sample counts as scanned
    # [-] coverage a finished path needs to be a success (info["is_success"]): on the timed
    # schedule the targets run to the path's end whatever the probe does
    success_coverage: float = 0.95
    start_height: float = 6.0  # [mm] initial probe height above P_start along m
    start_noise: tuple[float, float] = (
        2.0,
        0.1,
    )  # [mm, rad] uniform perturbation of start position / joints

    # documented interval of every number (element-wise for tuples), checked by check_types
    RANGES: ClassVar[dict[str, str]] = {
        "positioning_steps": "[0, 1e6] steps",
        "e_o_threshold": "(0, 1]",
        "e_i_threshold": "(0, 1e4] px",
        "preview": "[1, 100] targets",
        "coverage_tol": "(0, 100] mm",
        "success_coverage": "[0, 1]",
        "start_height": "[0, 100] mm",
        "start_noise": "[0, 10] mm, rad",
    }

    def __post_init__(self) -> None:
        check_types(self)
        require(
            self.start_noise[1] <= MAX_START_NOISE_RAD,
            f"TaskConfig.start_noise[1] (the joints' perturbation) must be <= "
            f"{MAX_START_NOISE_RAD} rad, got {self.start_noise[1]}: beyond it the start pose "
            "lands on the joint limits (beta +-2.1, alpha -4.71), where the servo stalls",
        )
        require(
            self.schedule in ("timed", "gated", None),
            f"TaskConfig.schedule must be 'timed' or 'gated', got {self.schedule!r}",
        )


@dataclass(frozen=True)
class RewardConfig:
    """Weights of the named reward terms; the reward is sum(weight * term)."""

    image: float = 1.0  # term: -min(e_i / e_i,t, 5)
    orientation: float = 1.0  # term: -min(|n.m| / e_o,t, 5)
    depth: float = 1.0  # term: -min(|depth error| / 1 mm, 5)
    progress: float = 1.0  # term: +1 per path sample advanced
    safety: float = 10.0  # term: -1 on a safety violation
    effort: float = 0.01  # term: -||dq / dq_max||^2

    # documented interval of every number (element-wise for tuples), checked by check_types
    RANGES: ClassVar[dict[str, str]] = {
        "image": "[-1e6, 1e6]",
        "orientation": "[-1e6, 1e6]",
        "depth": "[-1e6, 1e6]",
        "progress": "[-1e6, 1e6]",
        "safety": "[-1e6, 1e6]",
        "effort": "[-1e6, 1e6]",
    }

    def __post_init__(self) -> None:
        check_types(self)

    def as_dict(self) -> dict[str, float]:
        # shallow (fields are floats): dataclasses.asdict deep-copies and was 19 % of a step
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
