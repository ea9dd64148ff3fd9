"""The servo's per-step QP (eqs 6-20) assembled for speed (issue 10), and DAQP called on it.

:class:`ServoQP` builds the same ``qpsolvers.Problem`` as assembling the objective functions of
:mod:`baselines.qp` with :func:`~baselines.qp.assemble_qp`, bit for bit (the QP is so
ill-conditioned that a reordered float sum moves its solution by more than 1e-9;
``tests/test_fast_paths.py``): every product of matrices stays the numpy product those functions
use (BLAS: its rounding cannot be reproduced on plain floats), on persistent operand arrays
filled in one copy, and every element-wise sum and scaling runs in the same order on plain floats;
the constants of a servo (weights, limits, the camera) are read once. The problem is a
:class:`~baselines.qp.ServoProblem` (DAQP's stacked bounds, no per-call checks).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from baselines.qp import ServoProblem, indentation_constraint
from baselines.safety import contact_index
from octscan_env.sim.kinematics import Kinematics

Inequality = tuple[np.ndarray, np.ndarray]  # (G (m, 5), h (m,))
# weights of the plan-following posture objective (QPVisualServo.follow_plan), per joint:
# [1/rad^2] alpha, beta, [1/mm^2] d, camera x, y; small beside the image task (~1e4-1e5 px^2 per
# rad^2), so it moves the joints along what leaves the image and orientation errors in place
PLAN_WEIGHTS = (1.0, 1.0, 0.01, 0.01, 0.01)
_matmul, _divide = np.matmul, np.divide  # ufuncs with a positional out (the per-step products)


class ServoQP:
    """Per-servo constants and the per-step assembly of the servo's QP from an observation."""

    def __init__(
        self,
        kin: Kinematics,
        config: Any,  # baselines.servo.ServoConfig (not imported: servo imports this module)
        rect: Sequence[float],
        limits: tuple[np.ndarray, np.ndarray, np.ndarray],  # q_min, q_max, dq_max (5,) each
    ) -> None:
        c = config
        self.kin = kin
        self.chi = (float(c.chi_o), float(c.chi_i), float(c.chi_d))
        self.chi_c = float(c.chi_c)  # M_c = diag(0, 0, 0, 1, 1), c_c = [0, 0, 0, t_ck], eq (17)
        self.eta = tuple(float(e) for e in c.eta)
        self.chi_a = float(c.chi_a)  # M_a = I, c_a = 0
        self.rect = tuple(float(r) for r in rect)  # [px] visibility rectangle of eq (20)
        self.horizon = float(c.horizon)
        q_min, q_max, dq_max = (np.asarray(x, dtype=float).tolist() for x in limits)
        self._limits = [(lo, hi, v, -v) for lo, hi, v in zip(q_min, q_max, dq_max, strict=True)]
        cam = kin.camera
        self.fx, self.fy = cam.fx, cam.fy
        self.retreat_mm = float(c.retreat_mm)
        # [-] target n'm of the orientation objective (0: eq 10; our safety layer sets the
        # feasibility sweep's tilt of the current sample, QPVisualServo.follow_tilt)
        self.tilt = 0.0
        # (5,) joint pose the posture objective pulls toward (follow_plan), None: no such term
        self.posture: list[float] | None = None
        # the float path of Kinematics.jacobians: no channel tilt (F_ch is F_ck shifted)
        self._fast_kin = kin.robot.channel_tilt == 0.0
        self._exit: tuple[float, float, float] = tuple(kin.ch2cam_t.tolist())  # type: ignore[assignment]
        self._in, self._fill, self._out, v = _buffers()
        self._v = v
        self._ops = tuple(v[k] for k in ("m", "e", "nm", "row_o2", "row_d", "c_i", "JtJ"))
        self._fast_ops = (
            *(v["n"], v["J_d"], v["J_r"], v["J"], v["J"].T, v["J_m_ins"]),
            *(v["L_c0"], v["L_ck"], v["J_ins"]),
        )

    # ------------------------------------------------------------------ kinematics
    def _inputs(self, q: list[float], normal: list[float], e: tuple[float, float]) -> None:
        """Fill the input views (``J_r``, ``L_c0``, ``L_ck``, ``J_ins``, ``n``, ``J_d``, ``e``,
        ``m``) with the values :meth:`Kinematics.jacobians` gives at ``q`` (5 floats), the image
        error and the observed normal, in one copy."""
        q0, q1, q2, q3, q4 = q
        t, _, n, J_ins_l, _, J_d_l = self.kin.pose_floats(q0, q1, q2)
        ox, oy, oz = self._exit
        tip = (t[0] + ox, t[1] + oy, t[2] + oz)
        x, y, z = tip[0] + q3, tip[1] + q4, tip[2] + 0.0  # t_c0
        (a, b, c), (d, e_, f), (g, h, i) = J_ins_l
        fx, fy = self.fx, self.fy
        iz = 1.0 / z  # Kinematics.interaction_matrix's arithmetic, at t_c0 and at the tip
        L_c0 = [fx * iz, 0.0, -fx * x * iz * iz, 0.0, fy * iz, -fy * y * iz * iz]
        x, y, z = tip
        iz = 1.0 / z
        L_ck = [fx * iz, 0.0, -fx * x * iz * iz, 0.0, fy * iz, -fy * y * iz * iz]
        (j0, j1), (j2, j3), (j4, j5) = J_d_l
        self._in[self._fill] = [
            *(a, b, c, 1.0, 0.0, d, e_, f, 0.0, 1.0, g, h, i, 0.0, 0.0, 0.0),  # J_r eq (3), pad
            *L_c0,
            *L_ck,
            *(a, b, c, d, e_, f, g, h, i, 0.0),  # J_ins, pad
            *n,
            0.0,  # pad
            *(j0, j1, j2, j3, j4, j5),  # J_d
            *e,
            *normal,
            0.0,  # pad
        ]

    def _products(self, q: list[float], normal: list[float], e: tuple[float, float]) -> np.ndarray:
        """The numpy products of the objectives and eq (20), into the output views; returns
        ``J_m_ins`` (2, 3) (a view: read it before the next call)."""
        m, e_v, nm, row_o2, row_d, c_i, JtJ = self._ops
        if self._fast_kin:
            self._inputs(q, normal, e)
            n, J_d, J_r, J, J_T, J_m_ins, L_c0, L_ck, J_ins = self._fast_ops
            _matmul(L_c0, J_r, J)  # (2, 5) eq (4), virtual camera
            _matmul(L_ck, J_ins, J_m_ins)  # (2, 3) eq (18), real camera
        else:  # a tilted channel: Kinematics.jacobians' general path
            jac = self.kin.jacobians(np.array(q))
            n, J_d, J_r, J, J_m_ins = jac["n"], jac["J_d"], jac["J_r"], jac["J"], jac["J_m_ins"]
            J_T = J.T
            e_v[:] = e
            m[:] = normal
        _divide(m, math.sqrt(m.dot(m)), m)  # np.linalg.norm's arithmetic
        _matmul(n, m, nm)
        _matmul(m, J_d, row_o2)  # m' J_d; row_o = [m' J_d, 0 0 0], eq (10)
        _matmul(m, J_r, row_d)  # (5,) m' J_r, eq (16)
        _matmul(J_T, e_v, c_i)  # (5,) J' e, eq (12)
        _matmul(J_T, J, JtJ)  # (5, 5) M_i
        return J_m_ins

    # ------------------------------------------------------------------ the QP
    def objective(
        self, q: list[float], normal: list[float], e: tuple[float, float], eta: float
    ) -> tuple[np.ndarray, list[float], float, list[list[float]]]:
        """Weighted sum of the objectives of eq (6) ``(P (5, 5), c (5 floats))``, ``n'm`` and
        ``J_m_ins`` (2 x 3 floats), as ``assemble_qp`` sums them: from 0, in the order o, i, d,
        c, a, then ``P = (H + H')/2``.

        On floats, with the exact shortcuts of that sum: an entry of ``M_o`` or ``c_o`` in a
        column of ``[J_d 0]``'s zeros is +-0 and ``0 + (+-0)`` is +0; nothing after the first
        ``0 +`` is -0, so adding the +0 entries of ``M_c``, ``M_a``, ``c_c``, ``c_a`` changes
        nothing; ``H`` is symmetric (``J'J`` is: numpy's syrk), so ``(H + H')/2`` is ``H``."""
        J_m_ins = self._products(q, normal, e).tolist()
        out = self._out.tolist()  # [n'm, m' J_da (5,), m' J_r (5,), J' e (5,), J'J (25,)]
        nm, o0, o1 = out[0], out[1], out[2]
        e_o = nm - self.tilt  # eq (10)'s n'm, less the target tilt (x - 0.0 is x, bit for bit)
        r0, r1, r2, r3, r4 = out[6:11]
        i0, i1, i2, i3, i4 = out[11:16]
        wo, wi, wd = self.chi
        cc = self.chi_c
        cost = [
            ((0 + wo * (o0 * e_o)) + wi * i0) + wd * (r0 * eta),
            ((0 + wo * (o1 * e_o)) + wi * i1) + wd * (r1 * eta),
            (0.0 + wi * i2) + wd * (r2 * eta),
            ((0.0 + wi * i3) + wd * (r3 * eta)) + cc * q[3],
            ((0.0 + wi * i4) + wd * (r4 * eta)) + cc * q[4],
        ]
        return self._hessian(o0, o1, out[6:11], out[16:41]), cost, nm, J_m_ins

    def _hessian(self, o0: float, o1: float, r: list[float], j: list[float]) -> np.ndarray:
        """``P`` (5, 5) of :meth:`objective` from ``m' J_d`` (2 floats), ``m' J_r`` (5) and
        ``J'J`` (25, row-major): its upper triangle, mirrored."""
        wo, wi, wd = self.chi
        cc, ca = self.chi_c, self.chi_a
        r0, r1, r2, r3, r4 = r
        h00 = (((0 + wo * (o0 * o0)) + wi * j[0]) + wd * (r0 * r0)) + ca
        h01 = ((0 + wo * (o0 * o1)) + wi * j[1]) + wd * (r0 * r1)
        h02 = (0.0 + wi * j[2]) + wd * (r0 * r2)
        h03 = (0.0 + wi * j[3]) + wd * (r0 * r3)
        h04 = (0.0 + wi * j[4]) + wd * (r0 * r4)
        h11 = (((0 + wo * (o1 * o1)) + wi * j[6]) + wd * (r1 * r1)) + ca
        h12 = (0.0 + wi * j[7]) + wd * (r1 * r2)
        h13 = (0.0 + wi * j[8]) + wd * (r1 * r3)
        h14 = (0.0 + wi * j[9]) + wd * (r1 * r4)
        h22 = ((0.0 + wi * j[12]) + wd * (r2 * r2)) + ca
        h23 = (0.0 + wi * j[13]) + wd * (r2 * r3)
        h24 = (0.0 + wi * j[14]) + wd * (r2 * r4)
        h33 = (((0.0 + wi * j[18]) + wd * (r3 * r3)) + cc) + ca
        h34 = (0.0 + wi * j[19]) + wd * (r3 * r4)
        h44 = (((0.0 + wi * j[24]) + wd * (r4 * r4)) + cc) + ca
        return np.array(
            [
                *(h00, h01, h02, h03, h04),
                *(h01, h11, h12, h13, h14),
                *(h02, h12, h22, h23, h24),
                *(h03, h13, h23, h33, h34),
                *(h04, h14, h24, h34, h44),
            ]
        ).reshape(5, 5)

    def visibility(
        self, J_m_ins: list[list[float]], s_m: Sequence[float]
    ) -> tuple[list[float], list[float]]:
        """Eq (20) as ``G`` (4 x 5 floats, row-major) and ``h`` (4 floats)."""
        (a, b, c), (d, e, f) = J_m_ins
        G = [
            *(a, b, c, 0.0, 0.0),
            *(d, e, f, 0.0, 0.0),
            *(-a, -b, -c, -0.0, -0.0),  # -A_c, its camera columns included
            *(-d, -e, -f, -0.0, -0.0),
        ]
        r, N = self.rect, self.horizon
        s0, s1 = float(s_m[0]), float(s_m[1])
        h = [(r[2] - s0) / N, (r[3] - s1) / N, -((r[0] - s0) / N), -((r[1] - s1) / N)]
        return G, h

    def bounds(self, q_cmd: list[float]) -> tuple[list[float], list[float]]:
        """``octscan_env.sim.actuation.increment_bounds`` on plain floats (the same values:
        numpy's maximum and minimum, ``a if a > b else b``, on each joint)."""
        lb, ub = [], []
        for qq, (lo, hi, v, nv) in zip(q_cmd, self._limits, strict=True):
            a, b = lo - qq, hi - qq
            lo_i = a if a > nv else nv  # max(-dq_max, q_min - q)
            hi_i = b if b < v else v  # min(dq_max, q_max - q)
            ub.append(lo_i if lo_i > hi_i else hi_i)  # never below the lower bound
            lb.append(lo_i)
        return lb, ub

    def build(
        self, obs: dict[str, np.ndarray], relax: bool, guard: Any = None
    ) -> tuple[ServoProblem, dict[str, float]]:
        """:meth:`baselines.servo.QPVisualServo.build_problem` (see there)."""
        q = np.asarray(obs["q"]).tolist()
        normal = np.asarray(obs["normal"]).tolist()
        q_cmd = np.asarray(obs["q_cmd"]).tolist()
        p0, p1 = np.asarray(obs["probe_px"]).tolist()
        t0, t1 = np.asarray(obs["target_px"]).tolist()
        s0, s1 = np.asarray(obs["tip_px"]).tolist()
        e0, e1 = p0 - t0, p1 - t1
        state = contact_index(np.asarray(obs["contact"]).tolist())
        eta = self.eta[state]
        if guard is not None and guard.room is not None:
            eta = min(eta, float(guard.room[0]))  # never ask for more than the bound
        if guard is not None and guard.retract > 0.0:  # contact_retract
            eta = min(eta, -guard.retract)
        P, cost, nm, J_m_ins = self.objective(q, normal, (e0, e1), eta)
        if self.posture is not None:  # follow_plan: toward the sweep's pose, w (q + dq - q_p)^2
            P = P + np.diag(PLAN_WEIGHTS)
            cost = [
                c + w * (a - b)
                for c, w, a, b in zip(cost, PLAN_WEIGHTS, q, self.posture, strict=True)
            ]
        G, h = self.visibility(J_m_ins, (s0, s1))
        lb, ub = self.bounds(q_cmd)
        G_arr = np.array(G).reshape(4, 5)
        rows = _guard_rows(guard, self.retreat_mm) if guard is not None else []
        if relax or rows:
            h_arr = np.array(h)
            if relax:
                h_arr = np.maximum(h_arr, 0.0)  # allow standing still where the probe is outside
            if rows:
                G_arr = np.vstack([G_arr, *(g for g, _ in rows)])
                h_arr = np.concatenate([h_arr, *(hh for _, hh in rows)])
            bupper = np.concatenate((np.array(ub), h_arr))
        else:
            bupper = np.array(ub + h)  # (5 + 4,) DAQP's stacked bounds: box, then G x <= h
        blower = np.array(lb + [-1e30] * G_arr.shape[0])
        problem = ServoProblem(P, np.array(cost), G_arr, (lb, ub), (bupper, blower))
        est = {"e_o": abs(nm), "e_i": math.hypot(e0, e1), "contact": state, "eta": eta}
        return problem, est


