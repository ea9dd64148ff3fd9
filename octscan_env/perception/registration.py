"""Registration of the instrument model to the tracked markers (paper eqs 21-22)."""

from __future__ import annotations

import numpy as np

from octscan_env.sim.kinematics import Kinematics


def marker_points(kin: Kinematics, q_ins: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Marker positions (2, 3) in F_ck and their Jacobians (2, 3, 3) w.r.t. q_ins."""
    pose = kin.instrument_pose(q_ins)
    return np.vstack([pose.bend_end, pose.tip]), np.stack([pose.J_bend, pose.J_ins])


def register_markers(
    kin: Kinematics,
    q_prior: np.ndarray,
    markers_px: np.ndarray,
    box: np.ndarray,
    prior_weight: np.ndarray,
    iterations: int = 3,
    solver: str = "daqp",
    q_encoder: np.ndarray | None = None,
    encoder_weight: np.ndarray | None = None,
) -> tuple[np.ndarray, float]:
    """Eqs 21-22: Gauss-Newton on ``min ||H(t + J dq) - p||^2`` (a box-bounded QP per step, solved
    in closed form when the box is inactive).

    ``markers_px`` (2, 2): filtered pixels of the bend-end and tip markers. The box is on the
    total change from ``q_prior`` (keeps the estimate on its own (alpha, beta) branch).
    ``encoder_weight`` adds a soft pull toward the encoder joints ``q_encoder``.
    Returns the estimate (3,) and the final RMS pixel residual.
    """
    q = np.array(q_prior, dtype=float)
    q_prior = np.asarray(q_prior, dtype=float)
    markers_px = np.asarray(markers_px, dtype=float)
    # quadratic pulls 1/2 (q - q_prior)' W (q - q_prior) + 1/2 (q - q_enc)' We (q - q_enc):
    # gradient Wq q - wq
    Wq, wq = np.diag(prior_weight), np.diag(prior_weight) @ q_prior
    if encoder_weight is not None and q_encoder is not None:
        Wq, wq = Wq + np.diag(encoder_weight), wq + np.asarray(encoder_weight) * q_encoder
    Mq = Wq + 1e-9 * np.eye(3)
    lo, hi = q_prior - box, q_prior + box
    for _ in range(iterations):
        A, r = _marker_residual(kin, q, markers_px)  # (4, 3) H_reg J_reg, (4,) H_reg t - p
        assert A is not None
        M = A.T @ A + Mq  # M_reg (+ prior, encoder pull)
        c = A.T @ r + Wq @ q - wq  # c_reg
        dq = _box_qp(M, c, lo - q, hi - q, solver)
        if dq is None:
            break
        q = q + dq
        if np.max(np.abs(dq)) < 1e-3:  # converged: the next Gauss-Newton step would be O(dq^2)
            break
    _, r = _marker_residual(kin, q, markers_px, jacobian=False)
    return q, float(np.sqrt(np.mean(r**2)))


def _marker_residual(
    kin: Kinematics, q: np.ndarray, markers_px: np.ndarray, jacobian: bool = True
) -> tuple[np.ndarray | None, np.ndarray]:
    """Image Jacobian (4, 3) of the two markers w.r.t. q_ins and residual (4,) [px] to the
    measured pixels (rows: bend end u, v, tip u, v)."""
    pose = kin.instrument_pose(q)
    P = np.array([pose.bend_end, pose.tip])  # (2, 3)
    fx, fy = kin.camera.fx, kin.camera.fy
    iz = 1.0 / P[:, 2]
    x, y = P[:, 0] * iz, P[:, 1] * iz
    r = np.column_stack([fx * x + kin.camera.cx, fy * y + kin.camera.cy]) - markers_px
    if not jacobian:
        return None, r.ravel()
    J = np.array([pose.J_bend, pose.J_ins])  # (2, 3, 3)
    # interaction matrix rows: fx/z (J_x - x J_z), fy/z (J_y - y J_z)
    Au = (fx * iz)[:, None] * (J[:, 0] - x[:, None] * J[:, 2])  # (2, 3)
    Av = (fy * iz)[:, None] * (J[:, 1] - y[:, None] * J[:, 2])
    return np.stack([Au, Av], axis=1).reshape(4, 3), r.ravel()


def _box_qp(
    M: np.ndarray, c: np.ndarray, lb: np.ndarray, ub: np.ndarray, solver: str
) -> np.ndarray | None:
    """``min 1/2 dq' M dq + c' dq`` s.t. ``lb <= dq <= ub`` (M positive definite, (3, 3)).

    The unconstrained minimiser is the QP's solution when it lies inside the box (the common
    case: the box only guards against a jump to another branch); otherwise the QP solver runs.
    """
    dq = np.linalg.solve(M, -c)
    if np.all(dq >= lb) and np.all(dq <= ub):
        return dq
    from octscan_env.qpsolvers_import import import_qpsolvers  # lazy: a rare fallback

    return import_qpsolvers().solve_qp(M, c, lb=lb, ub=ub, solver=solver)
