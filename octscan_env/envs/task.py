"""Path-tracking task: targets, schedules (timed / gated), errors, coverage and reward terms."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from octscan_env.config import RewardConfig, TaskConfig
from octscan_env.errors import UnreachableError
from octscan_env.sim.kinematics import Kinematics
from octscan_env.sim.oct import ContactState
from octscan_env.sim.simulator import SimState
from octscan_env.sim.tissue import Surface, shape_operator


def gate_open(
    e_o: float, e_i: float, contact: int, e_o_threshold: float, e_i_threshold: float
) -> bool:
    """Algorithm 1, line 14: advance when orientation and image errors are small and in contact."""
    return e_o < e_o_threshold and e_i < e_i_threshold and int(contact) == int(ContactState.CONTACT)


def check_targets_in_image(targets: np.ndarray, target_px: np.ndarray, camera: Any) -> None:
    """Every target (N, 3) lies in front of the camera and projects (N, 2) inside the image."""
    u, v = target_px[:, 0], target_px[:, 1]
    inside = (targets[:, 2] > 0) & (u >= 0) & (u <= camera.width) & (v >= 0) & (v <= camera.height)
    if not inside.all():
        bad = np.flatnonzero(~inside)
        raise UnreachableError(
            f"{bad.size} of {len(targets)} path samples project outside the {camera.width}x"
            f"{camera.height} px image (first: sample {bad[0]} at "
            f"({u[bad[0]]:.0f}, {v[bad[0]]:.0f}) px); shorten or move the path"
        )


class PathTask:
    """Holds the path, the current target index and the per-sample bookkeeping."""

    def __init__(
        self,
        cfg: TaskConfig,
        path: np.ndarray,
        surface: Surface,
        kin: Kinematics,
        r_sheath: float,
    ) -> None:
        self.cfg = cfg
        self.path = np.asarray(path, dtype=float)  # (N, 3) path points P on the surface
        self.normals = np.array([surface.normal_at(p) for p in self.path])  # (N, 3) m at each P
        self.targets = self.path + r_sheath * self.normals  # (N, 3) t_d = P + r m
        # (N, 3, 3) shape operator at each P (0 on a plane): the local tissue model of the
        # servo's body lift on a concave wall (baselines.servo, follow_tilt)
        self.shapes = np.array([shape_operator(surface, p) for p in self.path])
        # (N,) where the wall curves up toward the camera (none on a plane or a convex wall)
        self.concave = np.linalg.eigvalsh(self.shapes)[:, -1] > 1e-12
        self.any_concave = bool(self.concave.any())  # read by the servo every step
        self.any_curved = bool(np.abs(self.shapes).max() > 1e-12)  # a cylinder (either side)
        self.target_px = kin.project(self.targets)  # (N, 2) p_i,d in the virtual camera
        self.n = len(self.path)
        check_targets_in_image(self.targets, self.target_px, kin.camera)
        self.target_rows: list[list[float]] = self.target_px.tolist()  # per step, as floats
        self._target_xyz: list[list[float]] = self.targets.tolist()
        self._normal_xyz: list[list[float]] = self.normals.tolist()
        self._preview: dict[int, list[list[float]]] = {}
        self.reset()

    def preview_rows(self, k: int) -> list[list[float]]:
        """Per target index, the next ``k`` target pixels flattened (the last one repeated at the
        end of the path), as floats: the observation's ``path_preview`` (cached per ``k``)."""
        rows = self._preview.get(k)
        if rows is None:
            ahead = np.minimum(np.arange(self.n)[:, None] + 1 + np.arange(k), self.n - 1)  # (N, k)
            rows = self._preview[k] = self.target_px[ahead].reshape(self.n, 2 * k).tolist()
        return rows

    def reset(self) -> None:
        self.index = 0  # target the next step aims at
        self.steps = 0
        self.finished = False
        self.covered = np.zeros(self.n, dtype=bool)
        self._n_covered = 0
        self.started = False  # gated schedule: the gate has opened once

    @property
    def positioning(self) -> bool:
        """Positioning phase: the timed schedule's first steps, or the gated one before its first gate."""
        if self.cfg.schedule == "timed":
            return self.steps < self.cfg.positioning_steps
        return not self.started

    def errors(self, state: SimState, kin: Kinematics, index: int) -> dict[str, float]:
        """Errors of the true state against target ``index`` (SPEC §8)."""
        tdx, tdy, tdz = self._target_xyz[index]
        m0, m1, m2 = self._normal_xyz[index]
        x, y, z = state.tip.tolist()
        n0, n1, n2 = state.direction.tolist()
        cam = kin.camera
        u, v = cam.fx * x / z + cam.cx, cam.fy * y / z + cam.cy  # kin.project_point(tip)
        pd = self.target_rows[index]
        dx, dy, dz = x - tdx, y - tdy, z - tdz
        depth = dx * m0 + dy * m1 + dz * m2
        return {
            "orientation": abs(n0 * m0 + n1 * m1 + n2 * m2),
            "image_px": math.hypot(u - pd[0], v - pd[1]),
            "depth_mm": abs(depth),
            "depth_signed_mm": depth,
            "position_mm": math.sqrt(dx * dx + dy * dy + dz * dz),
            "gap_mm": state.gap,
            "indentation_mm": state.indentation,
            "shaft_penetration_mm": state.shaft_penetration,
            "commanded_penetration_mm": state.commanded_penetration,
        }

    def record(self, index: int, err: dict[str, float], contact: int, tracking: bool) -> None:
        """Coverage: a sample is scanned when the probe is within tolerance and sees the tissue."""
        if (
            tracking
            and not self.covered[index]
            and err["position_mm"] <= self.cfg.coverage_tol
            and int(contact) != int(ContactState.NONE)
        ):
            self.covered[index] = True
            self._n_covered += 1

    def advance(self, gate: bool) -> int:
        """Move the target after a step; returns how many samples were advanced (0 or 1)."""
        self.steps += 1
        if self.cfg.schedule == "timed":
            go = self.steps > self.cfg.positioning_steps
        else:
            go = gate
        if not go:
            return 0
        self.started = True
        if self.index >= self.n - 1:
            self.finished = True
            return 1
        self.index += 1
        return 1

    @property
    def coverage(self) -> float:
        return self._n_covered / self.n