def _guard_rows(guard: Any, retreat_mm: float) -> list[Inequality]:
    """Our safety layer's rows after the visibility ones: the indentation bound (the rows of
    ``guard.cuts``, or all 31) at every guarded point and the step out of a point beyond it."""
    if guard.allowance is None:
        return []
    out: list[Inequality] = []
    if guard.cuts is None or len(guard.cuts):
        zero = np.zeros(5)
        for a_p, allow in zip(guard.a, guard.allowance, strict=True):
            out.append(indentation_constraint(a_p, zero, float(allow), guard.cuts))
    room = guard.room
    j = int(room.argmin())
    if room[j] < 0.0 or guard.retreat > 0.0:  # the deepest sample beyond its bound steps out
        step = min(max(-float(room[j]), guard.retreat), retreat_mm)  # [mm] nominally
        out.append((-guard.a[j][None, :], np.array([-step])))
    return out


def _buffers() -> tuple[np.ndarray, slice, np.ndarray, dict[str, np.ndarray]]:
    """Persistent operands of :meth:`ServoQP._products`: the inputs are views of one buffer,
    C-contiguous and 16-byte aligned like fresh arrays (each padded to an even length, filled in
    one copy through the returned slice); the outputs ``[n'm, row_o, row_d, c_i, J'J]`` views of
    one (41,) array (one ``tolist``), ``J`` and ``J_m_ins`` their own."""
    raw = np.zeros(80)
    base = (-raw.ctypes.data % 16) // 8  # first 16-byte aligned element
    views: dict[str, np.ndarray] = {}
    off = base
    for name, shape in _INPUTS:
        size = math.prod(shape)
        views[name] = raw[off : off + size].reshape(shape)
        off += size + size % 2
    out = np.zeros(41)  # [n'm, row_o (5,), row_d (5,), c_i (5,), J'J (25,)]
    views["nm"] = out[0:1].reshape(())
    views["row_o"], views["row_o2"] = out[1:6], out[1:3]  # row_o[2:] stays 0
    views["row_d"], views["c_i"] = out[6:11], out[11:16]
    views["J"] = np.zeros((2, 5))
    views["J_m_ins"] = np.zeros((2, 3))
    views["JtJ"] = out[16:41].reshape(5, 5)
    return raw, slice(base, off), out, views


# the inputs of the products, in the order of the buffer (each padded to an even length)
_INPUTS = (
    ("J_r", (3, 5)),
    ("L_c0", (2, 3)),
    ("L_ck", (2, 3)),
    ("J_ins", (3, 3)),
    ("n", (3,)),
    ("J_d", (3, 2)),
    ("e", (2,)),
    ("m", (3,)),
)
