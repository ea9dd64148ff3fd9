"""The scalar fast paths (per step, and the feasibility sweep's IK) equal the reference code.

The servo's QP is ill-conditioned: a reordered float sum in its matrices moves the solution far
more than the 1e-9 of ``test_trajectories.py``, so its fast assembly must be bit-identical.
"""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import octscan_env  # noqa: F401
from baselines.qp import (
    DAQPSolver,
    QpsolversSolver,
    assemble_qp,
    camera_objective,
    depth_objective,
    image_objective,
    indentation_constraint,
    orientation_objective,
    regularization_objective,
    visibility_constraint,
)
from baselines.servo import Guard, QPVisualServo
from octscan_env.config import EnvConfig
from octscan_env.sim.actuation import clip_increment, increment_bounds
from octscan_env.sim.kinematics import Kinematics, Pose


def _reference_problem(
    pol: QPVisualServo, obs: dict[str, np.ndarray], relax: bool, guard: Guard | None
) -> object:
    """The servo's QP assembled from the paper's objective functions (eqs 6-20)."""
    c = pol.config
    q = np.asarray(obs["q"], dtype=float)
    jac = pol.kin.jacobians(q)
    m = np.asarray(obs["normal"], dtype=float)
    m = m / np.linalg.norm(m)
    e = np.asarray(obs["probe_px"], dtype=float) - np.asarray(obs["target_px"], dtype=float)
    eta = c.eta[int(np.argmax(obs["contact"]))]
    if guard is not None and guard.room is not None:
        eta = min(eta, float(guard.room[0]))
    if guard is not None and guard.retract > 0.0:
        eta = min(eta, -guard.retract)
    objectives = [
        (c.chi_o, orientation_objective(jac["n"], m, jac["J_d"], pol.qp.tilt)),
        (c.chi_i, image_objective(jac["J"], e)),
        (c.chi_d, depth_objective(jac["J_r"], m, eta)),
        (c.chi_c, camera_objective(q[3:5])),
        (c.chi_a, regularization_objective()),
    ]
    G, h = visibility_constraint(
        jac["J_m_ins"], np.asarray(obs["tip_px"], dtype=float), pol.rect, c.horizon
    )
    if relax:
        h = np.maximum(h, 0.0)
    ineq = [(G, h)]
    if guard is not None and guard.allowance is not None:
        if guard.cuts is None or len(guard.cuts):
            for a_p, allow in zip(guard.a, guard.allowance, strict=True):
                ineq.append(indentation_constraint(a_p, np.zeros(5), float(allow), guard.cuts))
        j = int(np.argmin(guard.room))
        if guard.room[j] < 0.0:
            out = min(-float(guard.room[j]), c.retreat_mm)
            ineq.append((-guard.a[j][None, :], np.array([-out])))
    q_cmd = np.asarray(obs["q_cmd"], dtype=float)
    return assemble_qp(objectives, ineq, increment_bounds(q_cmd, pol.q_min, pol.q_max, pol.dq_max))


def _same(x: np.ndarray, y: np.ndarray) -> bool:
    return (
        x.shape == y.shape and np.array_equal(x, y) and np.array_equal(np.signbit(x), np.signbit(y))
    )


@pytest.mark.parametrize(
    ("env_id", "tilt"), [("OCTScan-v0", 0.0), ("OCTScanBacklash-v0", 0.0), ("OCTScan-v0", -0.05)]
)
def test_build_problem_is_bit_identical(env_id: str, tilt: float) -> None:
    """Also with a target tilt of the orientation objective (follow_tilt on a concave wall)."""
    env = gym.make(env_id)
    pol = QPVisualServo.from_env(env, solver="daqp", follow_tilt=False)  # the tilt set here
    pol.qp.tilt = tilt
    obs, _ = env.reset(seed=3)
    checked = 0
    for _ in range(60):
        raw = dict(obs)
        o2, g = pol.guard(obs)
        guards = [None, g, dataclasses.replace(g, cuts=None), dataclasses.replace(g, hold=True)]
        for guard in guards:
            for relax in (False, True):
                ref = _reference_problem(pol, o2, relax, guard)
                fast, _ = pol.build_problem(o2, relax, guard)
                for f in ("P", "q", "G", "h", "lb", "ub"):
                    assert _same(getattr(fast, f), getattr(ref, f)), f
                checked += 1
        obs, _, term, trunc, _ = env.step(pol.compute(raw).astype(np.float32))
        if term or trunc:
            obs, _ = env.reset()
            pol.reset()
    assert checked == 60 * 8