def reward_terms(
    err: dict[str, float],
    advanced: int,
    violation: bool,
    dq: np.ndarray,
    dq_max: np.ndarray | Sequence[float],
    task: TaskConfig,
) -> dict[str, float]:
    """Unweighted reward terms; the reward is their sum weighted by :class:`RewardConfig`."""
    lim = dq_max.tolist() if isinstance(dq_max, np.ndarray) else dq_max
    effort = 0.0
    for a, v in zip(dq.tolist(), lim, strict=True):  # ||dq / dq_max||^2, scalar (5 joints)
        effort += (a / v) * (a / v)
    return {
        "image": -min(err["image_px"] / task.e_i_threshold, 5.0),
        "orientation": -min(err["orientation"] / task.e_o_threshold, 5.0),
        "depth": -min(err["depth_mm"] / 1.0, 5.0),
        "progress": float(advanced),
        "safety": -1.0 if violation else 0.0,
        "effort": -effort,
    }


def weighted_sum(terms: dict[str, float], weights: RewardConfig | Mapping[str, float]) -> float:
    """``sum(w_k * term_k)`` in the order of ``terms``; ``weights`` may be the config's
    :meth:`~octscan_env.config.RewardConfig.as_dict` (cached by the env)."""
    w = weights.as_dict() if isinstance(weights, RewardConfig) else weights
    total = 0.0
    for k, v in terms.items():
        total += w[k] * v
    return float(total)
