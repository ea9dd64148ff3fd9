"""Tendon backlash and per-episode model errors for the STRAS robot (no gymnasium here).

The backlash (play) operator acts per joint between the commanded joint positions
``x_cmd = [alpha, beta, d, q_c1, q_c2]`` and the true ones: each joint sits in a dead band of
width ``w``; the output only moves when the input pushes it at one edge of the band, so after a
reversal of the commanded direction the joint stays still until the command has crossed the whole
band. Zero width is the identity.

:func:`sample_episode_model` draws, from one :class:`BacklashConfig` and the env's RNG, the true
widths, the initial position inside each band and a perturbed true :class:`RobotConfig` (bending
length, probe length, ``J_c`` gains and rotation). The draws are returned as a plain dict for
``info``; they must never enter an observation.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from octscan_env.config import RobotConfig
from octscan_env.errors import ConfigError

JOINT_NAMES: tuple[str, ...] = ("alpha", "beta", "d", "q_c1", "q_c2")
_N = 5


def play_operator(x: np.ndarray, y: np.ndarray, width: np.ndarray) -> np.ndarray:
    """One step of the backlash (play) operator, elementwise.

    ``x`` is the input (commanded) position, ``y`` the previous output (true) position and
    ``width`` the full dead-band width (>= 0). The output is dragged only when ``|x - y|`` exceeds
    half the width; it then sits on the band edge, ``y = x -+ w/2``.
    """
    h = 0.5 * np.asarray(width, dtype=float)  # (5,) half widths
    x = np.asarray(x, dtype=float)
    # np.clip(y, x - h, x + h) is exactly the play operator: y unchanged inside the band
    return np.minimum(np.maximum(np.asarray(y, dtype=float), x - h), x + h)


def _pair(name: str, value: tuple[float, float], low_ok: float = -math.inf) -> None:
    if len(value) != 2 or not all(math.isfinite(float(v)) for v in value):
        raise ConfigError(f"{name} must be a (low, high) pair of finite numbers, got {value!r}")
    lo, hi = value
    if lo > hi:
        raise ConfigError(f"{name} must have low <= high, got {value!r}")
    if lo < low_ok:
        raise ConfigError(f"{name} must be >= {low_ok}, got {value!r}")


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

    def __post_init__(self) -> None:
        for name in ("width_low", "width_high"):
            v = getattr(self, name)
            if len(v) != _N or not all(math.isfinite(float(c)) and c >= 0 for c in v):
                raise ConfigError(f"{name} must be 5 finite widths >= 0 {JOINT_NAMES}, got {v!r}")
        for i, (lo, hi) in enumerate(zip(self.width_low, self.width_high, strict=True)):
            if lo > hi:
                raise ConfigError(
                    f"width_low[{i}] ({JOINT_NAMES[i]}) = {lo} > width_high[{i}] = {hi}"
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


class BacklashActuation:
    """Actuation protocol with a play operator on every joint (see :func:`play_operator`)."""

    def __init__(self, widths: np.ndarray | tuple[float, ...], initial: str = "random") -> None:
        w = np.asarray(widths, dtype=float)
        if w.shape != (_N,) or not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError(
                f"widths must be 5 finite values >= 0 {JOINT_NAMES}, got {np.asarray(widths).tolist()}"
            )
        if initial not in ("random", "center"):
            raise ValueError(f"initial must be 'random' or 'center', got {initial!r}")
        self.widths = w  # (5,) full band widths
        self.initial = initial
        self.offset0 = np.zeros(_N)  # (5,) initial x_true - x_cmd
        self._y = np.zeros(_N)  # (5,) true joints
        self._x = np.zeros(_N)  # (5,) last command

    def reset(self, x0: np.ndarray, rng: np.random.Generator) -> None:
        # always draw, so the RNG stream does not depend on the initial mode
        u = rng.uniform(-1.0, 1.0, _N)
        self.offset0 = 0.5 * self.widths * u if self.initial == "random" else np.zeros(_N)
        self._x = np.array(x0, dtype=float)
        self._y = self._x + self.offset0

    def apply(self, x_cmd: np.ndarray) -> np.ndarray:
        x = np.asarray(x_cmd, dtype=float)
        if x.shape != (_N,):
            raise ValueError(f"x_cmd must have shape (5,) {JOINT_NAMES}, got {x.shape}")
        self._x = x.copy()
        self._y = play_operator(x, self._y, self.widths)
        return self._y.copy()

    @property
    def gap(self) -> np.ndarray:
        """(5,) x_cmd - x_true of the last call (within +- w/2)."""
        return self._x - self._y

    def info(self) -> dict[str, Any]:
        return {
            "widths": self.widths.tolist(),
            "offset0": self.offset0.tolist(),
            "gap": self.gap.tolist(),
        }


def perturb_robot(
    nominal: RobotConfig,
    bend_scale: float,
    probe_scale: float,
    jc_gains: tuple[float, float],
    jc_rotation: float,
) -> RobotConfig:
    """True robot: nominal lengths scaled, J_c's x-y block = R(rotation) J_c,nom diag(gains)."""
    jc = np.asarray(nominal.camera_jacobian, dtype=float)  # (3, 2)
    c, s = math.cos(jc_rotation), math.sin(jc_rotation)
    rot = np.array([[c, -s], [s, c]])  # (2, 2)
    xy = rot @ jc[:2] @ np.diag(jc_gains)  # (2, 2)
    jc_true = np.vstack([xy, jc[2:] @ np.diag(jc_gains)])  # (3, 2)
    return dataclasses.replace(
        nominal,
        bend_length=nominal.bend_length * bend_scale,
        probe_length=nominal.probe_length * probe_scale,
        camera_jacobian=tuple(tuple(float(v) for v in row) for row in jc_true),
    )


