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
        # the observation's columns that depend on the target index only, cast once
        self.index_table = index_table(task.target_px, task.cfg.preview)  # (T, 2 + 2k + 1)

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

    def first_normals(self, idx: np.ndarray) -> np.ndarray:
        """(n, 3) normals m of the first targets of the envs ``idx``."""
        return self.normals[np.zeros(len(idx), dtype=np.int64)]

    def by_index(self) -> np.ndarray:
        """(N, 2 + 2k + 1) float32 observation columns of the current targets: target pixel,
        preview, progress (a one-target path: 1 once finished)."""
        out = self.index_table.take(self.index, axis=0)
        if self.n == 1:
            out[:, -1] = self.finished
        return out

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


def index_table(target_px: np.ndarray, k: int) -> np.ndarray:
    """(T, 2 + 2k + 1) float32: the target pixels (T, 2), the next ``k`` targets' pixels
    (clamped at the last one) and the progress i / (T - 1) (a finished path sits at its last
    target, where that is 1)."""
    T = len(target_px)
    ahead = np.minimum(np.arange(T)[:, None] + 1 + np.arange(k), T - 1)  # (T, k)
    preview = target_px[ahead].reshape(T, 2 * k)  # (T, 2k) [px]
    progress = (np.arange(T) / max(1, T - 1))[:, None]  # (T, 1)
    return np.concatenate([target_px, preview, progress], 1).astype(np.float32)


class SceneBatchTask(BatchTask):
    """:class:`BatchTask` with a path per env (random scenes): per-env target counts ``n``
    (N,) and (N, T_max, .) tables flattened to rows ``k T_max + i``, grown when a longer
    path comes (padded with each path's last target)."""

    def __init__(self, task: PathTask, num_envs: int) -> None:
        super().__init__(task, num_envs)
        N, T = num_envs, task.n
        self.n = np.full(N, T, dtype=np.int64)  # (N,) targets per env
        self.t_max = T
        self.rows = np.tile(self.rows, (N, 1))  # (N T, 8)
        self.index_table = np.tile(self.index_table, (N, 1))  # (N T, F)
        self.normals0 = np.tile(task.normals[0], (N, 1))  # (N, 3)
        del self.targets, self.normals, self.target_px  # one path's: read rows, targets_of

    def _grow(self, T: int) -> None:
        """Room for paths of T targets (T > t_max): re-pad every env's tables."""
        N, old = len(self.index), self.t_max

        def pad(a: np.ndarray) -> np.ndarray:
            a = a.reshape(N, old, -1)
            return np.concatenate([a, np.repeat(a[:, -1:], T - old, axis=1)], 1).reshape(N * T, -1)

        self.rows, self.index_table = pad(self.rows), pad(self.index_table)
        covered = np.zeros((N, T), dtype=bool)
        covered[:, :old] = self.covered
        self.covered, self.t_max = covered, T
        self._row_start = np.arange(N) * T

    def set_path(self, k: int, task: PathTask) -> None:
        """Env ``k``'s path (before its reset)."""
        T = task.n
        if T > self.t_max:
            self._grow(T)
        rows = np.concatenate([task.targets, task.normals, task.target_px], axis=1)  # (T, 8)
        table = index_table(task.target_px, self.cfg.preview)  # (T, F)
        lo, hi = k * self.t_max, (k + 1) * self.t_max
        self.rows[lo : lo + T], self.rows[lo + T : hi] = rows, rows[-1]
        self.index_table[lo : lo + T], self.index_table[lo + T : hi] = table, table[-1]
        self.n[k], self.normals0[k] = T, task.normals[0]

    def first_normals(self, idx: np.ndarray) -> np.ndarray:
        return self.normals0[idx]

    def by_index(self) -> np.ndarray:
        out = self.index_table.take(self._row_start + self.index, axis=0)
        one = self.n == 1
        if one.any():
            out[one, -1] = self.finished[one]
        return out

    def targets_of(self, index: np.ndarray) -> np.ndarray:
        return self.rows.take(self._row_start + index, axis=0)


__all__ = ["BatchTask", "SceneBatchTask", "index_table"]
