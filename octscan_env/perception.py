"""Model-mode perception: the controller's features from the true state plus calibrated noise."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from octscan_env.config import PerceptionConfig
from octscan_env.kinematics import Kinematics
from octscan_env.oct import ContactState
from octscan_env.simulator import SimState


@dataclass
class Features:
    """What a controller perceives (all estimates)."""

    q: np.ndarray  # (5,) estimated configuration
    probe_px: np.ndarray  # (2,) [px] OCT point in the virtual camera F_c0
    tip_px: np.ndarray  # (2,) [px] OCT point in the real image F_ck (visibility constraint)
    probe_dir: np.ndarray  # (3,) estimated probe direction n
    normal: np.ndarray  # (3,) estimated surface normal m
    contact: ContactState
    detected: bool  # False when the probe detection was missed this step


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
    a = axis
    helper = (1.0, 0.0, 0.0) if abs(a[0]) < 0.9 else (0.0, 1.0, 0.0)
    e1 = np.cross(a, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    return cos_t * a + sin_t * (math.cos(phi) * e1 + math.sin(phi) * e2)


NOISE_BLOCK = 64  # [steps] per-step noise is pre-drawn in blocks of this many rows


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
        self._q_noise = np.asarray(cfg.q_noise, dtype=float)
        self._noisy_q = bool(np.any(self._q_noise > 0))
        self._last_px: np.ndarray | None = None
        self._last_tip_px: np.ndarray | None = None
        self._u_block = np.empty((NOISE_BLOCK, 5))  # (B, 5) dropout, cone (2), contact flip (2)
        self._z_block = np.empty((NOISE_BLOCK, 9))  # (B, 9) pixel noise (4), q noise (5)
        self._row = NOISE_BLOCK  # next row; a full index means "draw a new block"

    def reset(self) -> None:
        self._last_px = None
        self._last_tip_px = None
        self._row = NOISE_BLOCK

    def observe(
        self, state: SimState, true_normal: np.ndarray, rng: np.random.Generator
    ) -> Features:
        c = self.cfg
        if self._row >= NOISE_BLOCK:
            self._u_block = rng.random((NOISE_BLOCK, 5))
            self._z_block = rng.standard_normal((NOISE_BLOCK, 9))
            self._row = 0
        u = self._u_block[self._row]  # (5,) dropout, cone (2), contact flip (2)
        z = self._z_block[self._row]  # (9,) pixel noise (4), q noise (5)
        self._row += 1
        q = state.q_true + self._q_noise * z[4:9] if self._noisy_q else state.q_true.copy()
        detected = not (c.dropout_prob > 0 and u[0] < c.dropout_prob) or self._last_px is None
        if detected:
            u0, v0 = self.kin.project_point(state.tip)
            u1, v1 = self.kin.project_point(state.tip_ck)
            s = c.pixel_noise
            probe_px = np.array([u0 + s * z[0], v0 + s * z[1]])
            tip_px = np.array([u1 + s * z[2], v1 + s * z[3]])
            self._last_px, self._last_tip_px = probe_px, tip_px
        else:  # missed detection: hold the last estimate
            probe_px, tip_px = self._last_px.copy(), self._last_tip_px.copy()
        normal = sample_cone(true_normal, self._half_angle, u[1], u[2], c.psi_sampling)
        contact = state.contact
        if c.contact_flip_prob > 0 and u[3] < c.contact_flip_prob:
            contact = ContactState((int(contact) + 1 + int(u[4] * 2)) % 3)
        probe_dir = self.kin.instrument_pose(q[:3]).direction  # nominal model of the estimate
        return Features(q, probe_px, tip_px, probe_dir, normal, contact, detected)
