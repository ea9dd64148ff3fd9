"""The paper's QP (eqs 6-20) as pure functions, and warm-started solver objects.

Each objective returns ``(H, c)`` (cost ``1/2 x'Hx + c'x``), each limit returns ``(G, h)``
(``G x <= h``) or box bounds ``(lb, ub)``; :func:`assemble_qp` builds a ``qpsolvers.Problem``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

import numpy as np

from octscan_env.errors import ConfigError
from octscan_env.qpsolvers_import import import_qpsolvers

qpsolvers = import_qpsolvers()  # without jax's ~2 s import when its jaxopt backend cannot load

Objective = tuple[np.ndarray, np.ndarray]  # (H (5, 5), c (5,))
Inequality = tuple[np.ndarray, np.ndarray]  # (G (m, 5), h (m,))

_ZERO33 = np.zeros((3, 3))


# --------------------------------------------------------------------------- objectives
def orientation_objective(
    n: np.ndarray, m: np.ndarray, J_d: np.ndarray, tilt: float = 0.0
) -> Objective:
    """Eq (10): M_o = J_da' m m' J_da, c_o = J_da' m (n'm), with J_da = [J_d 0]; a ``tilt``
    (our safety layer: the feasibility sweep's body lift) makes the target n'm = tilt."""
    row = np.concatenate([m @ J_d, np.zeros(3)])  # (5,) m' J_da
    return np.outer(row, row), row * (float(n @ m) - tilt)  # x - 0.0 is x, bit for bit


def image_objective(J: np.ndarray, e_px: np.ndarray) -> Objective:
    """Eq (12): M_i = J'J, c_i = J'(p_i - p_i,d)."""
    return J.T @ J, J.T @ e_px


def depth_objective(J_r: np.ndarray, m: np.ndarray, eta: float) -> Objective:
    """Eq (16): M_d = J_r' m m' J_r, c_d = J_r' m eta."""
    row = m @ J_r  # (5,)
    return np.outer(row, row), row * eta


def camera_objective(camera_xy: np.ndarray) -> Objective:
    """Eq (17): M_c = diag(0, 0, 0, 1, 1), c_c = [0, 0, 0, t_ck']."""
    H = np.zeros((5, 5))
    H[3, 3] = H[4, 4] = 1.0
    return H, np.array([0.0, 0.0, 0.0, camera_xy[0], camera_xy[1]])


def regularization_objective() -> Objective:
    """M_a = I (makes M positive definite)."""
    return np.eye(5), np.zeros(5)


# --------------------------------------------------------------------------- limits
def visibility_constraint(
    J_m_ins: np.ndarray, s_m: np.ndarray, rect: Sequence[float], horizon: float
) -> Inequality:
    """Eq (20): S_l / N <= A_c dq <= S_u / N with A_c = [J_m,ins 0], as (G, h)."""
    A_c = np.hstack([J_m_ins, np.zeros((2, 2))])  # (2, 5)
    s_min = np.array([rect[0], rect[1]])
    s_max = np.array([rect[2], rect[3]])
    S_l, S_u = (s_min - s_m) / horizon, (s_max - s_m) / horizon
    return np.vstack([A_c, -A_c]), np.concatenate([S_u, -S_l])


# (31, 5) every non-empty subset of the 5 joints as a 0/1 row
_SUBSETS = np.array([[(k >> j) & 1 for j in range(5)] for k in range(1, 32)], dtype=float)


def indentation_constraint(
    a: np.ndarray, pending: np.ndarray, allowance: float, subsets: np.ndarray | None = None
) -> Inequality:
    """Robust bound on the motion into the tissue in one step (our addition to the paper's QP).

    ``a = m' J_r`` (5,) is the rate of the signed distance to the tissue per joint, ``pending``
    (5,) commanded joint motion that may still be realised. A joint's true increment lies anywhere
    between 0 and ``pending_j + dq_j`` (through a play operator ``pending = 0``: the step lies
    between 0 and ``dq_j``), so the worst-case motion into
    the tissue is ``sum_j max(0, -a_j (pending_j + dq_j))``; keeping it ``<= allowance`` is the
    31 linear rows ``-sum_{j in S} a_j (pending_j + dq_j) <= allowance`` over the joint subsets S
    (or only the rows of ``subsets`` (k, 5), 0/1: cutting planes, see ``QPVisualServo``).
    """
    S = _SUBSETS if subsets is None else np.asarray(subsets, dtype=float)  # (k, 5)
    G = -S * a  # (k, 5)
    h = allowance + S @ (a * pending)  # (k,)
    return G, h


def worst_case_inward(a: np.ndarray, pending: np.ndarray, dq: np.ndarray) -> float:
    """``sum_j max(0, -a_j (pending_j + dq_j))`` [mm]: what :func:`indentation_constraint` bounds."""
    return float(np.maximum(0.0, -a * (pending + dq)).sum())


def assemble_qp(
    objectives: Sequence[tuple[float, Objective]],
    inequalities: Sequence[Inequality] = (),
    bounds: tuple[np.ndarray, np.ndarray] | None = None,
) -> qpsolvers.Problem:
    """Weighted sum of objectives (eq 6) with inequalities (eq 7) and bounds (eq 8)."""
    H = sum(w * o[0] for w, o in objectives)
    c = sum(w * o[1] for w, o in objectives)
    G = np.vstack([g for g, _ in inequalities]) if inequalities else None
    h = np.concatenate([hh for _, hh in inequalities]) if inequalities else None
    lb, ub = bounds if bounds is not None else (None, None)
    return qpsolvers.Problem(
        P=0.5 * (H + H.T), q=np.asarray(c, dtype=float), G=G, h=h, lb=lb, ub=ub
    )


# --------------------------------------------------------------------------- fast problem
class ServoProblem(qpsolvers.Problem):
    """A ``qpsolvers.Problem`` built without its per-call shape checks (the servo's arrays are
    dense and flat by construction, see :mod:`baselines.servo_qp`) from DAQP's stacked bounds
    ``(bupper, blower)`` (box first, then ``G x <= h``): ``lb``, ``ub`` and ``h`` are views of
    them (solvers only read them); the box also as floats."""

    def __init__(  # no super().__init__: its checks are what this skips
        self,
        P: np.ndarray,
        q: np.ndarray,
        G: np.ndarray,
        box: tuple[list[float], list[float]],
        stacked: tuple[np.ndarray, np.ndarray],
    ) -> None:
        self.P, self.q, self.G = P, q, G
        self.A, self.b = None, None
        self.box = box  # (lb, ub) as lists of floats
        self.stacked = stacked  # (n + m,) each: DAQP's bupper, blower

    @property
    def lb(self) -> np.ndarray:  # type: ignore[override]
        return self.stacked[1][: len(self.box[0])]

    @property
    def ub(self) -> np.ndarray:  # type: ignore[override]
        return self.stacked[0][: len(self.box[0])]

    @property
    def h(self) -> np.ndarray:  # type: ignore[override]
        return self.stacked[0][len(self.box[0]) :]


def clip_box(x: np.ndarray, box: tuple[list[float], list[float]]) -> list[float]:
    """``np.clip(x, lb, ub)`` on floats (numpy's comparisons: the same values, signed zeros
    included)."""
    out = []
    for v, lo, hi in zip(x.tolist(), *box, strict=True):
        v = v if v > lo else lo
        out.append(v if v < hi else hi)
    return out


# --------------------------------------------------------------------------- solvers
class QPResult:
    """A solve: ``x`` (n,), None when the solver failed, and its ``qpsolvers.Solution``
    (multipliers; built on first access when the solver gave a builder)."""

    __slots__ = ("_make", "_solution", "x")

    def __init__(
        self,
        x: np.ndarray | None,
        solution: qpsolvers.Solution | None = None,
        make: Callable[[], qpsolvers.Solution] | None = None,
    ) -> None:
        self.x = x
        self._solution = solution
        self._make = make

    @property
    def solution(self) -> qpsolvers.Solution:
        if self._solution is None:
            assert self._make is not None
            self._solution = self._make()
        return self._solution


class ProxQPSolver:
    """proxsuite's dense ProxQP, built once and warm-started from the previous solution."""

    name = "proxqp"

    def __init__(
        self, eps_abs: float = 1e-9, rho: float = 1e-8, max_iter: int = 50, max_iter_in: int = 50
    ) -> None:
        import proxsuite

        self._proxsuite = proxsuite
        self.eps_abs = eps_abs
        # proximal step: the default (1e-6) equals chi_a and stalls on the servo's ill-conditioned M
        # (eigenvalues 1e-6 .. 1e4): 1e-8 cuts the median solve from ~220 to ~20 us, same solution
        self.rho = rho
        # bounded latency (outer and inner iterations; a miss goes to DAQP, see solve): the
        # servo's solves take <= 26 outer and <= 40 inner iterations in all (OCTScan-v0 and
        # OCTScanBacklash-v0, both servos); with the safety layer's rows and a noisy normal
        # (psi = 84) stalls ran 500 x ~40 inner iterations, up to 0.7 s for one solve
        self.max_iter = max_iter
        self.max_iter_in = max_iter_in
        self._qp = None
        self._fallback: DAQPSolver | QpsolversSolver | None = None  # on a stall (see solve)
        self._shape: tuple[int, int] | None = None
        self._lower: dict[int, np.ndarray] = {}  # m -> (m,) the -inf lower bounds of G x <= h

    def _init(
        self, n: int, m: int, box: bool, problem: qpsolvers.Problem, rho: float | None
    ) -> None:
        ps = self._proxsuite
        qp = ps.proxqp.dense.QP(n, 0, m, box)
        qp.settings.eps_abs = self.eps_abs
        qp.settings.eps_rel = 0.0
        qp.settings.verbose = False
        qp.settings.max_iter = self.max_iter
        qp.settings.max_iter_in = self.max_iter_in
        # set before init: switching to warm start after init segfaults on the first solve
        qp.settings.initial_guess = ps.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        lo = self._lo(m)
        qp.init(
            problem.P,
            problem.q,
            None,
            None,
            problem.G if m else None,
            lo,
            problem.h,
            problem.lb,
            problem.ub,
            rho=rho,
        )
        self._qp, self._shape = qp, (n, m)

    def _lo(self, m: int) -> np.ndarray | None:
        if not m:
            return None
        lo = self._lower.get(m)
        if lo is None:
            lo = self._lower[m] = np.full(m, -1e20)
        return lo

    def solve(self, problem: qpsolvers.Problem) -> QPResult:
        ps = self._proxsuite
        n = len(problem.q)
        m = 0 if problem.G is None else problem.G.shape[0]
        box = problem.lb is not None
        solved = ps.proxqp.QPSolverOutput.PROXQP_SOLVED
        if self._qp is None or self._shape != (n, m):
            self._init(n, m, box, problem, self.rho)
        else:
            lo = self._lo(m)
            self._qp.update(
                H=problem.P,
                g=problem.q,
                C=problem.G if m else None,
                l=lo,
                u=problem.h,
                l_box=problem.lb,
                u_box=problem.ub,
                update_preconditioner=False,
            )
        self._qp.solve()
        if self._qp.results.info.status != solved:
            # a stall of the proximal method (the safety layer's many rows, noisy normals): the
            # active-set DAQP solves the same strictly convex QP exactly in ~0.1 ms, where a cold
            # ProxQP retry took up to seconds; the next problem re-initialises ProxQP (its warm
            # start would be the stalled iterate)
            self._shape = None
            if self._fallback is None:
                self._fallback = make_solver("daqp")
            return self._fallback.solve(problem)
        res = self._qp.results
        sol = qpsolvers.Solution(problem)
        ok = res.info.status == solved
        sol.found = bool(ok)
        sol.x = res.x.copy()
        sol.z = res.z[:m].copy()  # inequality multipliers first,
        sol.z_box = res.z[m : m + n].copy() if box else None  # then the box ones
        sol.y = np.empty(0)
        return QPResult(sol.x if ok else None, sol)


class QpsolversSolver:
    """Any solver available through qpsolvers (daqp, quadprog, proxqp...), given the last x as initvals."""

    def __init__(self, name: str) -> None:
        if name not in qpsolvers.available_solvers:
            raise ConfigError(
                f"QP solver {name!r} is not installed; available: {qpsolvers.available_solvers}"
            )
        self.name = name
        self._last: np.ndarray | None = None

    def solve(self, problem: qpsolvers.Problem) -> QPResult:
        kwargs = (
            {"initvals": self._last}
            if self.name not in ("daqp", "quadprog") and self._last is not None
            else {}
        )
        sol = qpsolvers.solve_problem(problem, solver=self.name, **kwargs)
        ok = bool(sol.found) and sol.x is not None and np.all(np.isfinite(sol.x))
        if ok:
            self._last = sol.x
        return QPResult(sol.x if ok else None, sol)


class DAQPSolver:
    """DAQP called directly with the arrays qpsolvers' daqp interface builds (the same solution
    bit for bit, without its per-call checks); cold-started like it (DAQP ignores initvals)."""

    name = "daqp"

    def __init__(self) -> None:
        import daqp

        self._daqp = daqp
        self._fallback = QpsolversSolver("daqp")

    def solve(self, problem: qpsolvers.Problem) -> QPResult:
        P, G = problem.P, problem.G
        stacked = getattr(problem, "stacked", None)
        if stacked is not None:  # a ServoProblem: a full box, then G x <= h
            bupper, blower = stacked
            ms, mineq = P.shape[0], G.shape[0]
        else:
            h, lb, ub = problem.h, problem.lb, problem.ub
            dense = all(isinstance(a, np.ndarray) for a in (P, G, h, lb, ub))
            if not dense or problem.A is not None:
                return self._fallback.solve(problem)
            ms, mineq = ub.size, G.shape[0]
            bupper = np.concatenate((ub, h))  # (ms + mineq,) box first, then G x <= h
            blower = np.empty(ms + mineq)
            blower[:ms] = lb
            blower[ms:] = -1e30
        sense = np.zeros(ms + mineq, dtype=np.intc)  # fresh: DAQP may write its active set
        x, obj, exitflag, info = self._daqp.solve(
            P, problem.q, G, bupper, blower, sense, primal_start=None
        )
        found = exitflag > 0
        ok = found and all(map(math.isfinite, x.tolist()))
        return QPResult(
            x if ok else None, make=partial(_daqp_solution, problem, found, x, obj, info, ms, mineq)
        )


def _daqp_solution(
    problem: qpsolvers.Problem,
    found: bool,
    x: np.ndarray,
    obj: float,
    info: dict[str, Any],
    ms: int,
    mineq: int,
) -> qpsolvers.Solution:
    """The ``qpsolvers.Solution`` qpsolvers' daqp interface returns for this solve."""
    sol = qpsolvers.Solution(problem)
    sol.found = found
    if found:
        lam = info["lam"]
        sol.x, sol.obj = x, obj
        sol.z_box, sol.z, sol.y = lam[:ms], lam[ms : ms + mineq], lam[ms + mineq :]
    return sol


SOLVERS = ("proxqp", "daqp", "quadprog")


def make_solver(name: str = "proxqp") -> ProxQPSolver | DAQPSolver | QpsolversSolver:
    """Solver object by name: ``proxqp`` (default, warm-started proxsuite), ``daqp``, ``quadprog``."""
    if name == "proxqp":
        return ProxQPSolver()
    if name == "daqp" and "daqp" in qpsolvers.available_solvers:
        return DAQPSolver()
    if name in ("daqp", "quadprog"):
        return QpsolversSolver(name)
    raise ConfigError(f"unknown QP solver {name!r}; choose one of {SOLVERS}")
