"""Gymnasium environment ``OCTScan-v0``: the STRAS robot scanning a path with a side-viewing OCT probe."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from octscan_env.actuation import Actuation
from octscan_env.config import (
    EnvConfig,
    PathConfig,
    PerceptionConfig,
    RobotConfig,
    SurfaceConfig,
    TaskConfig,
    from_dict,
)
from octscan_env.errors import ActionError, ConfigError, UnreachableError
from octscan_env.ik import solve_ik
from octscan_env.oct import ContactState
from octscan_env.paths import make_path
from octscan_env.perception import Features, ModelPerception
from octscan_env.simulator import SimState, STRASSimulator
from octscan_env.task import PathTask, gate_open, reward_terms, weighted_sum

PX_LOW, PX_HIGH = (
    -2000.0,
    3000.0,
)  # [px] bounds of pixel features (generous: the probe may leave the image)


class OCTScanEnv(gym.Env):
    """STRAS flexible endoscope with a side-viewing OCT probe tracking a path drawn on the image.

    ## Description
    Simulates the system of Zhang et al., "Image-Guided Control of an Endoscopic Robot for OCT
    Path Scanning" (RA-L 2021): a flexible instrument (rotation ``alpha``, bending ``beta``,
    insertion ``d``) carrying a rigid OCT probe, out of a channel of an endoscope whose camera
    translates (``q_x``, ``q_y``). The probe must follow a path on the tissue with its axis
    parallel to the surface and its sheath touching it. This id uses model-mode perception (the
    true state plus calibrated noise, no rendering) and an ideal robot.

    ## Action Space
    ``Box(-dq_max, dq_max, (5,), float32)``: ``dq = [d_alpha, d_beta, d_d, d_q_x, d_q_y]`` in rad,
    rad, mm, mm, mm per step (defaults 0.157, 0.157, 2, 2, 2). Out-of-range finite actions are
    clipped to the velocity and position limits and the clip is reported in ``info``; NaN/inf or
    wrongly shaped actions raise ``ValueError``. RL code should use
    ``gymnasium.wrappers.RescaleAction(env, -1, 1)``.

    ## Observation Space
    ``Dict`` of float32 ``Box`` es: ``q`` (estimated configuration, 5), ``q_cmd`` (commanded, 5),
    ``probe_px`` (OCT point in the virtual camera F_c0, px, 2), ``target_px`` (desired pixel, 2),
    ``tip_px`` (OCT point in the real image, for visibility, 2), ``probe_dir`` (n, 3), ``normal``
    (estimated m, 3), ``contact`` (one-hot states I/II/III, 3), ``camera_mm`` (2), ``path_preview``
    (the next ``preview`` target pixels, flattened), ``prev_action`` (5), ``progress`` (fraction of
    the path done, 1).

    ## Rewards
    ``reward = sum(w_k * term_k)`` over the named terms ``image`` (-e_i / e_i,t), ``orientation``
    (-|n.m| / e_o,t), ``depth`` (-|depth error| / 1 mm), each capped at -5, ``progress`` (+1 per
    path sample advanced), ``safety`` (-1 on indentation > delta_max) and ``effort``
    (-||dq / dq_max||^2); weights in :class:`RewardConfig`. The unweighted terms are in
    ``info["reward_terms"]``.

    ## Starting State
    The probe ``start_height`` mm above the first path sample (inverse kinematics, camera at the
    origin of F_c0), perturbed uniformly by ``start_noise`` on ``alpha``, ``beta`` (rad) and ``d`` (mm).

    ## Episode End
    ``terminated`` when the last path sample has been scanned, or on a safety violation
    (indentation above ``delta_max``). Truncation only through ``max_episode_steps`` (600).

    ## Arguments
    ``config`` (:class:`EnvConfig` or nested dict, unknown keys rejected), and shortcuts ``path``
    (kind or dict), ``surface`` (kind or dict), ``schedule`` ("timed" | "gated"), ``psi_deg``,
    ``psi_convention`` ("full" | "half"), ``psi_sampling`` ("cap" | "angle"), ``pixel_noise``, ``dropout_prob``, ``q_noise``,
    ``render_mode`` ("rgb_array").

    ## Version History
    * v0: initial release.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012

    def __init__(
        self,
        config: EnvConfig | Mapping[str, Any] | None = None,
        *,
        path: str | Mapping[str, Any] | None = None,
        surface: str | Mapping[str, Any] | None = None,
        schedule: str | None = None,
        psi_deg: float | None = None,
        psi_convention: str | None = None,
        psi_sampling: str | None = None,
        pixel_noise: float | None = None,
        dropout_prob: float | None = None,
        q_noise: tuple[float, ...] | None = None,
        render_mode: str | None = None,
    ) -> None:
        cfg = config if isinstance(config, EnvConfig) else from_dict(EnvConfig, config)
        cfg = _apply_shortcuts(
            cfg,
            path,
            surface,
            schedule,
            psi_deg,
            psi_convention,
            psi_sampling,
            pixel_noise,
            dropout_prob,
            q_noise,
        )
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}"
            )
        self.cfg = cfg
        self.render_mode = render_mode
        self.sim = STRASSimulator(cfg)
        self.kin = self.sim.kin
        self.task = PathTask(
            cfg.task,
            make_path(cfg.path, self.sim.surface, self.kin),
            self.sim.surface,
            self.kin,
            cfg.robot.sheath_radius,
        )
        self.perception = self._make_perception()
        self.start_q = self._start_configuration()

        rob = cfg.robot
        self._q_min = np.asarray(rob.q_min, dtype=float)
        self._q_max = np.asarray(rob.q_max, dtype=float)
        self._dq_max = np.asarray(rob.dq_max, dtype=float)
        self.action_space = spaces.Box(
            -self._dq_max.astype(np.float32), self._dq_max.astype(np.float32), dtype=np.float32
        )
        self._layout, low, high = self._feature_layout()
        self._flat_low, self._flat_high = low, high
        self.observation_space = spaces.Dict(
            {k: spaces.Box(low[s], high[s], dtype=np.float32) for k, s in self._layout.items()}
        )
        self._prev_action = np.zeros(5)
        self._state: SimState | None = None
        self._features: Features | None = None
        self._last_info: dict[str, Any] = {}

    # ------------------------------------------------------------------ hooks for variants
    def _make_perception(self) -> Any:
        return ModelPerception(self.cfg.perception, self.kin)

    def _sample_episode_model(
        self, rng: np.random.Generator
    ) -> tuple[RobotConfig | None, Actuation | None]:
        """Per-episode true robot model and actuation (the ideal robot keeps the nominal ones)."""
        return None, None

    def _episode_info(self) -> dict[str, Any]:
        return {}

    # ------------------------------------------------------------------ set-up
    def _start_configuration(self) -> np.ndarray:
        """IK for the probe ``start_height`` above the first target, camera at F_c0's origin."""
        t0 = self.task.targets[0] + self.cfg.task.start_height * self.task.normals[0]
        best: tuple[float, np.ndarray] | None = None
        for alpha in (0.0, np.pi / 2, np.pi, -np.pi / 2):
            for beta in (-1.0, -0.5, 0.5, 1.0):
                q0 = np.array([alpha, beta, 60.0, 0.0, 0.0])
                q, res = solve_ik(self.kin, t0, q0, normal=self.task.normals[0], camera_free=False)
                # prefer exact positions, then parallel probes, then a small |beta|
                score = (
                    res * 100.0
                    + abs(self.kin.instrument_pose(q[:3]).direction @ self.task.normals[0])
                    + 1e-3 * abs(q[1])
                )
                if best is None or score < best[0]:
                    best = (score, q)
        assert best is not None
        q = _central_branch(best[1], self.cfg.robot)
        res = float(np.linalg.norm(self.kin.tip_c0(q) - t0))
        if res > 0.05:
            raise UnreachableError(
                f"the path start {np.round(self.task.path[0], 2).tolist()} mm cannot be reached: the closest "
                f"start pose misses it by {res:.2f} mm; move the path start or the surface"
            )
        u, v = self.kin.project_point(self.kin.instrument_pose(q[:3]).tip)
        u0, v0, u1, v1 = self.cfg.camera.visibility_rect
        if not (u0 <= u <= u1 and v0 <= v <= v1):
            raise UnreachableError(
                f"the path start projects to ({u:.0f}, {v:.0f}) px, outside the visibility rectangle "
                f"{self.cfg.camera.visibility_rect}; move the path start"
            )
        return q

    def _feature_layout(self) -> tuple[dict[str, slice], np.ndarray, np.ndarray]:
        rob = self.cfg.robot
        k = self.cfg.task.preview
        qspan = np.asarray(rob.q_max) - np.asarray(rob.q_min)
        parts: list[tuple[str, np.ndarray, np.ndarray]] = [
            ("q", np.asarray(rob.q_min) - 0.1 * qspan, np.asarray(rob.q_max) + 0.1 * qspan),
            ("q_cmd", np.asarray(rob.q_min), np.asarray(rob.q_max)),
            ("probe_px", np.full(2, PX_LOW), np.full(2, PX_HIGH)),
            ("target_px", np.full(2, PX_LOW), np.full(2, PX_HIGH)),
            ("tip_px", np.full(2, PX_LOW), np.full(2, PX_HIGH)),
            ("probe_dir", -np.ones(3), np.ones(3)),
            ("normal", -np.ones(3), np.ones(3)),
            ("contact", np.zeros(3), np.ones(3)),
            (
                "camera_mm",
                np.asarray(rob.q_min[3:5]) - 0.1 * qspan[3:5],
                np.asarray(rob.q_max[3:5]) + 0.1 * qspan[3:5],
            ),
            ("path_preview", np.full(2 * k, PX_LOW), np.full(2 * k, PX_HIGH)),
            ("prev_action", -np.asarray(rob.dq_max), np.asarray(rob.dq_max)),
            ("progress", np.zeros(1), np.ones(1)),
        ]
        layout: dict[str, slice] = {}
        i = 0
        for name, lo, _ in parts:
            layout[name] = slice(i, i + len(lo))
            i += len(lo)
        low = np.concatenate([p[1] for p in parts]).astype(np.float32)
        high = np.concatenate([p[2] for p in parts]).astype(np.float32)
        return layout, low, high

    # ------------------------------------------------------------------ gymnasium API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        rng = self.np_random
        true_robot, actuation = self._sample_episode_model(rng)
        self.sim.set_model(true_robot, actuation)
        dmm, drad = self.cfg.task.start_noise
        q0 = self.start_q + rng.uniform(-1.0, 1.0, 5) * np.array([drad, drad, dmm, 0.0, 0.0])
        q0 = np.clip(q0, self.cfg.robot.q_min, self.cfg.robot.q_max)
        self.task.reset()
        self.perception.reset()
        self._prev_action = np.zeros(5)
        self._state = self.sim.reset(q0, rng)
        self._features = self.perception.observe(self._state, self.task.normals[0], rng)
        info = {"target_index": 0, "phase": "positioning", **self._episode_info()}
        self._last_info = info
        return self._observation(), info

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if self._state is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        # 1. apply action (checked, clipped to velocity and position limits)
        a = np.asarray(action, dtype=float)
        if a.shape != (5,):
            raise ActionError(
                f"action must have shape (5,) [d_alpha, d_beta, d_d, d_q_x, d_q_y], got {a.shape}"
            )
        if not np.isfinite(a).all():
            raise ActionError(f"action must be finite, got {a.tolist()}")
        q_cmd = self.sim.q_cmd
        lo = np.maximum(-self._dq_max, self._q_min - q_cmd)
        hi = np.minimum(self._dq_max, self._q_max - q_cmd)
        dq = np.minimum(np.maximum(a, lo), hi)
        clip = dq - a
        clipped = bool(
            np.any(np.abs(clip) > 1e-6 * (1.0 + np.abs(a) + np.abs(q_cmd)))
        )  # float32 obs/actions round-trip
        index = self.task.index
        tracking = not self.task.positioning
        # 2. simulate
        state = self.sim.step(dq)
        self._state = state
        # 3. observe
        rng = self.np_random
        feats = self.perception.observe(state, self.task.normals[index], rng)
        self._features = feats
        # 4. errors against the target this step aimed at (true state), reward terms
        err = self.task.errors(state, self.kin, index)
        violation = state.indentation > self.cfg.contact.delta_max
        self.task.record(index, err, state.contact, tracking or self.cfg.task.schedule == "gated")
        tc = self.cfg.task
        e_o_est = abs(float(feats.probe_dir @ feats.normal))
        pd = self.task.target_px[index]
        e_i_est = float(np.hypot(feats.probe_px[0] - pd[0], feats.probe_px[1] - pd[1]))
        gate = gate_open(e_o_est, e_i_est, feats.contact, tc.e_o_threshold, tc.e_i_threshold)
        advanced = self.task.advance(gate)
        terms = reward_terms(err, advanced, violation, dq, self._dq_max, tc)
        reward = weighted_sum(terms, self.cfg.reward)
        # 5. termination
        terminated = bool(self.task.finished or violation)
        self._prev_action = dq
        info: dict[str, Any] = {
            "errors": err,
            "reward_terms": terms,
            "action_clipped": clipped,
            "action_clip": clip,
            "target_index": index,
            "next_target_index": self.task.index,
            "tracking": tracking,
            "phase": "tracking" if tracking else "positioning",
            "contact_state": int(state.contact),
            "contact_state_est": int(feats.contact),
            "indentation_mm": state.indentation,
            "force_n": state.force,
            "safety_violation": bool(violation),
            "coverage": self.task.coverage,
            "path_finished": self.task.finished,
            "is_success": bool(self.task.finished and not violation),
            "gate": gate,
        }
        self._last_info = info
        return self._observation(), reward, terminated, False, info

    def _observation(self) -> dict[str, np.ndarray]:
        f = self._features
        s = self._state
        assert f is not None and s is not None
        onehot = [0.0, 0.0, 0.0]
        onehot[int(f.contact)] = 1.0
        k = self.cfg.task.preview
        idx = np.minimum(np.arange(self.task.index + 1, self.task.index + 1 + k), self.task.n - 1)
        flat = np.concatenate(
            [
                f.q,
                s.q_cmd,
                f.probe_px,
                self.task.target_px[self.task.index],
                f.tip_px,
                f.probe_dir,
                f.normal,
                onehot,
                f.q[3:5],
                self.task.target_px[idx].ravel(),
                self._prev_action,
                [self.task.index / max(1, self.task.n - 1) if not self.task.finished else 1.0],
            ]
        )
        flat = np.clip(flat, self._flat_low, self._flat_high).astype(np.float32)
        return {k_: flat[sl] for k_, sl in self._layout.items()}

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        from octscan_env.render import draw_diagnostic

        return draw_diagnostic(self)

    # ------------------------------------------------------------------ helpers for people and tools
    @property
    def state(self) -> SimState | None:
        """True simulator state (for evaluation and figures; not part of the observation)."""
        return self._state

    @property
    def features(self) -> Features | None:
        return self._features


