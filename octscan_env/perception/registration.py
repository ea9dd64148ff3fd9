"""Registration of the instrument model to the tracked markers (paper eqs 21-22)."""

from __future__ import annotations

import numpy as np
import qpsolvers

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
    """Eqs 21-22: Gauss-Newton on ``min ||H(t + J dq) - p||^2`` (a box-bounded QP per step).

    ``markers_px`` (2, 2): filtered pixels of the bend-end and tip markers. The box is on the
    total change from ``q_prior`` (keeps the estimate on its own (alpha, beta) branch).
    ``encoder_weight`` adds a soft pull toward the encoder joints ``q_encoder``.
    Returns the estimate (3,) and the final RMS pixel residual.
    """
    q = np.array(q_prior, dtype=float)
    W = np.diag(prior_weight)
    We = np.diag(encoder_weight) if encoder_weight is not None and q_encoder is not None else None
    rms = np.inf
    for _ in range(iterations):
        pts, jacs = marker_points(kin, q)
        A = np.vstack(
            [kin.interaction_matrix(p) @ J for p, J in zip(pts, jacs, strict=True)]
        )  # (4, 3) H_reg J_reg
        r = (kin.project(pts) - markers_px).ravel()  # (4,) H_reg t_reg - p_reg
        M = A.T @ A + W + 1e-9 * np.eye(3)  # M_reg (+ optional prior)
        c = A.T @ r + W @ (q - q_prior)  # c_reg
        if We is not None:
            M = M + We
            c = c + We @ (q - q_encoder)
        lb = (q_prior - box) - q
        ub = (q_prior + box) - q
        dq = qpsolvers.solve_qp(M, c, lb=lb, ub=ub, solver=solver)
        if dq is None:
            break
        q = q + dq
        if np.max(np.abs(dq)) < 1e-3:  # converged: the next Gauss-Newton step would be O(dq^2)
            break
    pts, _ = marker_points(kin, q)
    rms = float(np.sqrt(np.mean((kin.project(pts) - markers_px) ** 2)))
    return q, rms
