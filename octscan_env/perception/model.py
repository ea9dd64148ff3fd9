"""Model-mode perception: the controller's features from the true state plus calibrated noise."""

from __future__ import annotations

import math

import numpy as np

from octscan_env.config import PerceptionConfig
from octscan_env.perception.base import Features, Perception
from octscan_env.sensors.readings import StateReading
from octscan_env.sim.kinematics import Kinematics
from octscan_env.sim.oct import ContactState


def sample_cone(
    axis: np.ndarray, half_angle: float, u1: float, u2: float, sampling: str = "cap"
) -> np.ndarray:
    """Unit vector within ``half_angle`` of ``axis`` from two uniforms in [0, 1).

    ``cap``: uniform over the spherical cap (solid angle); ``angle``: tilt uniform in [0, half_angle].
    The paper does not say which; both are offered.
    """
    if half_angle <= 0.0:
        return axis
    if sampling == "cap":
        cos_t = 1.0 - u1 * (1.0 - math.cos(half_angle))
    else:
        cos_t = math.cos(u1 * half_angle)
    sin_t = math.sqrt(max(0.0, 1.0 - cos_t * cos_t))
    phi = 2.0 * math.pi * u2
    a0, a1, a2 = np.asarray(axis, dtype=float).tolist()  # floats: np.cross costs ~10 us a call
    h0, h1, h2 = (1.0, 0.0, 0.0) if abs(a0) < 0.9 else (0.0, 1.0, 0.0)
    b0, b1, b2 = a1 * h2 - a2 * h1, a2 * h0 - a0 * h2, a0 * h1 - a1 * h0  # e1 = a x helper
    nb = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
    b0, b1, b2 = b0 / nb, b1 / nb, b2 / nb
    c0, c1, c2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0  # e2 = a x e1
    cp, sp = math.cos(phi), math.sin(phi)
    return np.array(
        [
            cos_t * a0 + sin_t * (cp * b0 + sp * c0),
            cos_t * a1 + sin_t * (cp * b1 + sp * c1),
            cos_t * a2 + sin_t * (cp * b2 + sp * c2),
        ]
    )  # (3,)


NOISE_BLOCK = 64  # [steps] per-step noise is pre-drawn in blocks of this many rows


def board_camera_noise(cfg: PerceptionConfig) -> bool:
    """Whether probe_px is seen through a noisy camera estimate: ``camera_estimate="board"``
    (the vision pipeline's ChArUco pose fused with the camera play) with camera q_noise."""
    cam_noise = (cfg.q_noise or (0.0,) * 5)[3:5]
    return cfg.camera_estimate == "board" and any(v > 0 for v in cam_noise)