def test_direct_daqp_matches_qpsolvers() -> None:
    env = gym.make("OCTScanBacklash-v0")
    pol = QPVisualServo.from_env(env, solver="daqp")
    obs, _ = env.reset(seed=5)
    direct, via = DAQPSolver(), QpsolversSolver("daqp")
    for _ in range(60):
        o2, g = pol.guard(obs)
        for problem in (pol.build_problem(o2, False, g)[0], pol.build_problem(o2, True)[0]):
            a, b = direct.solve(problem), via.solve(problem)
            assert (a.x is None) == (b.x is None)
            if a.x is not None:
                assert np.array_equal(a.x, b.x)
                assert np.array_equal(a.solution.z, b.solution.z)
                assert np.array_equal(a.solution.z_box, b.solution.z_box)
        obs, *_ = env.step(pol.predict(obs)[0])


@pytest.mark.parametrize("tilt", [0.0, 0.3])
def test_scalar_kinematics_match_the_vectorised(tilt: float) -> None:
    cfg = EnvConfig()
    kin = Kinematics(dataclasses.replace(cfg.robot, channel_tilt=tilt), cfg.camera)
    rng = np.random.default_rng(0)
    for i in range(300):
        q = rng.uniform([-4, -2, 0, -30, -30], [6, 2, 100, 30, 30])
        if i % 5 == 0:
            q[1] = rng.uniform(-1e-8, 1e-8)  # the straight (series) branch
        pose = kin.instrument_pose(q[:3])
        tip, bend, n = kin.pose_points(*q[:3].tolist())
        np.testing.assert_allclose(tip, pose.tip, rtol=0, atol=1e-12)
        np.testing.assert_allclose(bend, pose.bend_end, rtol=0, atol=1e-12)
        np.testing.assert_allclose(n, pose.direction, rtol=0, atol=1e-15)
        np.testing.assert_allclose(kin.direction(q[0], q[1]), pose.direction, rtol=0, atol=1e-15)
        cam = (1.5, -2.0, 0.25)
        pts = kin.centre_line_points(*q[:3].tolist(), bend, tip, cam)
        ref = _centre_line_reference(kin, q[:3], pose) + np.array(cam)
        np.testing.assert_allclose(np.array(pts), ref, rtol=0, atol=1e-11)
        np.testing.assert_allclose(kin.centre_line(q[:3], pose), ref - cam, rtol=0, atol=1e-11)
        m = rng.standard_normal(3)
        m /= np.linalg.norm(m)
        heights = kin.centre_line_heights(*q[:3].tolist(), bend, tip, cam, tuple(m.tolist()))
        np.testing.assert_allclose(heights, ref @ m, rtol=0, atol=1e-10)  # the plane's collision
        axis = kin.probe_axis_points(q[:3])  # (11, 3): channel exit ... bending end, tip
        np.testing.assert_allclose(axis[-2:], [pose.bend_end, pose.tip], rtol=0, atol=1e-11)
        np.testing.assert_allclose(axis[0], kin.ch2cam_t, rtol=0, atol=1e-12)
        fast, general = kin.jacobians(q), kin._jacobians_general(q)
        for k, v in general.items():
            np.testing.assert_allclose(fast[k], v, rtol=0, atol=1e-12)
            if tilt == 0.0:
                assert np.array_equal(fast[k], v), k  # the servo's QP relies on it


def _centre_line_reference(kin: Kinematics, q_ins: np.ndarray, pose: Pose) -> np.ndarray:
    """The centre line (9, 3) in F_ck written with NumPy (independent of the scalar fast path)."""
    alpha, beta, d = (float(v) for v in q_ins)
    s_len, frac = kin.robot.bend_length, np.arange(1, 5) / 4
    if abs(beta) < 1e-9:
        lat, ax = 0.5 * beta * s_len * frac * frac, s_len * frac
    else:
        lat, ax = (s_len / beta) * (1.0 - np.cos(beta * frac)), (s_len / beta) * np.sin(beta * frac)
    arc = np.zeros((6, 3))  # F_ch
    arc[1, 2] = d
    arc[2:] = np.column_stack([np.cos(alpha) * lat, np.sin(alpha) * lat, d + ax])
    arc = arc @ kin.ch2cam_R.T + kin.ch2cam_t
    arc[-1] = pose.bend_end
    rigid = pose.bend_end + np.outer(np.arange(1, 4) / 3, pose.tip - pose.bend_end)
    return np.vstack([arc, rigid])


