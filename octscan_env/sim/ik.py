"""Damped least-squares inverse kinematics (start states and the feasibility sweep)."""

from __future__ import annotations

import numpy as np

from octscan_env.sim.kinematics import Kinematics

try:  # LAPACK's gesv without np.linalg.solve's wrapper (its checks cost 4x the 5x5 solve)
    from numpy.linalg import _umath_linalg

    def _solve5(H: np.ndarray, g: np.ndarray) -> np.ndarray:
        """``np.linalg.solve(H, g)`` for a (5, 5) float64 ``H`` and (5,) ``g``, bit for bit (the
        same gufunc; H is positive definite here, so no singular-matrix check is needed)."""
        return _umath_linalg.solve1(H, g, signature="dd->d")

    _H, _g = np.array([[2.0, 1.0], [1.0, 3.0]]), np.array([1.0, 2.0])  # a probe system
    if not np.array_equal(_solve5(_H, _g), np.linalg.solve(_H, _g)):
        raise ImportError("numpy.linalg._umath_linalg.solve1 is not np.linalg.solve's gufunc")
    del _H, _g
except Exception:  # a NumPy whose private module differs: the public function
    _solve5 = np.linalg.solve


# over 60 lines: damped least squares with its limit and camera options inline
def solve_ik(
    kin: Kinematics,
    target: np.ndarray,
    q0: np.ndarray,
    normal: np.ndarray | None = None,
    camera_free: bool = True,
    camera_weight: float = 1e-3,
    iters: int = 80,
    tol: float = 1e-9,
    limits: tuple[np.ndarray, np.ndarray] | None = None,
    camera_goal: np.ndarray | None = None,
    xtol: float = 0.0,
    lam0: float = 1e-3,
    tilt: float = 0.0,
) -> tuple[np.ndarray, float]:
    """Find q (5,) putting the OCT point on ``target`` (F_c0) and, if ``normal`` is given,
    the probe parallel to the surface (n.m = 0). Returns (q, position residual [mm]).

    Joint limits are enforced by projection; the camera is held at ``q0[3:5]`` when
    ``camera_free`` is False, otherwise weakly pulled to ``camera_goal`` (2,) [mm] (default the
    origin). ``limits`` (lo, hi) (5,) replace the robot's joint limits (e.g. an unbounded alpha for
    a winding sweep); ``xtol`` [rad, mm] stops once an accepted step is shorter than it; ``lam0`` is
    the initial Levenberg-Marquardt damping (small for warm starts); ``tilt`` replaces the
    orientation target ``n.m = 0`` by ``n.m = tilt`` (the feasibility sweep's body lift).
    """
    rob = kin.robot
    lo, hi = limits if limits is not None else (np.asarray(rob.q_min), np.asarray(rob.q_max))
    q = np.clip(np.asarray(q0, dtype=float).copy(), lo, hi)
    target = np.asarray(target, dtype=float)
    tx, ty, tz = target.tolist()
    lam = lam0
    mask = None if camera_free else np.array([1.0, 1.0, 1.0, 0.0, 0.0])
    goal = np.zeros(2) if camera_goal is None else np.asarray(camera_goal, dtype=float)

    # rows: the tip (3), n.m (1, with a normal), the camera's pull (2, camera free), built as
    # lists of floats and made arrays once (the same values as filling NumPy blocks)
    if normal is not None:
        m0, m1, m2 = np.asarray(normal, dtype=float).tolist()
    g0, g1 = goal.tolist()
    cw, z = float(camera_weight), float(camera_weight) * 0.0  # camera_weight * I_2, exactly
    cam_rows = [[0.0, 0.0, 0.0, cw, z], [0.0, 0.0, 0.0, z, cw]]

    def residual(qq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pose = kin.instrument_pose(qq[:3])  # t_c0 and J_r as in Kinematics.jacobians, eq (3)
        tip, _, n, (j0, j1, j2), _, J_d = pose.lists()
        c3, c4 = qq[3:5].tolist()
        # (t + (q_x, q_y, 0)) - target, element-wise as the arrays would; E = [I_2; 0] (eq 3)
        res = [(tip[0] + c3) - tx, (tip[1] + c4) - ty, (tip[2] + 0.0) - tz]
        jac = [[*j0, 1.0, 0.0], [*j1, 0.0, 1.0], [*j2, 0.0, 0.0]]
        if normal is not None:  # n.m - tilt and m' J_d in NumPy's summation order
            res.append((n[0] * m0 + n[1] * m1 + n[2] * m2) - tilt)
            jac.append([
                m0 * J_d[0][0] + m1 * J_d[1][0] + m2 * J_d[2][0],
                m0 * J_d[0][1] + m1 * J_d[1][1] + m2 * J_d[2][1],
                0.0, 0.0, 0.0,
            ])  # fmt: skip
        if camera_free:
            res += [cw * (c3 - g0), cw * (c4 - g1)]
            jac += cam_rows
            return np.array(res), np.array(jac)
        return np.array(res), np.array(jac) * mask

    r, J = residual(q)
    cost = float(r @ r)
    for _ in range(iters):
        H = J.T @ J + lam * _EYE5
        step = -_solve5(H, J.T @ r)
        q_new = np.minimum(np.maximum(q + step, lo), hi)  # np.clip without its wrapper
        r_new, J_new = residual(q_new)
        cost_new = float(r_new @ r_new)
        if cost_new < cost:
            dl = (q_new - q).tolist()  # max |dq| as floats: the same value, exactly
            short = max(max(dl), -min(dl)) < xtol
            q, r, J, cost = q_new, r_new, J_new, cost_new
            lam = max(lam * 0.3, 1e-9)
            if cost < tol or short:
                break
        else:
            lam *= 10.0
            if lam > 1e8:
                break
    pos_res = float(np.linalg.norm(kin.tip_c0(q) - target))
    return q, pos_res


_EYE5 = np.eye(5)  # read-only by convention