def sample_episode_model(
    cfg: BacklashConfig, nominal: RobotConfig, rng: np.random.Generator
) -> tuple[RobotConfig, BacklashActuation, dict[str, Any]]:
    """Draw one episode's true robot, its backlash actuation and the draws (for ``info``)."""
    u = rng.random(_N + 6)  # one call: widths (5), bend, probe, gains (2), rotation, spare
    lo, hi = np.asarray(cfg.width_low), np.asarray(cfg.width_high)
    widths = lo + (hi - lo) * u[:_N]  # (5,)

    def lerp(r: tuple[float, float], t: float) -> float:
        return float(r[0] + (r[1] - r[0]) * t)

    bend = lerp(cfg.bend_length_scale, u[5])
    probe = lerp(cfg.probe_length_scale, u[6])
    gains = (lerp(cfg.jc_gain_scale, u[7]), lerp(cfg.jc_gain_scale, u[8]))
    rot = lerp(cfg.jc_rotation, u[9])
    robot = perturb_robot(nominal, bend, probe, gains, rot)
    draws: dict[str, Any] = {
        "widths": widths.tolist(),
        "bend_length_mm": robot.bend_length,
        "probe_length_mm": robot.probe_length,
        "bend_length_scale": bend,
        "probe_length_scale": probe,
        "jc_gains": list(gains),
        "jc_rotation_rad": rot,
        "camera_jacobian": [list(r) for r in robot.camera_jacobian],
    }
    return robot, BacklashActuation(widths, cfg.initial), draws


class CommandedCameraPerception:
    """Model perception whose camera translation is the model-based estimate from the encoders.

    A real STRAS system does not see its camera move: the translation ``t_ck`` of the virtual
    camera F_c0 is computed from the commanded tendon positions through the nominal ``J_c`` (which
    is exactly ``q_cmd[3:5]``). The probe is measured in the real image (true ``tip_ck`` plus
    pixel noise), the instrument joints from the markers (true plus ``q_noise``). So the camera
    part of ``q`` is the commanded one, and the virtual-camera probe position ``probe_px`` carries
    the tendon backlash and ``J_c`` errors of the camera: the servo cannot see them.
    """

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.kin = inner.kin
        self.cfg = inner.cfg

    def reset(self) -> None:
        self.inner.reset()

    def observe(self, state: Any, true_normal: np.ndarray, rng: np.random.Generator) -> Any:
        cam_est = np.array(
            [state.q_cmd[3], state.q_cmd[4], 0.0]
        )  # (3,) [mm] encoder estimate of t_ck
        q_est = np.concatenate([state.q_true[:3], state.q_cmd[3:5]])  # (5,)
        seen = dataclasses.replace(state, tip=state.tip_ck + cam_est, q_true=q_est)
        return self.inner.observe(seen, true_normal, rng)


class DelayedPerception:
    """Wraps a perception so that each observation returns the features of the previous step.

    The inner perception is still called every step (same RNG use as without latency); right
    after ``reset`` the current features are returned (nothing older exists).
    """

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.kin = inner.kin
        self.cfg = inner.cfg
        self._prev: Any = None

    def reset(self) -> None:
        self.inner.reset()
        self._prev = None

    def observe(self, state: Any, true_normal: np.ndarray, rng: np.random.Generator) -> Any:
        cur = self.inner.observe(state, true_normal, rng)
        out = cur if self._prev is None else self._prev
        self._prev = cur
        return out


__all__ = [
    "JOINT_NAMES",
    "BacklashActuation",
    "BacklashConfig",
    "CommandedCameraPerception",
    "DelayedPerception",
    "perturb_robot",
    "play_operator",
    "sample_episode_model",
]