def test_clip_increment_matches_increment_bounds() -> None:
    rob = EnvConfig().robot
    lo, hi, dq_max = np.array(rob.q_min), np.array(rob.q_max), np.array(rob.dq_max)
    rng = np.random.default_rng(1)
    for _ in range(500):
        q = rng.uniform(lo - 1.0, hi + 1.0)  # also past the limits: only moving back is allowed
        dq = rng.uniform(-2 * dq_max, 2 * dq_max)
        out, clip, clipped = clip_increment(dq, q, lo, hi, dq_max)
        lb, ub = increment_bounds(q, lo, hi, dq_max)
        ref = np.minimum(np.maximum(dq, lb), ub)
        assert np.array_equal(out, ref)
        assert np.array_equal(clip, ref - dq)
        assert clipped == bool(np.any(np.abs(ref - dq) > 1e-6 * (1 + np.abs(dq) + np.abs(q))))


def _reference_ik(
    kin: Kinematics,
    target: np.ndarray,
    q0: np.ndarray,
    normal: np.ndarray | None,
    camera_free: bool,
    tilt: float,
    xtol: float,
    camera_goal: np.ndarray | None,
    camera_weight: float = 1e-3,
    iters: int = 80,
    tol: float = 1e-9,
    lam: float = 1e-3,
) -> tuple[np.ndarray, float]:
    """``solve_ik`` written plainly: stacked NumPy blocks, ``np.linalg.solve``, ``np.clip``."""
    lo, hi = np.asarray(kin.robot.q_min), np.asarray(kin.robot.q_max)
    q = np.clip(np.asarray(q0, dtype=float), lo, hi)
    mask = np.ones(5) if camera_free else np.array([1.0, 1.0, 1.0, 0.0, 0.0])
    goal = np.zeros(2) if camera_goal is None else camera_goal
    E = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])

    def residual(qq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pose = kin.instrument_pose(qq[:3])
        res = [pose.tip + np.array([qq[3], qq[4], 0.0]) - target]
        jac = [np.hstack([pose.J_ins, E])]
        if normal is not None:
            res.append(np.array([pose.direction @ normal - tilt]))
            jac.append(np.hstack([normal @ pose.J_d, np.zeros(3)])[None, :])
        if camera_free:
            res.append(camera_weight * (qq[3:5] - goal))
            jac.append(camera_weight * np.eye(5)[3:5])
        return np.concatenate(res), np.vstack(jac) * mask

    r, J = residual(q)
    cost = float(r @ r)
    for _ in range(iters):
        step = -np.linalg.solve(J.T @ J + lam * np.eye(5), J.T @ r)
        q_new = np.clip(q + step, lo, hi)
        r_new, J_new = residual(q_new)
        cost_new = float(r_new @ r_new)
        if cost_new < cost:
            short = float(np.abs(q_new - q).max()) < xtol
            q, r, J, cost, lam = q_new, r_new, J_new, cost_new, max(lam * 0.3, 1e-9)
            if cost < tol or short:
                break
        else:
            lam *= 10.0
            if lam > 1e8:
                break
    return q, float(np.linalg.norm(kin.tip_c0(q) - target))


@pytest.mark.parametrize("tilt", [0.0, 0.3])
def test_ik_is_bit_identical_to_its_plain_numpy_form(tilt: float) -> None:
    """The feasibility sweep's IK (floats, LAPACK's gufunc) gives the plain form's bits."""
    from octscan_env.sim.ik import solve_ik

    cfg = EnvConfig()
    kin = Kinematics(dataclasses.replace(cfg.robot, channel_tilt=tilt), cfg.camera)
    rng = np.random.default_rng(7)
    for i in range(120):
        q0 = rng.uniform([-3, -2, 20, -20, -20], [3, 2, 100, 20, 20])
        target = kin.tip_c0(q0 + rng.normal(0, [0.3, 0.3, 3, 2, 2]))
        m = rng.normal(size=3)
        kw = {
            "normal": m / np.linalg.norm(m) if i % 3 else None,
            "camera_free": bool(i % 2),
            "tilt": (0.0, -0.05)[i % 2],
            "xtol": (0.0, 1e-4)[i % 4 == 0],
            "camera_goal": None if i % 5 else np.array([3.0, -2.0]),
        }
        q, res = solve_ik(kin, target, q0, **kw)
        q_ref, res_ref = _reference_ik(kin, target, q0, **kw)
        assert _same(q, q_ref), (i, q - q_ref)
        assert res == res_ref
