"""STRAS kinematics over a batch: the formulas of :mod:`octscan_env.kinematics` on (N, .) arrays.

Every function takes joints ``q_ins`` of shape (N, 3) (and per-env lengths of shape (N,) or
scalars) and returns arrays with a leading batch dimension; the results equal the scalar
:class:`~octscan_env.kinematics.Kinematics` to rounding (tested).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from octscan_env.config import CameraConfig, RobotConfig
from octscan_env.sim.kinematics import SERIES_BETA

FloatOrArray = float | np.ndarray


def _column(a: np.ndarray, j: int) -> np.ndarray:
    """Column j (N,) of a (N, k) array, contiguous (numpy's trig is ~2x faster on those)."""
    return np.ascontiguousarray(a[:, j])


def bend_functions(
    beta: np.ndarray,
    sb: np.ndarray | None = None,
    cb: np.ndarray | None = None,
    derivatives: bool = True,
) -> tuple[np.ndarray, ...]:
    """f, g, f', g' of :func:`octscan_env.kinematics.bend_functions` for beta (N,) (only f, g
    without ``derivatives``); ``sb``, ``cb`` are sin and cos of beta when already known."""
    sb = np.sin(beta) if sb is None else sb
    cb = np.cos(beta) if cb is None else cb
    small = np.abs(beta) < SERIES_BETA
    any_small = bool(small.any())
    b = np.where(small, 1.0, beta) if any_small else beta  # (N,) safe divisor
    one_m_cb = 1.0 - cb
    f = one_m_cb / b
    g = sb / b
    if derivatives:
        bb = b * b
        fp = (b * sb - one_m_cb) / bb
        gp = (b * cb - sb) / bb
    if any_small:
        s = np.flatnonzero(small)
        bs = beta[s]
        b2 = bs * bs
        f[s] = bs * (0.5 - b2 / 24.0 + b2 * b2 / 720.0)
        g[s] = 1.0 - b2 / 6.0 + b2 * b2 / 120.0
        if derivatives:
            fp[s] = 0.5 - b2 / 8.0 + b2 * b2 / 144.0
            gp[s] = bs * (-1.0 / 3.0 + b2 / 30.0)
    return (f, g, fp, gp) if derivatives else (f, g)


@dataclass(frozen=True)
class BatchPose:
    """Instrument poses in F_ck; Jacobians only when asked for."""

    tip: np.ndarray  # (N, 3) [mm] OCT point t
    bend_end: np.ndarray  # (N, 3) [mm] end of the bending section p_b
    direction: np.ndarray  # (N, 3) unit probe direction n
    J_ins: np.ndarray | None = None  # (N, 3, 3) dt/d[alpha, beta, d]
    J_bend: np.ndarray | None = None  # (N, 3, 3) dp_b/d[alpha, beta, d]
    J_d: np.ndarray | None = None  # (N, 3, 2) dn/d[alpha, beta]
    cos_alpha: np.ndarray | None = None  # (N,) cos and sin of alpha, for the centre line
    sin_alpha: np.ndarray | None = None


class BatchKinematics:
    """Batched forward kinematics, Jacobians and projections for one robot + camera model."""

    def __init__(self, robot: RobotConfig, camera: CameraConfig) -> None:
        self.robot = robot
        self.camera = camera
        c, s = math.cos(robot.channel_tilt), math.sin(robot.channel_tilt)
        self.ch2cam_R = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])  # (3, 3)
        self.ch2cam_t = np.asarray(robot.channel_exit, dtype=float)  # (3,) [mm]
        self._identity_R = robot.channel_tilt == 0.0
        self.J_c = np.asarray(robot.camera_jacobian, dtype=float)  # (3, 2)
        self.J_c_inv = np.linalg.inv(self.J_c[:2, :])  # (2, 2)

    # ----------------------------------------------------------------- instrument
    def direction(self, q_ins: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Unit probe direction n (N, 3) only (no lengths involved), into ``out`` if given
        (and the channel untilted)."""
        alpha, beta = _column(q_ins, 0), _column(q_ins, 1)
        sb = np.sin(beta)
        n = np.empty((len(alpha), 3)) if out is None or not self._identity_R else out
        np.multiply(np.cos(alpha), sb, out=n[:, 0])
        np.multiply(np.sin(alpha), sb, out=n[:, 1])
        np.cos(beta, out=n[:, 2])
        return n if self._identity_R else n @ self.ch2cam_R.T

    def instrument_pose(
        self,
        q_ins: np.ndarray,
        bend_length: FloatOrArray | None = None,
        probe_length: FloatOrArray | None = None,
        jacobians: bool = True,
    ) -> BatchPose:
        """Poses for ``q_ins`` (N, 3); lengths default to the robot's (scalars or (N,) arrays)."""
        s_len = self.robot.bend_length if bend_length is None else bend_length
        lp = self.robot.probe_length if probe_length is None else probe_length
        alpha, beta, d = _column(q_ins, 0), _column(q_ins, 1), q_ins[:, 2]
        ca, sa = np.cos(alpha), np.sin(alpha)
        cb, sb = np.cos(beta), np.sin(beta)
        if not jacobians:
            f, g = bend_functions(beta, sb, cb, derivatives=False)
        else:
            f, g, fp, gp = bend_functions(beta, sb, cb)
        rad = s_len * f  # (N,) lateral offset of the bending end
        if not jacobians and self._identity_R:  # per coordinate: (N,) loops, not rows of 3
            return self._pose_columns(ca, sa, cb, sb, d, s_len * g, rad, lp)
        pb = np.stack([ca * rad, sa * rad, d + s_len * g], axis=1)  # (N, 3)
        n = np.stack([ca * sb, sa * sb, cb], axis=1)  # (N, 3)
        lp_col = lp[:, None] if isinstance(lp, np.ndarray) else lp
        t = pb + lp_col * n  # (N, 3)
        R, o = self.ch2cam_R, self.ch2cam_t
        if not jacobians:
            return BatchPose(t @ R.T + o, pb @ R.T + o, n @ R.T, cos_alpha=ca, sin_alpha=sa)
        lat_t = rad + lp * sb
        dlat_b = s_len * fp
        dlat_t = dlat_b + lp * cb
        N = len(alpha)
        J_ins = np.zeros((N, 3, 3))
        J_ins[:, 0, 0], J_ins[:, 0, 1] = -sa * lat_t, ca * dlat_t
        J_ins[:, 1, 0], J_ins[:, 1, 1] = ca * lat_t, sa * dlat_t
        J_ins[:, 2, 1], J_ins[:, 2, 2] = s_len * gp - lp * sb, 1.0
        J_bend = np.zeros((N, 3, 3))
        J_bend[:, 0, 0], J_bend[:, 0, 1] = -sa * rad, ca * dlat_b
        J_bend[:, 1, 0], J_bend[:, 1, 1] = ca * rad, sa * dlat_b
        J_bend[:, 2, 1], J_bend[:, 2, 2] = s_len * gp, 1.0
        J_d = np.zeros((N, 3, 2))
        J_d[:, 0, 0], J_d[:, 0, 1] = -sa * sb, ca * cb
        J_d[:, 1, 0], J_d[:, 1, 1] = ca * sb, sa * cb
        J_d[:, 2, 1] = -sb
        if self._identity_R:
            return BatchPose(t + o, pb + o, n, J_ins, J_bend, J_d)
        return BatchPose(t @ R.T + o, pb @ R.T + o, n @ R.T, R @ J_ins, R @ J_bend, R @ J_d)

    def _pose_columns(
        self,
        ca: np.ndarray,
        sa: np.ndarray,
        cb: np.ndarray,
        sb: np.ndarray,
        d: np.ndarray,
        ax: np.ndarray,
        rad: np.ndarray,
        lp: FloatOrArray,
    ) -> BatchPose:
        """The pose of an untilted channel, written column by column into (N, 3) arrays (no
        temporaries of rows of 3): bend end (ca rad, sa rad, d + s g) + o, tip = it + L_p n."""
        N, o = len(ca), self.ch2cam_t
        bend_end, tip, n = np.empty((N, 3)), np.empty((N, 3)), np.empty((N, 3))
        np.multiply(ca, sb, out=n[:, 0])
        np.multiply(sa, sb, out=n[:, 1])
        n[:, 2] = cb
        pb = (ca * rad, sa * rad, d + ax)  # F_ch
        for i in range(3):
            lpn = np.multiply(lp, n[:, i])
            np.add(pb[i], lpn, out=lpn)
            np.add(lpn, o[i], out=tip[:, i])
            np.add(pb[i], o[i], out=bend_end[:, i])
        return BatchPose(tip, bend_end, n, cos_alpha=ca, sin_alpha=sa)

    def centre_line(
        self,
        q_ins: np.ndarray,
        pose: BatchPose,
        bend_length: FloatOrArray | None = None,
        n_bend: int = 4,
        n_probe: int = 3,
    ) -> np.ndarray:
        """Collision samples (3, n_bend + n_probe + 2, N) [mm] of the centre lines in F_ck
        (coordinate, sample, env), as
        :meth:`octscan_env.sim.kinematics.Kinematics.centre_line` (channel exit, start of the
        bending section, ``n_bend`` arc points ending at ``bend_end``, ``n_probe`` probe points
        ending at ``tip``)."""
        alpha, beta, d = q_ins[:, 0], q_ins[:, 1], q_ins[:, 2]
        N = len(alpha)
        lat, ax = self.arc_profile(beta, bend_length, n_bend)  # (n_bend - 1, N) each
        xyz = np.empty((3, n_bend + n_probe + 2, N))  # coordinate, sample, env
        xyz[:, 0] = 0.0  # channel exit
        xyz[:2, 1] = 0.0  # start of the bending section
        xyz[2, 1] = d
        ca = np.cos(alpha) if pose.cos_alpha is None else pose.cos_alpha
        sa = np.sin(alpha) if pose.sin_alpha is None else pose.sin_alpha
        np.multiply(ca, lat, out=xyz[0, 2 : n_bend + 1])
        np.multiply(sa, lat, out=xyz[1, 2 : n_bend + 1])
        xyz[2, 2 : n_bend + 1] = d + ax
        arc = xyz[:, : n_bend + 1]  # (3, n_bend + 1, N) F_ch -> F_ck
        R, o = self.ch2cam_R, self.ch2cam_t
        if self._identity_R:
            for i in range(3):
                arc[i] += o[i]
        else:
            x, y, z = arc[0].copy(), arc[1].copy(), arc[2].copy()
            for i in range(3):
                arc[i] = R[i, 0] * x + R[i, 1] * y + R[i, 2] * z + o[i]
        t = (np.arange(1, n_probe + 1) / n_probe)[:, None]  # (n_probe, 1)
        pb, tip = pose.bend_end.T, pose.tip.T  # (3, N)
        xyz[:, n_bend + 1] = pb  # exactly the pose's point
        xyz[:, n_bend + 2 :] = pb[:, None] + t * (tip - pb)[:, None]
        return xyz  # (3, M, N)

    def arc_profile(
        self, beta: np.ndarray, bend_length: FloatOrArray | None = None, n_bend: int = 4
    ) -> tuple[np.ndarray, np.ndarray]:
        """Lateral and axial offsets (n_bend - 1, N) [mm] in F_ch of the arc samples before the
        bending end (the centre line's formulas; sample-major, contiguous rows of N)."""
        s_len = self.robot.bend_length if bend_length is None else bend_length
        frac = (np.arange(1, n_bend) / n_bend)[:, None]  # (n_bend - 1, 1)
        small = np.abs(beta) < 1e-9  # (N,) the single model's straight branch
        any_small = bool(small.any())
        b = np.where(small, 1.0, beta) if any_small else beta  # (N,) safe divisor
        radius = s_len / b  # (N,)
        # cos, sin of k * b / n_bend by the angle-sum recurrence: one trig pair, not n_bend - 1
        # (equal to the direct cos(frac * b) to a few ulp)
        c1, s1 = np.cos(frac[0] * b), np.sin(frac[0] * b)  # (N,)
        cos_k, sin_k = np.empty((n_bend - 1, len(b))), np.empty((n_bend - 1, len(b)))
        cos_k[0], sin_k[0] = c1, s1
        for k in range(1, n_bend - 1):
            cos_k[k] = cos_k[k - 1] * c1 - sin_k[k - 1] * s1
            sin_k[k] = sin_k[k - 1] * c1 + cos_k[k - 1] * s1
        lat = radius * (1.0 - cos_k)  # (n_bend - 1, N)
        ax = radius * sin_k
        if any_small:
            k = np.flatnonzero(small)
            sk = s_len[k] if isinstance(s_len, np.ndarray) else s_len
            lat[:, k] = 0.5 * beta[k] * sk * frac * frac
            ax[:, k] = sk * frac
        return lat, ax

    # ----------------------------------------------------------------- camera
    def q_to_x(self, q: np.ndarray) -> np.ndarray:
        """Configurations (N, 5) -> joints (N, 5) [alpha, beta, d, q_c1, q_c2]."""
        x = q.copy()
        (a, b), (c, d) = self.J_c_inv.tolist()
        q3, q4 = q[:, 3], q[:, 4]
        x[:, 3] = a * q3 + b * q4  # J_c_inv @ [q_x, q_y] per row, no (N, 2) @ (2, 2) matmul
        x[:, 4] = c * q3 + d * q4
        return x

    def x_to_q(self, x: np.ndarray) -> np.ndarray:
        q = x.copy()
        q[:, 3:5] = x[:, 3:5] @ self.J_c[:2].T
        return q

    def tip_c0(self, q: np.ndarray) -> np.ndarray:
        """OCT points (N, 3) in the virtual camera frame F_c0."""
        tip = self.instrument_pose(q[:, :3], jacobians=False).tip.copy()
        tip[:, :2] += q[:, 3:5]
        return tip

    # ----------------------------------------------------------------- projection
    def project(
        self,
        p: np.ndarray,
        du: np.ndarray | None = None,
        dv: np.ndarray | None = None,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """Pixels (N, 2) of points (N, 3) in the frame they are expressed in, plus offsets
        ``du``, ``dv`` (N,) [px] when given (added last, as to the projected pixel); into
        ``out`` if given."""
        cam = self.camera
        z = p[:, 2]
        px = np.empty((len(p), 2)) if out is None else out  # (N, 2) column by column
        for i, (f, c, d) in enumerate(((cam.fx, cam.cx, du), (cam.fy, cam.cy, dv))):
            col = px[:, i]
            np.multiply(f, p[:, i], out=col)  # f x / z + c (+ d), in that order
            col /= z
            col += c
            if du is not None and dv is not None:
                col += d
        return px

    def interaction_matrix(self, p: np.ndarray) -> np.ndarray:
        """L = d(pixel)/d(point) (N, 2, 3) [px/mm] at points p (N, 3)."""
        fx, fy = self.camera.fx, self.camera.fy
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        iz = 1.0 / z
        L = np.zeros((len(z), 2, 3))
        L[:, 0, 0] = fx * iz
        L[:, 0, 2] = -fx * x * iz * iz
        L[:, 1, 1] = fy * iz
        L[:, 1, 2] = -fy * y * iz * iz
        return L


__all__ = ["BatchKinematics", "BatchPose", "bend_functions"]
