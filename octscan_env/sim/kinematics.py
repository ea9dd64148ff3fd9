"""STRAS kinematics: constant-curvature instrument, translating camera, pinhole projection.

Configuration ``q = [alpha, beta, d, q_x, q_y]`` (rad, rad, mm, mm, mm). All Jacobians are
analytic; near ``beta = 0`` the curvature functions use their series so nothing divides by zero.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from octscan_env.config import CameraConfig, RobotConfig

SERIES_BETA = 1e-3  # [rad] below this the series expansions are exact to double precision

Vec3 = tuple[float, float, float]  # a 3-vector as plain floats (the per-step scalar fast paths)
Rows = list[list[float]]  # a small matrix as rows of plain floats


def bend_functions(beta: float) -> tuple[float, float, float, float]:
    """f = (1 - cos b)/b, g = sin b / b and their derivatives f', g' (smooth through b = 0)."""
    if abs(beta) < SERIES_BETA:
        b2 = beta * beta
        f = beta * (0.5 - b2 / 24.0 + b2 * b2 / 720.0)
        fp = 0.5 - b2 / 8.0 + b2 * b2 / 144.0
        g = 1.0 - b2 / 6.0 + b2 * b2 / 120.0
        gp = beta * (-1.0 / 3.0 + b2 / 30.0)
        return f, g, fp, gp
    sb, cb = math.sin(beta), math.cos(beta)
    f = (1.0 - cb) / beta
    g = sb / beta
    fp = (beta * sb - (1.0 - cb)) / (beta * beta)
    gp = (beta * cb - sb) / (beta * beta)
    return f, g, fp, gp


class Pose:
    """Instrument pose in the current camera frame F_ck (all float64, read-only by convention).

    Built from the plain floats of the pose arithmetic; each array is made on first access (most
    callers read two or three of the six: a NumPy array per field cost more than the pose)."""

    __slots__ = ("_arr", "_raw")

    def __init__(
        self,
        tip: Sequence[float] | np.ndarray,  # (3,) [mm] OCT point t at the probe tip
        bend_end: Sequence[float] | np.ndarray,  # (3,) [mm] end of the bending section p_b
        direction: Sequence[float] | np.ndarray,  # (3,) unit probe direction n
        J_ins: Rows | np.ndarray,  # (3, 3) dt/d[alpha, beta, d]
        J_bend: Rows | np.ndarray,  # (3, 3) dp_b/d[alpha, beta, d]
        J_d: Rows | np.ndarray,  # (3, 2) dn/d[alpha, beta]
    ) -> None:
        self._raw = (tip, bend_end, direction, J_ins, J_bend, J_d)
        self._arr: list[np.ndarray | None] = [None] * 6

    def _get(self, i: int) -> np.ndarray:
        a = self._arr[i]
        if a is None:
            a = self._arr[i] = np.array(self._raw[i], dtype=float)
        return a

    tip = property(lambda self: self._get(0), doc="(3,) [mm] OCT point t at the probe tip")
    bend_end = property(lambda self: self._get(1), doc="(3,) [mm] end of the bending section")
    direction = property(lambda self: self._get(2), doc="(3,) unit probe direction n")
    J_ins = property(lambda self: self._get(3), doc="(3, 3) dt/d[alpha, beta, d]")
    J_bend = property(lambda self: self._get(4), doc="(3, 3) dp_b/d[alpha, beta, d]")
    J_d = property(lambda self: self._get(5), doc="(3, 2) dn/d[alpha, beta]")

    def lists(self) -> tuple[list[float], list[float], list[float], Rows, Rows, Rows]:
        """The six fields as (nested) lists of floats, in order (the scalar fast paths; shared:
        do not modify)."""
        raw = self._raw
        if type(raw[3]) is list:  # built from floats (instrument_pose without a channel tilt)
            return raw  # type: ignore[return-value]
        t, pb, n, ji, jb, jd = (r.tolist() if isinstance(r, np.ndarray) else r for r in raw)
        return t, pb, n, ji, jb, jd

    def __repr__(self) -> str:
        return f"Pose(tip={self.tip!r}, bend_end={self.bend_end!r}, direction={self.direction!r})"


class Kinematics:
    """Forward kinematics, Jacobians and projections for one robot + camera configuration."""

    def __init__(self, robot: RobotConfig, camera: CameraConfig) -> None:
        self.robot = robot
        self.camera = camera
        c, s = math.cos(robot.channel_tilt), math.sin(robot.channel_tilt)
        self.ch2cam_R = np.array(
            [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
        )  # (3, 3) rotation about x
        self.ch2cam_t = np.asarray(robot.channel_exit, dtype=float)  # (3,) [mm]
        self._identity_R = robot.channel_tilt == 0.0
        self.K = np.array(
            [[camera.fx, 0.0, camera.cx], [0.0, camera.fy, camera.cy], [0.0, 0.0, 1.0]]
        )
        jc = np.asarray(robot.camera_jacobian, dtype=float)  # (3, 2)
        self.J_c = jc
        self.J_c_inv = np.linalg.inv(jc[:2, :])  # (2, 2) camera x-y -> tendons
        # plain-float copies for the scalar fast paths (pose_points, centre_line_points, ...)
        self._R = tuple(tuple(row) for row in self.ch2cam_R.tolist())
        self._o: Vec3 = tuple(self.ch2cam_t.tolist())  # type: ignore[assignment]
        self._jc = tuple(tuple(row) for row in jc.tolist())
        self._jc_inv = tuple(tuple(row) for row in self.J_c_inv.tolist())

    # ----------------------------------------------------------------- instrument
    def _pose_floats(
        self, alpha: float, beta: float, d: float
    ) -> tuple[list[float], list[float], list[float], Rows, Rows, Rows]:
        """t, p_b, n, J_ins, J_bend and J_d in F_ch as plain floats (before the channel-to-camera
        map): the arithmetic of the pose and its Jacobians, once."""
        s_len, lp = self.robot.bend_length, self.robot.probe_length
        ca, sa = math.cos(alpha), math.sin(alpha)
        cb, sb = math.cos(beta), math.sin(beta)
        f, g, fp, gp = bend_functions(beta)
        rad = s_len * f  # lateral offset of the bending end
        pb = [ca * rad, sa * rad, d + s_len * g]
        n = [ca * sb, sa * sb, cb]
        t = [pb[0] + lp * n[0], pb[1] + lp * n[1], pb[2] + lp * n[2]]
        lat_t = rad + lp * sb
        dlat_b = s_len * fp
        dlat_t = dlat_b + lp * cb
        J_ins = [
            [-sa * lat_t, ca * dlat_t, 0.0],
            [ca * lat_t, sa * dlat_t, 0.0],
            [0.0, s_len * gp - lp * sb, 1.0],
        ]
        J_bend = [
            [-sa * rad, ca * dlat_b, 0.0],
            [ca * rad, sa * dlat_b, 0.0],
            [0.0, s_len * gp, 1.0],
        ]
        J_d = [[-sa * sb, ca * cb], [ca * sb, sa * cb], [0.0, -sb]]
        return t, pb, n, J_ins, J_bend, J_d

    def pose_floats(
        self, alpha: float, beta: float, d: float
    ) -> tuple[list[float], list[float], list[float], Rows, Rows, Rows]:
        """``t, p_b, n, J_ins, J_bend, J_d`` in F_ch as plain floats (the servo's QP assembly)."""
        return self._pose_floats(alpha, beta, d)

    def instrument_pose(self, q_ins: np.ndarray | tuple[float, float, float]) -> Pose:
        """Pose of the instrument for ``q_ins = [alpha, beta, d]`` in F_ck."""
        alpha, beta, d = float(q_ins[0]), float(q_ins[1]), float(q_ins[2])
        t, pb, n, J_ins_l, J_bend_l, J_d_l = self._pose_floats(alpha, beta, d)
        if self._identity_R:  # the arrays are made when asked for (Pose)
            ox, oy, oz = self._o
            tip = [t[0] + ox, t[1] + oy, t[2] + oz]
            bend_end = [pb[0] + ox, pb[1] + oy, pb[2] + oz]
            return Pose(tip, bend_end, n, J_ins_l, J_bend_l, J_d_l)
        J_ins, J_bend, J_d = np.array(J_ins_l), np.array(J_bend_l), np.array(J_d_l)
        R, o = self.ch2cam_R, self.ch2cam_t
        return Pose(R @ t + o, R @ pb + o, R @ n, R @ J_ins, R @ J_bend, R @ J_d)

    def probe_axis_points(self, q_ins: np.ndarray, n_bend: int = 8) -> np.ndarray:
        """Centre line from the channel exit to the tip in F_ck, shape (n_bend + 3, 3) [mm]."""
        alpha, beta, d = float(q_ins[0]), float(q_ins[1]), float(q_ins[2])
        s_len = self.robot.bend_length
        ca, sa = math.cos(alpha), math.sin(alpha)
        pts = [[0.0, 0.0, 0.0]]
        for k in range(n_bend + 1):
            b = beta * k / n_bend
            f, g, _, _ = bend_functions(b)
            sk = s_len * k / n_bend
            # arc of length sk with the same curvature beta / s
            if abs(beta) < 1e-12:
                lat, ax = 0.0, sk
            else:
                lat, ax = sk * f, sk * g
            pts.append([ca * lat, sa * lat, d + ax])
        if self._identity_R:  # F_ch -> F_ck is a translation: plain floats, one array
            ox, oy, oz = self._o
            tip = list(self.pose_points(alpha, beta, d)[0])  # instrument_pose's tip, as floats
            return np.array([[x + ox, y + oy, z + oz] for x, y, z in pts] + [tip])
        arr = np.array(pts) @ self.ch2cam_R.T + self.ch2cam_t  # (n_bend + 2, 3)
        return np.vstack([arr, self.instrument_pose(q_ins).tip])

    def centre_line(
        self, q_ins: np.ndarray, pose: Pose, n_bend: int = 4, n_probe: int = 3
    ) -> np.ndarray:
        """Collision samples of the instrument centre line in F_ck, from ``pose``.

        Points (n_bend + n_probe + 2, 3) [mm]: the channel exit, the start of the bending section,
        ``n_bend`` points along the arc (the last is ``pose.bend_end``) and ``n_probe`` along the
        rigid probe (the last is ``pose.tip``): the collision samples of the simulator.
        """
        # :meth:`centre_line_points` as an array: ~3x cheaper than NumPy on these few points
        # (the vectorised form is BatchKinematics.centre_line)
        alpha, beta, d = float(q_ins[0]), float(q_ins[1]), float(q_ins[2])
        t, b = pose.lists()[:2]
        pts = self.centre_line_points(
            alpha, beta, d, (b[0], b[1], b[2]), (t[0], t[1], t[2]), n_bend=n_bend, n_probe=n_probe
        )
        return np.array(pts)  # (n_bend + n_probe + 2, 3)

    # ----------------------------------------------------------------- scalar fast paths
    def _to_cam(self, p: Vec3) -> Vec3:
        """F_ch -> F_ck of one point: ``R p + o``."""
        o = self._o
        if self._identity_R:
            return (p[0] + o[0], p[1] + o[1], p[2] + o[2])
        (r0, r1, r2) = self._R
        return (
            r0[0] * p[0] + r0[1] * p[1] + r0[2] * p[2] + o[0],
            r1[0] * p[0] + r1[1] * p[1] + r1[2] * p[2] + o[1],
            r2[0] * p[0] + r2[1] * p[1] + r2[2] * p[2] + o[2],
        )

    def pose_points(self, alpha: float, beta: float, d: float) -> tuple[Vec3, Vec3, Vec3]:
        """Tip ``t``, bending end ``p_b`` and unit direction ``n`` in F_ck as plain floats: the
        arithmetic of :meth:`instrument_pose` without its Jacobians (the simulator's step)."""
        s_len, lp = self.robot.bend_length, self.robot.probe_length
        ca, sa = math.cos(alpha), math.sin(alpha)
        cb, sb = math.cos(beta), math.sin(beta)
        f, g, _, _ = bend_functions(beta)
        rad = s_len * f
        pb = (ca * rad, sa * rad, d + s_len * g)
        n = (ca * sb, sa * sb, cb)
        t = (pb[0] + lp * n[0], pb[1] + lp * n[1], pb[2] + lp * n[2])
        if self._identity_R:
            return self._to_cam(t), self._to_cam(pb), n
        (r0, r1, r2) = self._R
        n_ck = (
            r0[0] * n[0] + r0[1] * n[1] + r0[2] * n[2],
            r1[0] * n[0] + r1[1] * n[1] + r1[2] * n[2],
            r2[0] * n[0] + r2[1] * n[1] + r2[2] * n[2],
        )
        return self._to_cam(t), self._to_cam(pb), n_ck

    def direction(self, alpha: float, beta: float) -> np.ndarray:
        """Unit probe direction ``n`` (3,) in F_ck (:meth:`instrument_pose`'s, nothing else)."""
        ca, sa = math.cos(alpha), math.sin(alpha)
        cb, sb = math.cos(beta), math.sin(beta)
        n = np.array([ca * sb, sa * sb, cb])  # (3,)
        return n if self._identity_R else self.ch2cam_R @ n

    def _arc_samples(self, beta: float, n_bend: int) -> list[tuple[float, float]]:
        """Lateral offset and axial advance in F_ch of the bending section's interior samples
        ``k / n_bend`` (k = 1 .. n_bend - 1; the last arc point is exactly the bending end), the
        straight section's series below |beta| = 1e-9: the samples of the centre line."""
        s_len = self.robot.bend_length
        out = []
        if abs(beta) < 1e-9:
            for k in range(1, n_bend):
                fr = k / n_bend
                out.append((0.5 * beta * s_len * fr * fr, s_len * fr))
            return out
        k_s = s_len / beta
        for k in range(1, n_bend):
            fr = k / n_bend
            out.append((k_s * (1.0 - math.cos(beta * fr)), k_s * math.sin(beta * fr)))
        return out

    def centre_line_points(
        self,
        alpha: float,
        beta: float,
        d: float,
        bend_end: Vec3,
        tip: Vec3,
        offset: Vec3 = (0.0, 0.0, 0.0),
        n_bend: int = 4,
        n_probe: int = 3,
    ) -> list[Vec3]:
        """:meth:`centre_line` as a list of ``n_bend + n_probe + 2`` float triples (F_ck, plus
        ``offset``: the camera translation gives F_c0) from the pose points of
        :meth:`pose_points`: the per-step collision samples of the simulator."""
        ca, sa = math.cos(alpha), math.sin(alpha)
        arc: list[Vec3] = [(0.0, 0.0, 0.0), (0.0, 0.0, d)]  # F_ch
        for lat, ax in self._arc_samples(beta, n_bend):
            arc.append((ca * lat, sa * lat, d + ax))
        cx, cy, cz = offset
        if self._identity_R:
            ox, oy, oz = self._o
            pts = [((x + ox) + cx, (y + oy) + cy, (z + oz) + cz) for x, y, z in arc]
        else:
            pts = [(p[0] + cx, p[1] + cy, p[2] + cz) for p in map(self._to_cam, arc)]
        bx, by, bz = bend_end
        ux, uy, uz = tip[0] - bx, tip[1] - by, tip[2] - bz
        pts.append((bx + cx, by + cy, bz + cz))
        for k in range(1, n_probe + 1):
            t = k / n_probe
            pts.append(((bx + t * ux) + cx, (by + t * uy) + cy, (bz + t * uz) + cz))
        return pts

    def centre_line_heights(
        self,
        alpha: float,
        beta: float,
        d: float,
        bend_end: Vec3,
        tip: Vec3,
        offset: Vec3,
        m: Vec3,
        n_bend: int = 4,
        n_probe: int = 3,
    ) -> list[float]:
        """``m . p`` of every point ``p`` of :meth:`centre_line_points` (same order, tip last)
        without building the points: the plane's collision test of the simulator's step."""
        m0, m1, m2 = m
        if self._identity_R:
            h0, h1, h2 = m0, m1, m2  # m in F_ch
        else:
            (r0, r1, r2) = self._R  # R^T m: the arc is in F_ch
            h0 = r0[0] * m0 + r1[0] * m1 + r2[0] * m2
            h1 = r0[1] * m0 + r1[1] * m1 + r2[1] * m2
            h2 = r0[2] * m0 + r1[2] * m1 + r2[2] * m2
        o = self._o
        base = m0 * (o[0] + offset[0]) + m1 * (o[1] + offset[1]) + m2 * (o[2] + offset[2])
        lat_gain = h0 * math.cos(alpha) + h1 * math.sin(alpha)
        out = [base, base + h2 * d]
        for lat, ax in self._arc_samples(beta, n_bend):
            out.append(base + lat_gain * lat + h2 * (d + ax))
        c = m0 * offset[0] + m1 * offset[1] + m2 * offset[2]
        hb = m0 * bend_end[0] + m1 * bend_end[1] + m2 * bend_end[2]
        ht = m0 * tip[0] + m1 * tip[1] + m2 * tip[2]
        for k in range(n_probe + 1):  # linear along the rigid probe
            out.append(hb + (k / n_probe) * (ht - hb) + c)
        return out

    def q_to_x_list(self, q: np.ndarray) -> list[float]:
        """:meth:`q_to_x` as a list of floats."""
        q0, q1, q2, q3, q4 = q.tolist()
        (a, b), (c, e) = self._jc_inv
        return [q0, q1, q2, a * q3 + b * q4, c * q3 + e * q4]

    def tendons_to_camera_xyz(self, q_c1: float, q_c2: float) -> Vec3:
        """:meth:`tendons_to_camera` of two floats, as a float triple."""
        (a, b), (c, e), (f, g) = self._jc
        return (a * q_c1 + b * q_c2, c * q_c1 + e * q_c2, f * q_c1 + g * q_c2)

    # ----------------------------------------------------------------- camera
    def tendons_to_camera(self, q_tendon: np.ndarray) -> np.ndarray:
        """Camera translation t_ck in F_c0 from tendon displacements, eq (1); shape (3,)."""
        return self.J_c @ np.asarray(q_tendon, dtype=float)

    def q_to_x(self, q: np.ndarray) -> np.ndarray:
        """Configuration q = [alpha, beta, d, q_x, q_y] -> joints x = [alpha, beta, d, q_c1, q_c2]."""
        q = np.asarray(q, dtype=float)
        return np.concatenate([q[:3], self.J_c_inv @ q[3:5]])

    def x_to_q(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        return np.concatenate([x[:3], self.J_c[:2] @ x[3:5]])

    # ----------------------------------------------------------------- projection
    def project(self, p: np.ndarray) -> np.ndarray:
        """Pixel (u, v) of point(s) ``p`` (..., 3) in the camera frame they are expressed in."""
        p = np.asarray(p, dtype=float)
        z = p[..., 2]
        u = self.camera.fx * p[..., 0] / z + self.camera.cx
        v = self.camera.fy * p[..., 1] / z + self.camera.cy
        return np.stack([u, v], axis=-1)

    def project_point(self, p: np.ndarray) -> tuple[float, float]:
        """Fast scalar projection of one point (3,)."""
        x, y, z = (
            p.tolist() if isinstance(p, np.ndarray) else (float(p[0]), float(p[1]), float(p[2]))
        )
        return self.camera.fx * x / z + self.camera.cx, self.camera.fy * y / z + self.camera.cy

    def interaction_matrix(self, p: np.ndarray) -> np.ndarray:
        """L = d(pixel)/d(point) of the pinhole projection at point p, shape (2, 3) [px/mm]."""
        x, y, z = float(p[0]), float(p[1]), float(p[2])
        fx, fy = self.camera.fx, self.camera.fy
        iz = 1.0 / z
        return np.array([[fx * iz, 0.0, -fx * x * iz * iz], [0.0, fy * iz, -fy * y * iz * iz]])

    def back_project(self, uv: np.ndarray) -> np.ndarray:
        """Unit ray directions (..., 3) through pixels ``uv`` (..., 2)."""
        uv = np.asarray(uv, dtype=float)
        x = (uv[..., 0] - self.camera.cx) / self.camera.fx
        y = (uv[..., 1] - self.camera.cy) / self.camera.fy
        d = np.stack([x, y, np.ones_like(x)], axis=-1)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    # ----------------------------------------------------------------- full model
    def jacobians(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """All Jacobians of the paper at configuration q (5,): J_ins, J_d, J_r, J, J_m_ins, with the
        pose they are taken at: ``n`` (3,) probe direction, ``tip`` (3,) OCT point in F_ck and
        ``t_c0`` (3,) in F_c0."""
        if not self._identity_R:
            return self._jacobians_general(q)
        q0, q1, q2, q3, q4 = np.asarray(q).tolist()
        t, _, n, J_ins_l, _, J_d_l = self._pose_floats(q0, q1, q2)
        ox, oy, oz = self._o
        tip = [t[0] + ox, t[1] + oy, t[2] + oz]
        t_c0 = [tip[0] + q3, tip[1] + q4, tip[2] + 0.0]
        J_ins = np.array(J_ins_l)  # (3, 3)
        (a, b, c), (d, e, f), (g, h, i) = J_ins_l
        J_r = np.array([[a, b, c, 1.0, 0.0], [d, e, f, 0.0, 1.0], [g, h, i, 0.0, 0.0]])  # eq (3)
        return {
            "n": np.array(n),
            "tip": np.array(tip),
            "t_c0": np.array(t_c0),
            "J_ins": J_ins,
            "J_d": np.array(J_d_l),
            "J_r": J_r,
            "J": self.interaction_matrix(t_c0) @ J_r,  # (2, 5) eq (4), virtual camera
            "J_m_ins": self.interaction_matrix(tip) @ J_ins,  # (2, 3) eq (18), real camera
        }

    def _jacobians_general(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """:meth:`jacobians` through :meth:`instrument_pose` (a tilted channel)."""
        q = np.asarray(q, dtype=float)
        pose = self.instrument_pose(q[:3])
        t_c0 = pose.tip + np.array([q[3], q[4], 0.0])
        J_r = np.hstack([pose.J_ins, _E32])  # (3, 5) eq (3)
        L_c0 = self.interaction_matrix(t_c0)  # (2, 3) virtual camera
        L_ck = self.interaction_matrix(pose.tip)  # (2, 3) real camera
        return {
            "n": pose.direction,
            "tip": pose.tip,
            "t_c0": t_c0,
            "J_ins": pose.J_ins,
            "J_d": pose.J_d,
            "J_r": J_r,
            "J": L_c0 @ J_r,  # (2, 5) eq (4)
            "J_m_ins": L_ck @ pose.J_ins,  # (2, 3) eq (18)
        }

    def tip_c0(self, q: np.ndarray) -> np.ndarray:
        """OCT point in the virtual camera frame F_c0, shape (3,)."""
        return self.instrument_pose(q[:3]).tip + np.array([q[3], q[4], 0.0])


_E32 = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])  # (3, 2) E in eq (3)