def _central_branch(q: np.ndarray, robot: RobotConfig) -> np.ndarray:
    """Same pose, with alpha as central in its range as possible: (alpha + k pi, (-1)^k beta).

    The path makes alpha wind monotonically, so starting mid-range leaves room both ways.
    """
    lo, hi = robot.q_min[0], robot.q_max[0]
    mid = 0.5 * (lo + hi)
    best = q
    for k in range(-3, 4):
        a = q[0] + k * np.pi
        b = q[1] * (-1) ** k
        if (
            lo <= a <= hi
            and robot.q_min[1] <= b <= robot.q_max[1]
            and abs(a - mid) < abs(best[0] - mid)
        ):
            best = np.array([a, b, *q[2:]])
    return best


def _apply_shortcuts(
    cfg: EnvConfig,
    path: str | Mapping[str, Any] | None,
    surface: str | Mapping[str, Any] | None,
    schedule: str | None,
    psi_deg: float | None,
    psi_convention: str | None,
    psi_sampling: str | None,
    pixel_noise: float | None,
    dropout_prob: float | None,
    q_noise: tuple[float, ...] | None,
) -> EnvConfig:
    changes: dict[str, Any] = {}
    if path is not None:
        changes["path"] = (
            PathConfig(kind=path) if isinstance(path, str) else from_dict(PathConfig, path)
        )
    if surface is not None:
        changes["surface"] = (
            SurfaceConfig(kind=surface)
            if isinstance(surface, str)
            else from_dict(SurfaceConfig, surface)
        )
    if schedule is not None:
        changes["task"] = dataclasses.replace(cfg.task, schedule=schedule)
    pc: dict[str, Any] = {}
    for key, val in (
        ("psi_deg", psi_deg),
        ("psi_convention", psi_convention),
        ("psi_sampling", psi_sampling),
        ("pixel_noise", pixel_noise),
        ("dropout_prob", dropout_prob),
    ):
        if val is not None:
            pc[key] = val
    if q_noise is not None:
        pc["q_noise"] = tuple(q_noise)
    if pc:
        changes["perception"] = dataclasses.replace(cfg.perception, **pc)
    return dataclasses.replace(cfg, **changes) if changes else cfg


__all__ = ["ContactState", "OCTScanEnv", "PerceptionConfig", "TaskConfig"]
