"""Robot configuration: camera, STRAS kinematic model, tendon backlash and model errors."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from octscan_env.config.base import check_types, finite, require
from octscan_env.errors import ConfigError

JOINT_NAMES: tuple[str, ...] = ("alpha", "beta", "d", "q_c1", "q_c2")
_N = 5


@dataclass(frozen=True)
class CameraConfig:
    """Pinhole endoscopic camera (OpenCV convention: x right, y down, z forward)."""

    width: int = 720  # [px]
    height: int = 576  # [px]
    fx: float = 424.0  # [px]
    fy: float = 454.3  # [px]
    cx: float = 349.6  # [px]
    cy: float = 285.0  # [px]
    # visibility rectangle (u_min, v_min, u_max, v_max) for the probe tip in the real image
    visibility_rect: tuple[float, float, float, float] = (20.0, 20.0, 700.0, 556.0)  # [px]

    # documented interval of every number (element-wise for tuples), checked by check_types
    RANGES: ClassVar[dict[str, str]] = {
        "width": "[16, 8192] px",
        "height": "[16, 8192] px",
        "fx": "(0, 1e5] px",
        "fy": "(0, 1e5] px",
        "cx": "[0, 8192] px",
        "cy": "[0, 8192] px",
        "visibility_rect": "[0, 8192] px",
    }

    def __post_init__(self) -> None:
        check_types(self)
        require(
            self.width > 0 and self.height > 0,
            f"camera size must be positive, got {self.width}x{self.height}",
        )
        require(
            self.fx > 0 and self.fy > 0,
            f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}",
        )
        require(finite(self.cx, self.cy), "principal point must be finite")
        u0, v0, u1, v1 = self.visibility_rect
        require(
            0 <= u0 < u1 <= self.width and 0 <= v0 < v1 <= self.height,
            f"visibility_rect {self.visibility_rect} must satisfy 0 <= u_min < u_max <= width and "
            f"0 <= v_min < v_max <= height",
        )


@dataclass(frozen=True)
class RobotConfig:
    """STRAS kinematic model: instrument in the left channel, camera translated by tendons."""

    channel_exit: tuple[float, float, float] = (-13.3, 6.2, -34.3)  # [mm] channel exit in F_ck
    channel_tilt: float = 0.0  # [rad] tilt of the channel axis about the camera x axis
    bend_length: float = 18.5  # [mm] constant-curvature bending section s
    probe_length: float = 25.0  # [mm] rigid OCT probe beyond the bending section L_p
    sheath_radius: float = 0.6  # [mm] OCT sheath outer radius
    # configuration q = [alpha, beta, d, q_x, q_y]
    q_min: tuple[float, ...] = (-4.71, -2.1, 0.0, -30.0, -30.0)  # [rad, rad, mm, mm, mm]
    q_max: tuple[float, ...] = (6.28, 2.1, 100.0, 30.0, 30.0)  # [rad, rad, mm, mm, mm]
    dq_max: tuple[float, ...] = (0.157, 0.157, 2.0, 2.0, 2.0)  # [rad, rad, mm, mm, mm] per step
    # tendon-to-camera Jacobian J_c (3x2): camera translation per tendon displacement
    camera_jacobian: tuple[tuple[float, float], ...] = (
        (15.4, 0.0),
        (0.0, 15.4),
        (0.0, 0.0),
    )  # [mm/mm]

    # documented interval of every number (element-wise for tuples), checked by check_types
    RANGES: ClassVar[dict[str, str]] = {
        "channel_exit": "[-200, 200] mm",
        "channel_tilt": "(-1.5707963, 1.5707963) rad",
        "bend_length": "(0, 200] mm",
        "probe_length": "(0, 200] mm",
        "sheath_radius": "(0, 10] mm",
        "q_min": "[-1000, 1000] rad or mm",
        "q_max": "[-1000, 1000] rad or mm",
        "dq_max": "(0, 100] rad or mm per step",
        "camera_jacobian": "[-1000, 1000] mm/mm",
    }

    def __post_init__(self) -> None:
        check_types(self)  # with RANGES: lengths, signs and sizes of every single field
        for name in ("q_min", "q_max", "dq_max"):
            v = getattr(self, name)
            require(
                len(v) == 5 and finite(*v),
                f"RobotConfig.{name} must be 5 finite numbers [alpha, beta, d, q_x, q_y], got {v!r}",
            )
        for i, (lo, hi) in enumerate(zip(self.q_min, self.q_max, strict=True)):
            require(
                lo < hi,
                f"RobotConfig: inverted position limits for joint {i}: q_min={lo} >= q_max={hi}",
            )
        require(
            self.q_min[2] >= 0,
            f"RobotConfig.q_min[2] (insertion d) cannot be negative, got {self.q_min[2]}",
        )
        jc = self.camera_jacobian
        require(
            len(jc) == 3 and all(len(r) == 2 for r in jc),
            f"RobotConfig.camera_jacobian must be 3x2, got {jc!r}",
        )
        det = jc[0][0] * jc[1][1] - jc[0][1] * jc[1][0]
        require(
            abs(det) > 1e-9,
            f"RobotConfig.camera_jacobian's x-y block must be invertible, got {jc!r}",
        )


def _pair(name: str, value: tuple[float, float], low_ok: float = -math.inf) -> None:
    if len(value) != 2 or not all(math.isfinite(float(v)) for v in value):
        raise ConfigError(
            f"BacklashConfig.{name} must be a (low, high) pair of finite numbers, got {value!r}"
        )
    lo, hi = value
    if lo > hi:
        raise ConfigError(f"BacklashConfig.{name} must have low <= high, got {value!r}")
    if lo < low_ok:
        raise ConfigError(f"BacklashConfig.{name} must be >= {low_ok}, got {value!r}")


@dataclass(frozen=True)
class BacklashConfig:
    """Per-episode ranges of backlash widths and robot model errors (uniform draws).

    Calibrated defaults: the paper gives no backlash figures, so the widths (rotation and bending
    2.9-7.4 deg, camera tendons 0.05-0.13 mm, i.e. 0.8-2 mm of camera travel through J_c) are
    chosen so that the QP servo on the gated circle shows image errors of the order of the paper's
    experiment (§VI-D: 4.64 / 10 px mean / max with the error threshold, 5.61 / 17.4 without);
    measured 5.72 px mean, 16.8 px max (table and command in ``octscan_env.backlash_env``).
    """

    # full dead-band width per joint [alpha rad, beta rad, d mm, q_c1 mm, q_c2 mm (tendon)]
    width_low: tuple[float, ...] = (0.05, 0.05, 0.3, 0.05, 0.05)
    width_high: tuple[float, ...] = (0.13, 0.13, 0.8, 0.13, 0.13)
    # "random": initial position uniform inside the band; "center": in the middle of the band
    initial: str = "random"
    # multiplicative errors of the true robot w.r.t. the nominal model [-]
    bend_length_scale: tuple[float, float] = (0.95, 1.05)
    probe_length_scale: tuple[float, float] = (0.97, 1.03)
    jc_gain_scale: tuple[float, float] = (0.97, 1.03)  # each of the two tendon -> camera gains
    jc_rotation: tuple[float, float] = (-0.02, 0.02)  # [rad] rotation of J_c's x-y block
    sensing_latency: int = 0  # [steps] 0 or 1: features observed one step late

    # documented interval of every number (element-wise for tuples), checked by check_types
    RANGES: ClassVar[dict[str, str]] = {
        "width_low": "[0, 10] rad or mm",
        "width_high": "[0, 10] rad or mm",
        "bend_length_scale": "[0.001, 10]",
        "probe_length_scale": "[0.001, 10]",
        "jc_gain_scale": "[0.001, 10]",
        "jc_rotation": "[-3.1415927, 3.1415927] rad",
        "sensing_latency": "[0, 1] steps",
    }

    def __post_init__(self) -> None:
        check_types(self)
        for name in ("width_low", "width_high"):
            v = getattr(self, name)
            if len(v) != _N or not all(math.isfinite(float(c)) and c >= 0 for c in v):
                raise ConfigError(
                    f"BacklashConfig.{name} must be 5 finite widths >= 0 {JOINT_NAMES}, got {v!r}"
                )
        for i, (lo, hi) in enumerate(zip(self.width_low, self.width_high, strict=True)):
            if lo > hi:
                raise ConfigError(
                    f"BacklashConfig.width_low[{i}] ({JOINT_NAMES[i]}) = {lo} > width_high[{i}] = {hi}"
                )
        if self.initial not in ("random", "center"):
            raise ConfigError(f"initial must be 'random' or 'center', got {self.initial!r}")
        _pair("bend_length_scale", self.bend_length_scale, 1e-3)
        _pair("probe_length_scale", self.probe_length_scale, 1e-3)
        _pair("jc_gain_scale", self.jc_gain_scale, 1e-3)
        _pair("jc_rotation", self.jc_rotation)
        if self.sensing_latency not in (0, 1):
            raise ConfigError(f"sensing_latency must be 0 or 1 step, got {self.sensing_latency!r}")

    @classmethod
    def ideal(cls) -> BacklashConfig:
        """No backlash and no model error (the env then behaves like ``OCTScan-v0``)."""
        z = (0.0,) * _N
        return cls(
            width_low=z,
            width_high=z,
            bend_length_scale=(1.0, 1.0),
            probe_length_scale=(1.0, 1.0),
            jc_gain_scale=(1.0, 1.0),
            jc_rotation=(0.0, 0.0),
        )
