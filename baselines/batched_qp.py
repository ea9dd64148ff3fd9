"""A batched primal-dual active-set solver for many small strictly convex QPs (NumPy only).

Solves ``min 1/2 x'Px + g'x  s.t.  l <= Cx <= u`` for a batch (P (N, n, n) positive definite,
C (N, m, n)). Each iteration solves, for every QP at once, the equality problem of its current
active set through the Schur complement ``C_A P^-1 C_A'`` (a fixed (N, m, m) system: inactive
rows are identity rows with zero multiplier), then re-classifies every row from its multiplier
and residual (Hintermueller-Ito-Kunisch). A QP is converged when its classification repeats: then
``x`` satisfies the KKT conditions (stationarity, feasibility, multiplier signs), i.e. it is the
unique optimum. QPs that do not converge (infeasible, or cycling) are reported for a fallback.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_EPS_KKT = 1e-12  # regularisation of the active rows (dependent active constraints)
_TOL = 1e-10  # primal violation that activates a bound or a row


@dataclass(frozen=True)
class BatchQPResult:
    x: np.ndarray  # (N, n) solutions (meaningless where not converged)
    box: np.ndarray  # (N, n) int8 bound status: +1 upper, -1 lower, 0 free
    rows: np.ndarray  # (N, m) bool: inequality row active
    converged: np.ndarray  # (N,) bool
    iterations: int


def solve_active_set(
    P: np.ndarray,
    g: np.ndarray,
    G: np.ndarray,
    h: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    warm: tuple[np.ndarray, np.ndarray] | None = None,
    max_iter: int = 12,
) -> BatchQPResult:
    """Solve ``min 1/2 x'Px + g'x, Gx <= h, lb <= x <= ub`` for N QPs at once.

    Each iteration solves one fixed-size (N, n + m, n + m) KKT system: a variable at a bound has
    the row ``x_i = bound``, an inactive inequality the row ``lambda_j = 0``. ``warm`` = the
    (box, rows) statuses of a previous result (only changes the iteration count).
    """
    N, n = g.shape
    m = h.shape[1]
    box = np.zeros((N, n), dtype=np.int8) if warm is None else warm[0].copy()
    rows = np.zeros((N, m), dtype=bool) if warm is None else warm[1].copy()
    Gt = G.transpose(0, 2, 1)  # (N, n, m)
    eye_n, eye_m = np.eye(n), np.eye(m)
    K = np.empty((N, n + m, n + m))
    converged = np.zeros(N, dtype=bool)
    x = np.zeros((N, n))
    it = 0
    for it in range(1, max_iter + 1):
        fixed = (box != 0)[:, :, None]  # (N, n, 1)
        act = rows.astype(float)  # (N, m)
        K[:, :n, :n] = np.where(fixed, eye_n, P)
        K[:, :n, n:] = np.where(fixed, 0.0, Gt * act[:, None, :])
        K[:, n:, :n] = G * act[:, :, None]
        K[:, n:, n:] = eye_m * np.where(rows, -_EPS_KKT, 1.0)[:, None, :]
        bound = np.where(box > 0, ub, lb)
        rhs = np.concatenate([np.where(box != 0, bound, -g), h * act], axis=1)
        try:
            sol = np.linalg.solve(K, rhs[:, :, None])[:, :, 0]
        except np.linalg.LinAlgError:  # an exactly singular KKT: leave the batch to the fallback
            return BatchQPResult(x, box, rows, np.zeros(N, dtype=bool), it)
        x, lam = sol[:, :n], sol[:, n:]
        mu = -(np.einsum("nij,nj->ni", P, x) + g + np.einsum("nij,nj->ni", Gt, lam))
        mu = np.where(box != 0, mu, 0.0)  # box multipliers (+ upper, - lower)
        # a bound or row is released when its multiplier has the wrong sign, a free variable or
        # an inactive row is fixed when it is violated
        keep = ((box > 0) & (mu >= 0)) | ((box < 0) & (mu <= 0))
        new_box = np.where(
            keep, box, np.where(x > ub + _TOL, 1, np.where(x < lb - _TOL, -1, 0))
        ) * ((box == 0) | keep)
        Gx = np.einsum("nij,nj->ni", G, x)
        new_rows = np.where(rows, lam >= 0, Gx > h + _TOL)
        converged = (new_box == box).all(axis=1) & (new_rows == rows).all(axis=1)
        if converged.all():
            break
        box = np.where(converged[:, None], box, new_box).astype(np.int8)
        rows = np.where(converged[:, None], rows, new_rows)
    return BatchQPResult(x, box, rows, converged, it)


__all__ = ["BatchQPResult", "solve_active_set"]
