"""The path task of :class:`octscan_env.task.PathTask` for N envs at once (per-env indices)."""

from __future__ import annotations

import numpy as np

from octscan_env.envs.task import PathTask
from octscan_env.sim.batch_sim import norm2


class BatchTask:
    """Shared targets of one :class:`PathTask`, per-env index, schedule and coverage arrays."""

    def __init__(self, task: PathTask, num_envs: int) -> None:
        self.cfg = task.cfg
        self.gated = task.cfg.schedule == "gated"
        self.targets = task.targets  # (T, 3) t_d
        self.normals = task.normals  # (T, 3) m
        self.target_px = task.target_px  # (T, 2)
        self.n = task.n
        # (T, 8) targets, normals and target pixels side by side: one gather per step
        self.rows = np.concatenate([self.targets, self.normals, self.target_px], axis=1)
        N = num_envs
        self.index = np.zeros(N, dtype=np.int64)  # target the next step aims at
        self.steps = np.zeros(N, dtype=np.int64)
        self.finished = np.zeros(N, dtype=bool)
        self.started = np.zeros(N, dtype=bool)
        self.covered = np.zeros((N, self.n), dtype=bool)
        self.n_covered = np.zeros(N, dtype=np.int64)
        self._row_start = np.arange(N) * self.n  # (N,) first cell of each env's table row

    def reset(self, idx: np.ndarray) -> None:
        self.index[idx] = 0
        self.steps[idx] = 0
        self.finished[idx] = False
        self.started[idx] = False
        self.covered[idx] = False
        self.n_covered[idx] = 0

    def positioning(self) -> np.ndarray:
        """(N,) positioning phase (timed: first steps; gated: before the first gate)."""
        if self.gated:
            return ~self.started
        return self.steps < self.cfg.positioning_steps

    def targets_of(self, index: np.ndarray) -> np.ndarray:
        """(N, 8) rows of :attr:`rows` (t_d, m, target pixel) of the targets ``index``."""
        return self.rows.take(index, axis=0)

    def errors(
        self, tip: np.ndarray, n: np.ndarray, px: np.ndarray, index: np.ndarray, rows: np.ndarray
    ) -> dict[str, np.ndarray]:
        """Errors (N,) of the true tip (N, 3), direction n and tip pixel px (N, 2) vs ``index``
        (``rows`` its :meth:`targets_of`)."""
        td, m, pd = rows[:, 0:3], rows[:, 3:6], rows[:, 6:8]
        dx, dy, dz = tip[:, 0] - td[:, 0], tip[:, 1] - td[:, 1], tip[:, 2] - td[:, 2]
        depth = dx * m[:, 0] + dy * m[:, 1] + dz * m[:, 2]
        return {
            "orientation": np.abs(n[:, 0] * m[:, 0] + n[:, 1] * m[:, 1] + n[:, 2] * m[:, 2]),
            "image_px": norm2(px[:, 0] - pd[:, 0], px[:, 1] - pd[:, 1]),
            "depth_mm": np.abs(depth),
            "depth_signed_mm": depth,
            "position_mm": np.sqrt(dx * dx + dy * dy + dz * dz),
        }

    def record(
        self, index: np.ndarray, pos: np.ndarray, contact: np.ndarray, tracking: np.ndarray
    ) -> None:
        """Coverage (as :meth:`PathTask.record`); ``tracking`` (N,) bool."""
        flat = self._row_start + index  # (N,) cells of the (N, T) table, one per env
        covered_all = self.covered.reshape(-1)  # view
        covered = covered_all.take(flat)
        new = tracking & ~covered & (pos <= self.cfg.coverage_tol) & (contact != 0)
        if new.any():
            covered_all.put(flat[new], True)
        self.n_covered += new

    def advance(self, gate: np.ndarray, live: np.ndarray | None = None) -> np.ndarray:
        """Move the targets after a step of the ``live`` envs (N,) bool (default all); (N,)
        bool of the envs that advanced."""
        if live is None:
            self.steps += 1
            go = gate if self.gated else self.steps > self.cfg.positioning_steps
        else:
            self.steps += live
            go = (gate if self.gated else self.steps > self.cfg.positioning_steps) & live
        self.started |= go
        at_end = self.index >= self.n - 1
        self.finished |= go & at_end
        self.index += go & ~at_end
        return go

    @property
    def coverage(self) -> np.ndarray:
        return self.n_covered / self.n


__all__ = ["BatchTask"]