class ModelPerception:
    """Fast perception for RL and Table I: no rendering, noise drawn from the env's RNG.

    The per-step noise comes from pre-drawn blocks: ``rng.random((B, 5))`` and
    ``rng.standard_normal((B, 9))`` every ``B = NOISE_BLOCK`` observations (and afresh after
    ``reset``), row ``i`` at the ``i``-th observation; the batched env draws exactly the same.
    """

    def __init__(self, cfg: PerceptionConfig, kin: Kinematics) -> None:
        self.cfg = cfg
        self.kin = kin
        self._half_angle = cfg.half_angle
        self._q_noise = np.asarray(cfg.q_noise or (0.0,) * 5, dtype=float)
        self._noisy_q = bool(np.any(self._q_noise > 0))
        self._board = board_camera_noise(cfg)
        self._last_px: np.ndarray | None = None
        self._last_tip_px: np.ndarray | None = None
        self._u_block = np.empty((NOISE_BLOCK, 5))  # (B, 5) dropout, cone (2), contact flip (2)
        self._z_block = np.empty((NOISE_BLOCK, 9))  # (B, 9) pixel noise (4), q noise (5)
        self._rows: tuple[list[list[float]], list[list[float]]] = ([], [])
        self._row = NOISE_BLOCK  # next row; a full index means "draw a new block"

    def reset(self) -> None:
        self._last_px = None
        self._last_tip_px = None
        self._row = NOISE_BLOCK

    def observe(
        self, reading: StateReading, q_cmd: np.ndarray, target_index: int, rng: np.random.Generator
    ) -> Features:
        c = self.cfg
        state, true_normal = reading.state, reading.normal
        if self._row >= NOISE_BLOCK:
            self._u_block = rng.random((NOISE_BLOCK, 5))
            self._z_block = rng.standard_normal((NOISE_BLOCK, 9))
            self._rows = (self._u_block.tolist(), self._z_block.tolist())  # as plain floats
            self._row = 0
        u = self._rows[0][self._row]  # (5,) dropout, cone (2), contact flip (2)
        z = self._rows[1][self._row]  # (9,) pixel noise (4), q noise (5)
        q = (
            state.q_true + self._q_noise * self._z_block[self._row, 4:9]
            if self._noisy_q
            else state.q_true.copy()
        )
        self._row += 1
        detected = not (c.dropout_prob > 0 and u[0] < c.dropout_prob) or self._last_px is None
        if detected:
            tip = state.tip
            if self._board:  # (3,) OCT point in F_c0 through the estimated camera translation
                noise = self._q_noise[3:5] * z[7:9]  # (2,) [mm] error of q[3:5]
                tip = tip + np.array([noise[0], noise[1], 0.0])
            u0, v0 = self.kin.project_point(tip)
            u1, v1 = self.kin.project_point(state.tip_ck)
            s = c.pixel_noise or 0.0
            probe_px = np.array([u0 + s * z[0], v0 + s * z[1]])
            tip_px = np.array([u1 + s * z[2], v1 + s * z[3]])
            self._last_px, self._last_tip_px = probe_px, tip_px
        else:  # missed detection: hold the last estimate
            probe_px, tip_px = self._last_px.copy(), self._last_tip_px.copy()
        normal = sample_cone(true_normal, self._half_angle, u[1], u[2], c.psi_sampling)
        contact = state.contact
        if c.contact_flip_prob > 0 and u[3] < c.contact_flip_prob:
            contact = ContactState((int(contact) + 1 + int(u[4] * 2)) % 3)
        probe_dir = self.kin.direction(q[0], q[1])  # nominal model of the estimate
        gap = state.gap
        if c.gap_noise > 0 and math.isfinite(gap):  # extra draw only when enabled (same stream)
            gap += c.gap_noise * float(rng.standard_normal())
        return Features(q, probe_px, tip_px, probe_dir, normal, contact, detected, gap)


class CommandedCameraPerception:
    """Model perception whose camera translation is the model-based estimate from the encoders.

    A real STRAS system does not see its camera move: the translation ``t_ck`` of the virtual
    camera F_c0 is computed from the commanded tendon positions through the nominal ``J_c`` (which
    is exactly ``q_cmd[3:5]``). The probe is measured in the real image (true ``tip_ck`` plus
    pixel noise), the instrument joints from the markers (true plus ``q_noise``). So the camera
    part of ``q`` is the commanded one, and the virtual-camera probe position ``probe_px`` carries
    the tendon backlash and ``J_c`` errors of the camera: the servo cannot see them.
    """

    def __init__(self, inner: ModelPerception) -> None:
        self.inner = inner

    def reset(self) -> None:
        self.inner.reset()

    def observe(
        self, reading: StateReading, q_cmd: np.ndarray, target_index: int, rng: np.random.Generator
    ) -> Features:
        state = reading.state
        cam_est = np.array([q_cmd[3], q_cmd[4], 0.0])  # (3,) [mm] encoder estimate of t_ck
        q_est = np.concatenate([state.q_true[:3], q_cmd[3:5]])  # (5,)
        seen = state.with_changes(tip=state.tip_ck + cam_est, q_true=q_est)
        return self.inner.observe(StateReading(seen, reading.normal), q_cmd, target_index, rng)


class DelayedPerception:
    """Wraps a perception so that each observation returns the features of the previous step.

    The inner perception is still called every step (same RNG use as without latency); right
    after ``reset`` the current features are returned (nothing older exists).
    """

    def __init__(self, inner: Perception) -> None:
        self.inner = inner
        self._prev: Features | None = None

    def reset(self) -> None:
        self.inner.reset()
        self._prev = None

    def observe(
        self, reading: object, q_cmd: np.ndarray, target_index: int, rng: np.random.Generator
    ) -> Features:
        cur = self.inner.observe(reading, q_cmd, target_index, rng)
        out = cur if self._prev is None else self._prev
        self._prev = cur
        return out
