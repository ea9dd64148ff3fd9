"""The QP visual servo for a batched env: N QPs built with array code, solved in one call.

Same problem as :meth:`baselines.servo.QPVisualServo.build_problem` (eqs 6-20: orientation,
image, depth, camera and regularisation objectives, visibility constraint, actuator bounds),
assembled for the whole batch, then solved with proxsuite's ``BatchQP`` + ``solve_in_parallel``
(same dense ProxQP settings as :class:`baselines.qp.ProxQPSolver`, one warm-started QP per env).
The single servo's recoveries are kept per env: a cold retry with proxsuite's default proximal
step, then the relaxed visibility constraint, then no motion. The safety layer of
:mod:`baselines.safety` is not batched: this is the paper's servo (``ServoConfig.safety=False``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import proxsuite

from baselines.batched_qp import solve_active_set
from baselines.servo import ServoConfig, check_finite, check_observation
from octscan_env.config import CameraConfig, RobotConfig
from octscan_env.errors import ConfigError, ObservationError
from octscan_env.sim.batch_kinematics import BatchKinematics

_PQ = proxsuite.proxqp
_SOLVED = _PQ.QPSolverOutput.PROXQP_SOLVED
_N_VAR, _N_VIS = 5, 4  # dq (5); visibility rows (4)
# BatchQP's QPs have no box block (init_qp_in_place(dim, n_eq, n_in); inserted box QPs stall
# in solve_in_parallel with proxsuite 0.8), so the actuator bounds are 5 more inequality rows
_N_IN = _N_VIS + _N_VAR


class BatchedQPServo:
    """``predict(batched_obs) -> (N, 5)`` actions of N independent QP servos."""

    def __init__(
        self,
        num_envs: int,
        robot: RobotConfig,
        camera: CameraConfig,
        config: ServoConfig | None = None,
        num_threads: int | None = None,
        solver: str = "proxqp",
    ) -> None:
        if solver not in ("proxqp", "active_set"):
            raise ConfigError(f"solver must be 'proxqp' or 'active_set', got {solver!r}")
        self.solver = solver
        self.config = cfg = config or ServoConfig.paper()
        if cfg.safety:
            raise ConfigError(
                "the batched servo is the paper's servo: pass safety=False (ServoConfig.paper())"
            )
        self.num_envs = num_envs
        self.bkin = BatchKinematics(robot, camera)
        self.rect = camera.visibility_rect
        self.q_min = np.asarray(robot.q_min, dtype=float)
        self.q_max = np.asarray(robot.q_max, dtype=float)
        self.dq_max = np.asarray(robot.dq_max, dtype=float)
        # one thread by default: on the shared 2-core machine 2 OpenMP threads measured 2x slower
        self.num_threads = num_threads or 1
        # ProxQPSolver's tolerance and proximal step; the paper's servo (the only one batched)
        # needs <= 11 outer iterations (ProxQPSolver's 50 x 50 caps and DAQP finish are for the
        # safety layer's stalls), so the looser bound and the cold retry below never bind
        self.eps_abs, self.rho, self.max_iter = 1e-9, 1e-8, 500
        self._eta = np.asarray(cfg.eta, dtype=float)
        self._batch = _PQ.dense.BatchQP(num_envs)
        self._qps = [self._new_qp() for _ in range(num_envs)]
        self._fresh = np.ones(num_envs, dtype=bool)  # (N,) init (cold) instead of update
        self._box = np.zeros((num_envs, _N_VAR), dtype=np.int8)  # active-set warm start
        self._rows = np.zeros((num_envs, _N_VIS), dtype=bool)
        self.mode = np.array(["positioning"] * num_envs, dtype=object)
        self.last_info: dict[str, np.ndarray] = {}

    def _new_qp(self) -> Any:
        qp = self._batch.init_qp_in_place(_N_VAR, 0, _N_IN)
        qp.settings.eps_abs = self.eps_abs
        qp.settings.eps_rel = 0.0
        qp.settings.verbose = False
        qp.settings.max_iter = self.max_iter
        qp.settings.initial_guess = _PQ.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        return qp

    def reset(self, mask: np.ndarray | None = None) -> None:
        """New episodes (all, or the envs in ``mask``): no warm start carries over."""
        m = np.ones(self.num_envs, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        self._fresh |= m
        self._box[m] = 0
        self._rows[m] = False
        self.mode[m] = "positioning"

    # ------------------------------------------------------------------ the QPs
    def build_problems(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """All N problems of eq (6): P (N, 5, 5), g (N, 5), C (N, 4, 5), u (N, 4), bounds, estimates."""
        c = self.config
        q = np.asarray(obs["q"], dtype=float)
        q_cmd = np.asarray(obs["q_cmd"], dtype=float)
        N = len(q)
        pose = self.bkin.instrument_pose(q[:, :3])
        assert pose.J_ins is not None and pose.J_d is not None
        n = pose.direction
        m = np.asarray(obs["normal"], dtype=float)
        m = m / np.linalg.norm(m, axis=1, keepdims=True)
        t_c0 = pose.tip.copy()
        t_c0[:, :2] += q[:, 3:5]
        J_r = np.zeros((N, 3, 5))
        J_r[:, :, :3] = pose.J_ins
        J_r[:, 0, 3] = J_r[:, 1, 4] = 1.0  # [J_ins E], eq (3)
        J = self.bkin.interaction_matrix(t_c0) @ J_r  # (N, 2, 5)
        J_m_ins = self.bkin.interaction_matrix(pose.tip) @ pose.J_ins  # (N, 2, 3)
        e = np.asarray(obs["probe_px"], dtype=float) - np.asarray(obs["target_px"], dtype=float)
        contact = np.asarray(obs["contact"], dtype=float)  # (N, 3) one-hot
        bad = ~(((contact == 0.0) | (contact == 1.0)).all(axis=1) & (contact.sum(axis=1) == 1.0))
        if bad.any():  # argmax reads a NaN or all-zero row as state I: full approach
            i = int(np.flatnonzero(bad)[0])
            raise ObservationError(
                f"observation['contact'][{i}] must be one-hot over the contact states I, II, III "
                f"(one 1, two 0), got {contact[i].tolist()}; pass the env's observation unchanged"
            )
        state = np.argmax(contact, axis=1)
        eta = self._eta[state]
        nm = np.einsum("ni,ni->n", n, m)
        row_o = np.zeros((N, 5))
        row_o[:, :2] = np.einsum("ni,nij->nj", m, pose.J_d)  # m' J_da, eq (10)
        row_d = np.einsum("ni,nij->nj", m, J_r)  # m' J_r, eq (16)
        H, g = self._objectives(row_o, nm, J, e, row_d, eta, q)
        A_c = np.zeros((N, 2, 5))
        A_c[:, :, :3] = J_m_ins
        s_m = np.asarray(obs["tip_px"], dtype=float)
        S_l = (np.array(self.rect[:2]) - s_m) / c.horizon
        S_u = (np.array(self.rect[2:]) - s_m) / c.horizon
        lb = np.maximum(-self.dq_max, self.q_min - q_cmd)
        ub = np.maximum(np.minimum(self.dq_max, self.q_max - q_cmd), lb)
        eye = np.broadcast_to(np.eye(_N_VAR), (N, _N_VAR, _N_VAR))
        return {
            "P": 0.5 * (H + H.transpose(0, 2, 1)),
            "g": g,
            "C": np.concatenate([A_c, -A_c, eye], axis=1),  # (N, 9, 5) visibility, bounds
            "l": np.concatenate([np.full((N, _N_VIS), -1e20), lb], axis=1),  # (N, 9)
            "u": np.concatenate([S_u, -S_l, ub], axis=1),  # (N, 9)
            "lb": lb,
            "ub": ub,
            "e_o": np.abs(nm),
            "e_i": np.hypot(e[:, 0], e[:, 1]),
            "contact": state,
            "eta": eta,
        }

    def _objectives(
        self,
        row_o: np.ndarray,
        nm: np.ndarray,
        J: np.ndarray,
        e: np.ndarray,
        row_d: np.ndarray,
        eta: np.ndarray,
        q: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Weighted sum (eq 6) of the orientation, image, depth, camera, regularisation terms."""
        c = self.config
        N = len(q)
        H_cam = np.zeros((5, 5))
        H_cam[3, 3] = H_cam[4, 4] = 1.0
        c_cam = np.zeros((N, 5))
        c_cam[:, 3:5] = q[:, 3:5]
        H = (
            c.chi_o * (row_o[:, :, None] * row_o[:, None, :])
            + c.chi_i * (J.transpose(0, 2, 1) @ J)
            + c.chi_d * (row_d[:, :, None] * row_d[:, None, :])
            + c.chi_c * H_cam
            + c.chi_a * np.eye(5)
        )
        g = (
            c.chi_o * (row_o * nm[:, None])
            + c.chi_i * np.einsum("nji,nj->ni", J, e)
            + c.chi_d * (row_d * eta[:, None])
            + c.chi_c * c_cam
        )
        return H, g

    def _init(self, i: int, p: dict[str, np.ndarray], u: np.ndarray, rho: float | None) -> None:
        self._qps[i].init(p["P"][i], p["g"][i], None, None, p["C"][i], p["l"][i], u[i], rho=rho)

    def _solve_one(self, i: int, p: dict[str, np.ndarray], u: np.ndarray) -> bool:
        """Fresh QP for env i (fast proximal step, then proxsuite's default); True if solved."""
        qp = self._qps[i]
        for rho in (self.rho, None):
            self._init(i, p, u, rho)
            qp.solve()
            if qp.results.info.status == _SOLVED:
                return True
        return False

    def solve(self, p: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Actions (N, 5), relaxed (N,) and failed (N,) flags for the problems ``p``."""
        if self.solver == "active_set":
            return self._solve_active_set(p)
        return self._solve_proxqp(p)

    def _solve_active_set(
        self, p: dict[str, np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact KKT solutions (:func:`solve_active_set`); ProxQP for the QPs it leaves."""
        G, h = p["C"][:, :_N_VIS], p["u"][:, :_N_VIS]
        r = solve_active_set(p["P"], p["g"], G, h, p["lb"], p["ub"], (self._box, self._rows))
        self._box = np.where(r.converged[:, None], r.box, 0).astype(np.int8)
        self._rows = r.converged[:, None] & r.rows
        x, ok = r.x.copy(), r.converged.copy()
        relaxed = np.zeros(self.num_envs, dtype=bool)
        u = p["u"]
        for i in np.flatnonzero(~ok):  # cycling or infeasible: the single servo's path
            self._fresh[i] = True
            ok[i] = self._solve_one(i, p, u)
            if not ok[i]:
                relaxed[i] = True
                relax = u.copy()
                relax[:, :_N_VIS] = np.maximum(u[:, :_N_VIS], 0.0)
                ok[i] = self._solve_one(i, p, relax)
            x[i] = self._qps[i].results.x
        dq = np.where(ok[:, None], np.clip(x, p["lb"], p["ub"]), 0.0)
        return dq, relaxed, ~ok

    def _solve_proxqp(self, p: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All QPs with proxsuite's BatchQP + solve_in_parallel (warm-started, as the single servo)."""
        N = self.num_envs
        u = p["u"]
        for i in range(N):
            if self._fresh[i]:
                self._init(i, p, u, self.rho)
            else:
                self._qps[i].update(
                    H=p["P"][i], g=p["g"][i], C=p["C"][i], l=p["l"][i], u=u[i],
                    update_preconditioner=False,
                )  # fmt: skip
        self._fresh[:] = False
        _PQ.dense.solve_in_parallel(self._batch, num_threads=self.num_threads)
        ok = np.array([qp.results.info.status == _SOLVED for qp in self._qps])
        relaxed = np.zeros(N, dtype=bool)
        for i in np.flatnonzero(~ok):  # rare: the single servo's recoveries, env by env
            self._fresh[i] = True  # as ProxQPSolver: re-initialise after a retry
            self._init(i, p, u, None)
            self._qps[i].solve()
            if self._qps[i].results.info.status == _SOLVED:
                ok[i] = True
                continue
            relaxed[i] = True
            relax = u.copy()
            relax[:, :_N_VIS] = np.maximum(u[:, :_N_VIS], 0.0)
            ok[i] = self._solve_one(i, p, relax)
        x = np.array([qp.results.x for qp in self._qps])  # (N, 5)
        dq = np.where(ok[:, None], np.clip(x, p["lb"], p["ub"]), 0.0)
        return dq, relaxed, ~ok

    # ------------------------------------------------------------------ SB3 protocol
    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Actions (N, 5) float32 for batched observations; ``episode_start`` resets those envs."""
        check_observation(observation)  # once per batch: shapes, keys, one batch shape
        n = np.asarray(observation["q"]).shape
        if len(n) != 2 or n[0] != self.num_envs:
            raise ObservationError(
                f"the batched servo of {self.num_envs} envs takes observations of shape "
                f"({self.num_envs}, ...), got q of shape {n}"
            )
        if episode_start is not None:
            es = np.asarray(episode_start)
            if es.shape != (self.num_envs,) or es.dtype.kind not in "biu":
                raise ObservationError(
                    f"episode_start must be {self.num_envs} booleans, got {episode_start!r}"
                )
            self.reset(es.astype(bool))
        try:
            p = self.build_problems(observation)
        except (KeyError, IndexError, TypeError, ValueError):
            check_finite(observation)  # a clear message when the input is the cause
            raise
        dq, relaxed, failed = self.solve(p)
        if np.any(failed) or not np.isfinite(dq).all():  # a NaN or inf input fails its row
            try:
                check_finite(observation)
            except ObservationError:
                bad = failed | ~np.isfinite(dq).all(axis=1)
                self.reset(bad)
                for i in np.flatnonzero(bad):  # the NaN solve's results: no warm start from them
                    self._qps[i].cleanup()
                raise
        c = self.config
        gate = (p["e_o"] < c.e_o_threshold) & (p["e_i"] < c.e_i_threshold) & (p["contact"] == 2)
        self.mode = np.where(gate, "tracking", "positioning").astype(object)
        self.last_info = {
            "e_o": p["e_o"],
            "e_i": p["e_i"],
            "contact": p["contact"],
            "eta": p["eta"],
            "visibility_relaxed": relaxed,
            "solver_failed": failed,
            "mode": self.mode,
        }
        return dq.astype(np.float32), state


__all__ = ["BatchedQPServo"]
