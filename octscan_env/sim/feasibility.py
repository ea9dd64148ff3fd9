"""Whole-path feasibility: one continuous inverse-kinematics branch through every path sample.

A scene can be scanned when every target ``t_d = P + r m`` of the path is reached with the probe
parallel to the surface (``|n.m| < e_o,t``), its tip inside the visibility rectangle of the real
image and every joint (camera included) inside its limits, all on ONE branch: each sample is
warm-started from the previous one, so the sweep follows one branch continuously from the start. The
rotation ``alpha`` winds along a closed path and is swept unbounded; the winding is then shifted
by ``k pi`` (with ``beta -> (-1)^k beta``, the same pose) to fit the joint range. The start pose is
taken on that branch. :func:`check_scene` raises :class:`UnreachableError` naming the first
infeasible sample and why.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from dataclasses import dataclass

import numpy as np

from octscan_env.config import CameraConfig, RobotConfig, SurfaceConfig
from octscan_env.errors import UnreachableError
from octscan_env.sim.ik import solve_ik
from octscan_env.sim.kinematics import Kinematics
from octscan_env.sim.tissue import Surface, make_surface, signed_distances

POS_TOL = 0.05  # [mm] position residual under which a sample is reached
XTOL = 1e-4  # [rad, mm] IK stops once a step is this short
# [mm] the sweep keeps the camera this far inside its range: the QP servo has no joint-limit
# avoidance and stalls with the camera in a corner of its range (benchmarks/scene_sweep.py)
CAMERA_MARGIN = 3.0
BODY_TOL = 0.5  # [mm] how far the instrument body may enter the tissue while the tip scans
# A rigid probe lying tangent on a concave wall (radius R) rises into it by about L^2 k / 2 at its
# back (k = sin^2(theta) / R, theta its angle to the cylinder axis): where the pose with n.m = 0
# puts the body deeper than TILT_GOAL, the sweep tilts the probe (tip toward the tissue, n.m < 0)
# by the least |n.m| <= TILT_FRACTION * e_o,t that brings it to TILT_GOAL (half of BODY_TOL: the
# servo's redundancy resolution differs from the sweep's), and the servo follows that tilt
# (``Feasibility.path_tilt``; baselines.servo, ``follow_tilt``)
TILT_GOAL = 0.5 * BODY_TOL  # [mm]
TILT_FRACTION = 0.75  # [-] of e_o,t: the gate (|n.m| < e_o,t) keeps a margin
TILT_LEVER = 20.0  # [mm] first guess of d(depth) / d(n.m) (the probe length, less the bend)
TILT_ITERS = 4  # secant steps of the tilt search
JUMP_STEPS = 3.0  # a branch is continuous when no joint moves more than this many dq_max per sample
# retries around the previous pose when the warm start alone fails (LM is local)
RETRIES = (
    np.zeros(5),
    np.array([0.0, 0.0, -10.0, 0.0, 0.0]),
    np.array([0.0, 0.0, -10.0, 5.0, 0.0]),
    np.array([0.0, 0.0, -10.0, -5.0, 0.0]),
    np.array([0.0, 0.0, -10.0, 0.0, 5.0]),
    np.array([0.0, 0.0, -10.0, 0.0, -5.0]),
)
CAMERA_OFFSETS = tuple(
    np.array(o) for o in ((8.0, 0.0), (-8.0, 0.0), (0.0, 8.0), (0.0, -8.0))
)  # [mm]
START_GRID = [(a, b) for a in (0.0, np.pi / 2, np.pi, -np.pi / 2) for b in (-1.0, -0.5, 0.5, 1.0)]


@dataclass(frozen=True)
class Feasibility:
    """A feasible scene: the start pose and the IK pose of every sample, on one branch."""

    start_q: np.ndarray  # (5,) start configuration, camera at the origin of F_c0 (read-only)
    path_q: np.ndarray  # (N, 5) IK configuration of each path sample (read-only)
    orientation: float  # [-] worst |n.m| along the path
    residual: float  # [mm] worst position residual
    alpha_margin: float  # [rad] distance of the alpha winding to its joint limits
    branch: int  # index of the start candidate whose branch was taken
    seconds: float  # [s] cost of the sweep
    # (N,) [-] n.m of each sample's pose: 0, or the tilt lifting the body off a concave wall
    path_tilt: np.ndarray | None = None

    def summary(self) -> dict[str, float | int]:
        """JSON-able figures for ``info["scene"]``."""
        lo = self.path_q.min(axis=0)
        hi = self.path_q.max(axis=0)
        return {
            "orientation_max": self.orientation,
            "residual_max_mm": self.residual,
            "alpha_margin_rad": self.alpha_margin,
            "beta_abs_max": float(max(abs(lo[1]), abs(hi[1]))),
            "d_max_mm": float(hi[2]),
            "camera_abs_max_mm": float(np.abs(self.path_q[:, 3:5]).max()),
            "branch": self.branch,
            "sweep_s": self.seconds,
            "tilt_max": 0.0
            if self.path_tilt is None
            else 0.0 - float(self.path_tilt.min(initial=0.0)),
        }


@dataclass(frozen=True)
class _Failure:
    index: int  # first infeasible sample (-1: the start pose)
    reason: str


def _limits(robot: RobotConfig) -> tuple[np.ndarray, np.ndarray]:
    """Joint limits (5,) of the sweep: alpha unbounded, the camera CAMERA_MARGIN inside."""
    lo, hi = np.array(robot.q_min, dtype=float), np.array(robot.q_max, dtype=float)
    lo[0], hi[0] = -np.inf, np.inf  # alpha winds; fitted to its range afterwards
    lo[3:5] += CAMERA_MARGIN
    hi[3:5] -= CAMERA_MARGIN
    return lo, hi


def _why(
    kin: Kinematics, q: np.ndarray, res: float, target: np.ndarray, normal: np.ndarray, e_o: float
) -> str | None:
    """Why pose ``q`` (5,) does not scan ``target`` (3,), or None when it does."""
    cam = kin.camera
    lo, hi = _limits(kin.robot)
    pose = kin.instrument_pose(q[:3])
    if res > POS_TOL:
        at = [
            f"{n}={q[j]:.2f}"
            for j, n in ((1, "beta"), (2, "d"), (3, "q_x"), (4, "q_y"))
            if min(q[j] - lo[j], hi[j] - q[j]) < 1e-6
        ]
        lim = f" ({', '.join(at)} at the limit of the sweep)" if at else ""
        return f"not reached: the closest pose misses it by {res:.2f} mm{lim}"
    orient = abs(float(pose.direction @ normal))
    if orient >= e_o:
        return f"the probe cannot be parallel: best |n.m| = {orient:.3f} >= e_o,t = {e_o}"
    if pose.tip[2] <= 0:
        return "the probe tip is behind the camera"
    u, v = kin.project_point(pose.tip)
    u0, v0, u1, v1 = cam.visibility_rect
    if not (u0 <= u <= u1 and v0 <= v <= v1):
        return f"the tip projects to ({u:.0f}, {v:.0f}) px, outside the visibility rectangle"
    return None


def _visible_goal(kin: Kinematics, q: np.ndarray, margin: float = 40.0) -> np.ndarray:
    """Camera position (2,) [mm] that would bring the tip of ``q`` ``margin`` px inside the
    visibility rectangle (the tip moves in the image opposite to the camera)."""
    tip = kin.instrument_pose(q[:3]).tip
    u, v = kin.project_point(tip)
    u0, v0, u1, v1 = kin.camera.visibility_rect
    du = u - min(max(u, u0 + margin), u1 - margin)
    dv = v - min(max(v, v0 + margin), v1 - margin)
    z = max(float(tip[2]), 1.0)
    return q[3:5] + np.array([du * z / kin.camera.fx, dv * z / kin.camera.fy])


def _solve_sample(
    kin: Kinematics,
    q_prev: np.ndarray,
    target: np.ndarray,
    normal: np.ndarray,
    e_o: float,
    first_sample: bool = False,
    tilt: float = 0.0,
) -> tuple[np.ndarray, str | None]:
    """The pose of one sample on the branch of ``q_prev``: warm start (camera pulled to the
    origin), then the camera pulled elsewhere along the redundancy, then retracted guesses.
    The positioning move from the start pose to the first sample may be large."""
    lims = _limits(kin.robot)
    jump = np.full(5, np.inf) if first_sample else JUMP_STEPS * np.asarray(kin.robot.dq_max)
    first: tuple[np.ndarray, str] | None = None
    goals: list[np.ndarray | None] = [None]
    k = 0
    while k < len(goals) + len(RETRIES) - 1:
        goal, dq = (goals[k], RETRIES[0]) if k < len(goals) else (None, RETRIES[k - len(goals) + 1])
        q, res = solve_ik(
            kin,
            target,
            q_prev + dq,
            normal=normal,
            camera_weight=1e-3,
            iters=60,
            limits=lims,
            camera_goal=goal,
            xtol=XTOL,
            tilt=tilt,
        )
        why = _why(kin, q, res, target, normal, e_o)
        if k == 0 and why is not None:
            goals.append(_visible_goal(kin, q) if "visibility" in why else None)
            goals.extend(q_prev[3:5] + o for o in CAMERA_OFFSETS)
        if why is None:
            big = np.abs(q - q_prev) > jump
            if not big.any():
                return q, None
            why = f"off the branch: joints {np.flatnonzero(big).tolist()} jump {np.round(q - q_prev, 2).tolist()}"
        if first is None:
            first = (q, why)
        k += 1
    assert first is not None
    return first


def _sweep(
    kin: Kinematics,
    targets: np.ndarray,
    normals: np.ndarray,
    q_start: np.ndarray,
    e_o: float,
    surface: Surface | None = None,
) -> tuple[np.ndarray, np.ndarray, _Failure | None]:
    """IK poses (N, 5) warm-started sample after sample from ``q_start``, their tilts (N,) and
    the first failure. With ``surface``, a pose whose body sits deeper than TILT_GOAL is tilted
    (:func:`_lift`)."""
    out = np.empty((len(targets), 5))
    tilts = np.zeros(len(targets))
    q = q_start
    for i in range(len(targets)):
        q_prev = q
        q, why = _solve_sample(kin, q_prev, targets[i], normals[i], e_o, first_sample=i == 0)
        if why is None and surface is not None:
            q, tilts[i] = _lift(kin, surface, q_prev, q, targets[i], normals[i], e_o, i == 0)
        if why is not None:
            return out[:i], tilts[:i], _Failure(i, why)
        out[i] = q
    return out, tilts, None


def _body_depth(kin: Kinematics, surface: Surface, q: np.ndarray) -> float:
    """[mm] deepest penetration of the instrument body (bending section, rigid probe; the sheath
    radius included) into the tissue at pose ``q`` (5,)."""
    r = kin.robot.sheath_radius
    body = kin.centre_line(q[:3], kin.instrument_pose(q[:3]))[:-1]  # (M - 1, 3) F_ck
    body = body + np.array([q[3], q[4], 0.0])  # (M - 1, 3) F_c0
    return float((r - signed_distances(surface, body)).max())


def _lift(
    kin: Kinematics,
    surface: Surface,
    q_prev: np.ndarray,
    q0: np.ndarray,
    target: np.ndarray,
    normal: np.ndarray,
    e_o: float,
    first_sample: bool,
) -> tuple[np.ndarray, float]:
    """The pose of a sample with the least tilt ``n.m`` in [-TILT_FRACTION e_o, 0] (tip toward
    the tissue, the body's back lifted) that brings the body to TILT_GOAL, from the untilted pose
    ``q0``; ``(q0, 0)`` when that clears it already. A secant search on the body depth; where
    no tilt in range reaches TILT_GOAL, the largest (the body check then judges the pose)."""
    d0 = _body_depth(kin, surface, q0)
    if d0 <= TILT_GOAL:
        return q0, 0.0
    lo = -TILT_FRACTION * e_o
    best: tuple[np.ndarray, float, float] = (q0, 0.0, d0)  # pose, tilt, depth
    t_a, d_a = 0.0, d0
    t = max(lo, -(d0 - TILT_GOAL) / TILT_LEVER)
    for _ in range(TILT_ITERS):
        q, why = _solve_sample(kin, q_prev, target, normal, e_o, first_sample, tilt=t)
        if why is not None:
            break
        d = _body_depth(kin, surface, q)
        # while deeper than the goal the shallowest pose, then the least tilt reaching it
        better = d < best[2] if best[2] > TILT_GOAL else d <= TILT_GOAL and t > best[1]
        if better:
            best = (q, t, d)
        if abs(d - TILT_GOAL) < 0.02 or (t <= lo and d > TILT_GOAL) or d == d_a:
            break
        t_new = t - (d - TILT_GOAL) * (t - t_a) / (d - d_a)
        t_a, d_a, t = t, d, min(0.0, max(lo, t_new))
    return best[0], best[1]


def _fit_alpha(
    alphas: np.ndarray, beta_range: tuple[float, float], robot: RobotConfig, k_pref: int
) -> tuple[int, float]:
    """Shift k (alpha + k pi, beta (-1)^k) fitting the winding to the limits, and its margin.

    The preferred shift ``k_pref`` is kept when it fits; otherwise the one with the widest margin.
    """
    lo, hi = robot.q_min[0], robot.q_max[0]
    best: tuple[int, float] | None = None
    for k in range(-4, 5):
        b_lo, b_hi = beta_range if k % 2 == 0 else (-beta_range[1], -beta_range[0])
        if b_lo < robot.q_min[1] or b_hi > robot.q_max[1]:
            continue
        margin = min(alphas.min() + k * math.pi - lo, hi - alphas.max() - k * math.pi)
        if margin >= 0 and k == k_pref:
            return k, margin
        if best is None or margin > best[1]:
            best = (k, margin)
    return best if best is not None else (0, -math.inf)


def _start_candidates(kin: Kinematics, t0: np.ndarray, normal: np.ndarray) -> list[np.ndarray]:
    """Distinct start poses (camera at the origin) from a grid of guesses, best score first."""
    scored: list[tuple[float, np.ndarray]] = []
    for alpha, beta in START_GRID:
        q, res = solve_ik(
            kin, t0, np.array([alpha, beta, 60.0, 0.0, 0.0]), normal=normal, camera_free=False
        )
        score = res * 100.0 + abs(kin.instrument_pose(q[:3]).direction @ normal) + 1e-3 * abs(q[1])
        scored.append((score, q))
    scored.sort(key=lambda t: t[0])
    out: list[np.ndarray] = []
    for _, q in scored:
        p = kin.instrument_pose(q[:3])
        if all(
            np.linalg.norm(p.bend_end - kin.instrument_pose(o[:3]).bend_end) > 0.05 for o in out
        ):
            out.append(q)
    return out


def _central_k(alpha: float, robot: RobotConfig) -> int:
    """The shift that puts ``alpha`` most central in its range (the historical start choice)."""
    mid = 0.5 * (robot.q_min[0] + robot.q_max[0])
    ks = [k for k in range(-4, 5) if robot.q_min[0] <= alpha + k * math.pi <= robot.q_max[0]]
    return min(ks, key=lambda k: abs(alpha + k * math.pi - mid)) if ks else 0


def _shift(q: np.ndarray, k: int) -> np.ndarray:
    """Same poses with alpha + k pi and beta (-1)^k; q (..., 5)."""
    q = np.array(q, dtype=float)
    q[..., 0] += k * math.pi
    if k % 2:
        q[..., 1] *= -1.0
    return q


def _on_branch(
    kin: Kinematics,
    q_s: np.ndarray,
    path_q: np.ndarray,
    targets: np.ndarray,
    normals: np.ndarray,
    branch: int,
    tilts: np.ndarray | None = None,
) -> Feasibility | _Failure:
    """The swept branch with its alpha winding fitted to the joint range, or why it cannot be."""
    rob = kin.robot
    alphas = np.concatenate([[q_s[0]], path_q[:, 0]])
    betas = np.concatenate([[q_s[1]], path_q[:, 1]])
    k, margin = _fit_alpha(alphas, (betas.min(), betas.max()), rob, _central_k(q_s[0], rob))
    if margin < 0:
        return _Failure(
            len(targets) - 1,
            f"alpha winds {alphas.max() - alphas.min():.2f} rad along the path, more than its "
            f"range [{rob.q_min[0]}, {rob.q_max[0]}] rad allows",
        )
    dirs = np.array([kin.instrument_pose(q[:3]).direction for q in path_q])  # (N, 3)
    tips = np.array([kin.tip_c0(q) for q in path_q])  # (N, 3)
    return Feasibility(
        start_q=_shift(q_s, k),
        path_q=_shift(path_q, k),
        orientation=float(np.abs(np.einsum("ij,ij->i", dirs, normals)).max()),
        residual=float(np.linalg.norm(tips - targets, axis=1).max()),
        alpha_margin=float(margin),
        branch=branch,
        seconds=0.0,
        path_tilt=np.zeros(len(path_q)) if tilts is None else np.array(tilts, dtype=float),
    )


def check_scene(
    kin: Kinematics,
    targets: np.ndarray,
    normals: np.ndarray,
    start_height: float,
    e_o_threshold: float,
    surface: Surface | None = None,
) -> Feasibility:
    """Sweep the whole path (targets, normals (N, 3) in F_c0) from each start candidate; the
    first candidate whose branch scans every sample wins. Raises :class:`UnreachableError`
    naming the first infeasible sample of the branch that got furthest, and the reason.

    With ``surface``, the instrument body (bending section, rigid probe) must also clear the
    tissue to :data:`BODY_TOL` at every sample's pose (a concave wall rises under a probe that
    lies along it)."""
    t_start = time.perf_counter()
    t0 = targets[0] + start_height * normals[0]
    furthest = _Failure(-1, "no start pose")
    for c, q_s in enumerate(_start_candidates(kin, t0, normals[0])):
        why = _why(kin, q_s, float(np.linalg.norm(kin.tip_c0(q_s) - t0)), t0, normals[0], 1.0)
        if why is not None:
            if furthest.index < 0:
                furthest = _Failure(-1, f"start pose {start_height} mm above sample 0: {why}")
            continue
        path_q, tilts, fail = _sweep(kin, targets, normals, q_s, e_o_threshold, surface)
        out = fail or _on_branch(kin, q_s, path_q, targets, normals, c, tilts)
        if isinstance(out, Feasibility) and surface is not None:
            out = _body_clear(kin, surface, out.path_q) or out
        if isinstance(out, Feasibility):
            for a in (out.start_q, out.path_q, out.path_tilt):
                a.flags.writeable = False
            return dataclasses.replace(out, seconds=time.perf_counter() - t_start)
        if out.index > furthest.index:
            furthest = out
    i = furthest.index
    where = "the start pose" if i < 0 else f"path sample {i} of {len(targets)}"
    at = "" if i < 0 else f" (target {np.round(targets[i], 2).tolist()} mm)"
    raise UnreachableError(f"the scene cannot be scanned: {where}{at}: {furthest.reason}")


def _body_clear(kin: Kinematics, surface: Surface, path_q: np.ndarray) -> _Failure | None:
    """The first sample whose pose puts the instrument body more than BODY_TOL into the tissue."""
    for i, q in enumerate(path_q):
        depth = _body_depth(kin, surface, q)  # [mm]
        if depth > BODY_TOL:
            return _Failure(
                i,
                f"the instrument body would enter the tissue by {depth:.2f} mm (more than "
                f"{BODY_TOL} mm) while the tip scans it",
            )
    return None


@functools.lru_cache(maxsize=64)
def _cached(
    robot: RobotConfig,
    camera: CameraConfig,
    targets: bytes,
    normals: bytes,
    start_height: float,
    e_o_threshold: float,
    surface: SurfaceConfig | None,
) -> Feasibility | UnreachableError:
    kin = Kinematics(robot, camera)
    tg = np.frombuffer(targets).reshape(-1, 3)
    nm = np.frombuffer(normals).reshape(-1, 3)
    surf = None if surface is None else make_surface(surface)
    try:
        return check_scene(kin, tg, nm, start_height, e_o_threshold, surf)
    except UnreachableError as e:
        return e


def check_scene_cached(
    kin: Kinematics,
    targets: np.ndarray,
    normals: np.ndarray,
    start_height: float,
    e_o_threshold: float,
    surface: SurfaceConfig | None = None,
) -> Feasibility:
    """:func:`check_scene`, cached per scene (robot, camera, surface, path samples, thresholds)."""
    out = _cached(
        kin.robot,
        kin.camera,
        np.ascontiguousarray(targets, dtype=float).tobytes(),
        np.ascontiguousarray(normals, dtype=float).tobytes(),
        float(start_height),
        float(e_o_threshold),
        surface,
    )
    if isinstance(out, UnreachableError):
        raise UnreachableError(str(out))
    return out
