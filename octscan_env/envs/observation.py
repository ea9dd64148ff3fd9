"""Observation assembly: the feature layout (keys, bounds) and the Dict built each step."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from octscan_env.config import EnvConfig
from octscan_env.envs.task import PathTask
from octscan_env.perception.base import Features

PX_LOW, PX_HIGH = -2000.0, 3000.0  # [px] bounds of pixel features (the probe may leave the image)
GAP_CAP = 10.0  # [mm] |oct_gap| bound; a gap beyond it (or no tissue seen) reads GAP_CAP


class FeatureObservation:
    """The float32 feature keys of every sensing mode, as one flat vector sliced by key."""

    def __init__(self, cfg: EnvConfig) -> None:
        rob = cfg.robot
        k = cfg.task.preview
        self.preview = k
        q_min, q_max = np.asarray(rob.q_min), np.asarray(rob.q_max)
        qspan = q_max - q_min
        dq = np.asarray(rob.dq_max)
        px = (np.full(2, PX_LOW), np.full(2, PX_HIGH))
        parts: list[tuple[str, np.ndarray, np.ndarray]] = [
            ("q", q_min - 0.1 * qspan, q_max + 0.1 * qspan),
            ("q_cmd", q_min, q_max),
            ("probe_px", *px),
            ("target_px", *px),
            ("tip_px", *px),
            ("probe_dir", -np.ones(3), np.ones(3)),
            ("normal", -np.ones(3), np.ones(3)),
            ("contact", np.zeros(3), np.ones(3)),
            ("camera_mm", q_min[3:5] - 0.1 * qspan[3:5], q_max[3:5] + 0.1 * qspan[3:5]),
            ("path_preview", np.full(2 * k, PX_LOW), np.full(2 * k, PX_HIGH)),
            ("prev_action", -dq, dq),
            ("progress", np.zeros(1), np.ones(1)),
            ("oct_gap", np.full(1, -GAP_CAP), np.full(1, GAP_CAP)),  # [mm] estimated d_OCT
            ("detected", np.zeros(1), np.ones(1)),  # 1: the probe was detected this step
        ]
        self.layout: dict[str, slice] = {}
        i = 0
        for name, lo, _ in parts:
            self.layout[name] = slice(i, i + len(lo))
            i += len(lo)
        self.low = np.concatenate([p[1] for p in parts]).astype(np.float32)  # (F,)
        self.high = np.concatenate([p[2] for p in parts]).astype(np.float32)  # (F,)
        self._items = list(self.layout.items())
        self._low64, self._high64 = self.low.astype(float), self.high.astype(float)  # (F,)

    def spaces(self) -> dict[str, spaces.Box]:
        return {
            k: spaces.Box(self.low[s], self.high[s], dtype=np.float32)
            for k, s in self.layout.items()
        }

    def build(
        self, f: Features, q_cmd: np.ndarray, task: PathTask, prev_action: np.ndarray
    ) -> dict[str, np.ndarray]:
        onehot = [0.0, 0.0, 0.0]
        onehot[int(f.contact)] = 1.0
        i = task.index
        progress = 1.0 if task.finished else i / max(1, task.n - 1)
        q = f.q.tolist()
        # one list of floats, one float64 array (a float32 one from floats is slower), clipped
        flat = np.array(
            q
            + q_cmd.tolist()
            + f.probe_px.tolist()
            + task.target_rows[i]
            + f.tip_px.tolist()
            + f.probe_dir.tolist()
            + f.normal.tolist()
            + onehot
            + q[3:5]
            + task.preview_rows(self.preview)[i]
            + prev_action.tolist()
            + [progress, min(f.gap, GAP_CAP), 1.0 if f.detected else 0.0],
        )  # (F,)
        np.maximum(flat, self._low64, out=flat)
        np.minimum(flat, self._high64, out=flat)
        flat = flat.astype(np.float32)
        return {k: flat[sl] for k, sl in self._items}
