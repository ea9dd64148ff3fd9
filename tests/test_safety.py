"""Our safety layer of the QP servo, whole-probe collision and the violations of Table I."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import octscan_env  # noqa: F401
from baselines.qp import (
    assemble_qp,
    depth_objective,
    indentation_constraint,
    make_solver,
    regularization_objective,
    worst_case_inward,
)
from baselines.rollout import run_episode
from baselines.safety import (
    IndentationEstimate,
    NormalFilter,
    guarded_points,
    predict_latency,
    probe_rates,
)
from baselines.servo import QPVisualServo, ServoConfig
from octscan_env.config import EnvConfig
from octscan_env.errors import ConfigError
from octscan_env.sim.actuation import play_operator
from octscan_env.sim.simulator import STRASSimulator
from octscan_env.sim.tissue import Cylinder


@pytest.mark.parametrize("solver", ["proxqp", "daqp"])
def test_indentation_constraint_bounds_the_worst_case(solver: str) -> None:
    """Objectives pushing hard into the tissue: the step stays within the allowance."""
    rng = np.random.default_rng(0)
    qp = make_solver(solver)
    lb, ub = -np.full(5, 2.0), np.full(5, 2.0)
    for _ in range(30):
        a = rng.normal(size=5)
        pending = rng.uniform(-0.3, 0.3, 5)
        allowance = float(rng.uniform(0.0, 2.0))
        J_r = np.outer(np.array([0.0, 0.0, 1.0]), a)  # (3, 5) so that m' J_r = a for m = z
        push = depth_objective(J_r, np.array([0.0, 0.0, 1.0]), 5.0)  # wants a'dq = -5 (inward)
        free = assemble_qp([(1.0, push), (1e-6, regularization_objective())], [], (lb, ub))
        bounded = assemble_qp(
            [(1.0, push), (1e-6, regularization_objective())],
            [indentation_constraint(a, pending, allowance)],
            (lb, ub),
        )
        x_free = qp.solve(free).x
        x = qp.solve(bounded).x
        assert x is not None and x_free is not None
        assert worst_case_inward(a, pending, x) <= allowance + 1e-5
        assert worst_case_inward(a, pending, x_free) > allowance  # the bound was active


def test_play_operator_step_within_the_bound() -> None:
    """The bound is exact for a play operator: whatever the band position, a joint's realised
    step lies between 0 and its commanded increment (so the pending q_cmd - q is never realised
    by itself), and at the band's edge the whole increment is realised."""
    rng = np.random.default_rng(1)
    for _ in range(200):
        a = rng.normal(size=5)
        width = rng.uniform(0.0, 1.0, 5)
        x = rng.normal(size=5)
        y = x + 0.5 * width * rng.uniform(-1.0, 1.0, 5)  # inside the band
        dq = rng.uniform(-1.0, 1.0, 5)
        realised = play_operator(x + dq, y, width) - y  # (5,)
        assert np.all(realised * dq >= -1e-12) and np.all(np.abs(realised) <= np.abs(dq) + 1e-12)
        assert -a @ realised <= worst_case_inward(a, np.zeros(5), dq) + 1e-12
        edge = x - 0.5 * width * np.sign(dq)  # pushed at the band's edge: all of dq is realised
        np.testing.assert_allclose(play_operator(x + dq, edge, width) - edge, dq, atol=1e-12)


def test_indentation_estimate_integrates_in_contact() -> None:
    """B-scan sensing: in contact the estimate is the last gap seen out of contact plus the tip's
    estimated motion into the tissue since (rigid tissue); model sensing uses the gap as is."""
    est = IndentationEstimate()
    assert est.update(0.3, 1, 10.0) == pytest.approx(-0.3)  # state II: clearance 0.3 mm
    assert est.update(0.0, 2, 10.5) == pytest.approx(0.2)  # 0.5 mm in from 0.3 mm out
    assert est.update(0.0, 2, 11.0) == pytest.approx(0.7)
    assert est.update(0.0, 2, 10.6) == pytest.approx(0.3)  # retracting
    assert est.update(-1.0, 2, 10.6) == pytest.approx(1.0)  # measured deeper wins
    assert est.update(0.5, 1, 9.0) == pytest.approx(-0.5)  # out of contact: a new reference
    assert est.update(0.0, 2, 9.2) == pytest.approx(0.0)  # in contact: at least the gap's 0
    seen = IndentationEstimate(integrate=False)  # model sensing: the gap sees the indentation
    assert seen.update(-0.2, 2, 12.0) == pytest.approx(0.2)


def test_indentation_estimate_out_of_view_dead_reckons_the_clearance() -> None:
    """Nothing within the OCT's view: the gap is a lower bound, raised by the tip's motion away
    since the last bound (rigid tissue); moving back in lowers it, never below the view's bound,
    and a measured gap replaces it."""
    est = IndentationEstimate()
    assert est.update(3.0, 0, 10.0, lower_bound=True) == pytest.approx(-3.0)
    assert est.update(3.0, 0, 9.0, lower_bound=True) == pytest.approx(-4.0)  # 1 mm out
    assert est.update(3.0, 0, 8.5, lower_bound=True) == pytest.approx(-4.5)
    assert est.update(3.0, 0, 9.5, lower_bound=True) == pytest.approx(-3.5)  # 1 mm back in
    assert est.update(3.0, 0, 11.0, lower_bound=True) == pytest.approx(-3.0)  # the view's bound
    assert est.update(2.2, 1, 11.3, lower_bound=False) == pytest.approx(-2.2)  # measured
    assert est.update(0.0, 2, 13.7) == pytest.approx(0.2)  # contact integrates from it
    fresh = IndentationEstimate()  # the bound as such without a history
    assert fresh.update(3.0, 0, 5.0, lower_bound=True) == pytest.approx(-3.0)


# a plane tilted 25 deg and a polyline whose start pose holds the probe tip-up, with the end of
# the bending section 6.7 mm deeper along the normal than the tip and the tip beyond the OCT's view
STEEP_START = {
    "surface": {"point": [0.0, 0.0, 59.65], "normal": [0.2447, -0.2888, -0.9256]},
    "path": {"kind": "polyline", "polyline_px": [[460.3, 229.7], [286.7, 268.5], [309.0, 205.0]]},
}


def test_a_body_point_beyond_its_bound_out_of_the_octs_view_does_not_stall_the_servo() -> None:
    """Vision, the tissue out of the B-scan's view and a point of the body beyond its bound under
    the view's lower bound on the gap: the servo used to step it out for good (each step out left
    the estimate where it was) or, stepped out once, freeze (the point's zero allowance froze the
    joints that lead to the target). The dead-reckoned clearance and the step out of a body point
    at its bound (recover_mm) let it reach the path and scan it.

    The freeze is that of the bound over every joint subset (``play=True``, a robot with play);
    the ideal robot's one-row bound (from_env's default here) has none, with or without the step
    out."""
    env = gym.make("OCTScanVision-v0", config=STEEP_START, schedule="gated")
    probe = QPVisualServo.from_env(env)
    assert not probe.config.play  # the ideal robot
    obs, _ = env.reset(seed=0)
    probe.reset()
    assert obs["contact"].argmax() == 0 and obs["oct_gap"][0] >= 9.99  # nothing in view
    _, guard = probe.guard(obs)
    assert guard.room is not None and int(guard.room.argmin()) > 0 and guard.room.min() < 0.0
    held = run_episode(env, QPVisualServo.from_env(env, recover_mm=0.0, play=True), 0)
    done = run_episode(env, QPVisualServo.from_env(env, play=True), 0)
    assert not held.finished and held.coverage < 0.1
    assert done.finished and done.coverage > 0.95 and done.safety_violations == 0
    for kw in ({"recover_mm": 0.0}, {}):  # one row: no freeze to step out of
        ideal = run_episode(env, QPVisualServo.from_env(env, **kw), 0)
        assert ideal.finished and ideal.coverage > 0.95 and ideal.safety_violations == 0, kw
    env.close()


# a convex wall under a line on which the servo, from the start pose, resolves its redundancy
# otherwise than the feasibility sweep (alpha 0.8 instead of 1.5, the camera at +24 mm instead
# of 0.5) and, 9 samples on, sits with the camera at its +30 mm limit and |n.m| = 0.11 (from the
# start pose of seed 2; 3 of the seeds 0-11 stall so)
OTHER_SPLIT = {
    "surface": {
        "kind": "cylinder",
        "convex": True,
        "point": [0.0, 0.0, 79.39],
        "normal": [0.1671, 0.3146, -0.9344],
        "axis": [-0.2130, 0.9369, 0.2774],
        "radius": 142.79,
    },
    "path": {"kind": "line", "start_xy": [-15.67, -23.24], "direction_deg": 47.42, "length": 44.43},
}


def test_follow_plan_lets_a_servo_stalled_at_a_camera_limit_finish() -> None:
    """The gate closed for stall_steps steps: the servo steers toward the sweep's pose of the
    current target (joint space) until it opens; without it the episode sits at the limit to the
    time limit. Only the steps after such a stall change (the paper's servo never steers)."""
    env = gym.make("OCTScan-v0", config=OTHER_SPLIT, schedule="gated")
    stalled = run_episode(env, QPVisualServo.from_env(env, follow_plan=False), 2)
    assert not stalled.finished and stalled.coverage < 0.5
    servo = QPVisualServo.from_env(env)
    done = run_episode(env, servo, 2)
    assert done.finished and done.coverage > 0.95 and done.safety_violations == 0
    paper = QPVisualServo.from_env(env, config=ServoConfig.paper())
    obs, _ = env.reset(seed=2)
    paper._closed = paper.config.stall_steps  # stalled: the paper's servo still never steers
    paper.compute(obs)
    assert paper.qp.posture is None and not paper.last_info["follow_plan"]
    free = QPVisualServo(env.unwrapped.cfg.robot, env.unwrapped.cfg.camera)
    free._closed = free.config.stall_steps  # stalled, but built without an env: no plan
    assert free.plan_pose({"progress": np.zeros(1)}) is None
    servo._closed = servo.config.stall_steps
    obs, _ = env.reset(seed=0)
    pose = servo.plan_pose(obs)
    np.testing.assert_allclose(pose, env.unwrapped.feasibility.path_q[0])
    env.close()


# a convex wall under an ellipse where the servo, 26 samples on, presses the probe 2 mm in (its
# bound: delta_max - delta_margin) with the camera at both limits; the image task pushing in and
# the depth task pulling out balance at the bound's zero allowance (from seed 71087 of
# scenario="random", OCTScan-v0)
PRESSED_STALL = {
    "surface": {
        "kind": "cylinder",
        "convex": True,
        "point": [0.0, 0.0, 70.50],
        "normal": [0.1965, 0.2874, -0.9374],
        "axis": [-0.8547, -0.4184, -0.3074],
        "radius": 160.87,
    },
    "path": {"kind": "ellipse", "start_xy": [-32.72, 7.02], "semi_axes": [28.88, 17.22]},
}


def test_a_servo_stalled_in_contact_at_its_bound_steps_out_and_finishes() -> None:
    """Stalled (follow_plan steering) with the tip at its indentation bound in contact, the QP's
    optimum is no motion at all, and the plan's posture never moves it; stall_retreat_mm steps
    the probe out so the servo reaches the plan's branch and scans the path.

    That optimum is the bound over every joint subset's (``play=True``, a robot with play); the
    ideal robot's one-row bound (from_env's default here) lets the probe slide along the wall at
    its bound, with or without the step out."""
    env = gym.make("OCTScan-v0", config=PRESSED_STALL, schedule="gated")
    held = run_episode(env, QPVisualServo.from_env(env, stall_retreat_mm=0.0, play=True), 0)
    assert not held.finished and held.coverage < 0.3 and held.safety_violations == 0
    done = run_episode(env, QPVisualServo.from_env(env, play=True), 0)
    assert done.finished and done.coverage > 0.95 and done.safety_violations == 0
    for kw in ({"stall_retreat_mm": 0.0}, {}):  # one row: no stall to step out of
        ideal = run_episode(env, QPVisualServo.from_env(env, **kw), 0)
        assert ideal.finished and ideal.coverage > 0.95 and ideal.safety_violations == 0, kw
    env.close()


# a lumen wall of radius 64 mm (near the scene space's 60 mm) under a short polyline: with the
# camera at its -30 mm limit the rigid probe lies along the wall, which rises toward it; the
# planar bound let it enter by 3.06 mm while the tip stayed 0.4 mm off the tissue (from seed
# 73099 of scenario="random", OCTScan-v0)
LUMEN_BODY = {
    "surface": {
        "kind": "cylinder",
        "convex": False,
        "point": [0.0, 0.0, 63.54],
        "normal": [0.0143, 0.2980, -0.9545],
        "axis": [-0.5750, -0.7785, -0.2516],
        "radius": 63.83,
    },
    "path": {
        "kind": "polyline",
        "polyline_px": [[344.81, 351.91], [328.24, 362.16], [287.14, 252.09]],
    },
}


def test_the_body_bound_allows_for_a_concave_walls_rise() -> None:
    """guarded_points with the wall's shape operator S puts each body sample u'Su/2 deeper than
    the planar bound (u its tangent offset from the tip), and nothing at the tip; on a lumen
    wall the planar bound alone lets the probe body through the 3 mm limit, the curved one
    finishes the path with no violation."""
    env = gym.make("OCTScan-v0", config=LUMEN_BODY, schedule="gated")
    kin = QPVisualServo.from_env(env).kin
    q = np.array([-0.3, 1.45, 88.0, -30.0, 9.0])
    m = np.array([0.0143, 0.2980, -0.9545])
    m /= np.linalg.norm(m)
    e = np.cross([-0.5750, -0.7785, -0.2516], m)
    S = np.outer(e, e) / 63.83 / float(e @ e)  # concave: the wall rises along e
    flat = guarded_points(kin, q, m)
    curved = guarded_points(kin, q, m, shape=S)
    assert curved[0] == flat[0] and curved[2] == flat[2]  # the rates and distances unchanged
    pose = kin.instrument_pose(q[:3])
    pts = kin.centre_line(q[:3], pose)[1:]  # the guarded samples after the channel exit
    w = np.vstack([pts[-1:], pts[:-1]]) - pose.tip  # (P, 3) tip first, as guarded_points
    u = w - np.outer(w @ m, m)
    rise = 0.5 * np.einsum("ij,jk,ik->i", u, S, u)
    np.testing.assert_allclose(np.subtract(curved[1], flat[1]), rise, atol=1e-9)
    assert abs(curved[1][0] - flat[1][0]) < 1e-12 and rise.max() > 1.0  # the far end: mm above
    through = run_episode(env, QPVisualServo.from_env(env, wall_curvature=False), 0)
    assert through.safety_violations == 1 and not through.finished
    done = run_episode(env, QPVisualServo.from_env(env), 0)
    assert done.finished and done.coverage > 0.95 and done.safety_violations == 0
    env.close()


# a 130 mm convex wall under a 27 mm line (from seed 77058 of scenario="random", OCTScan-v0): the
# planar bound put the body samples far from the tip up to 1.5 mm deeper than the wall, which
# falls away from them; one at its bound froze the approach, and once the gate opened the tip
# trailed the targets 1.2 mm inside the tissue (coverage 0.22)
CONVEX_BODY = {
    "surface": {
        "kind": "cylinder",
        "convex": True,
        "point": [0.0, 0.0, 62.05],
        "normal": [0.4475, -0.1619, -0.8795],
        "axis": [-0.8916, -0.1567, -0.4248],
        "radius": 129.8,
    },
    "path": {"kind": "line", "start_xy": [9.28, -15.27], "direction_deg": 87.77, "length": 26.9},
}


def test_the_body_bound_allows_for_a_convex_walls_fall() -> None:
    """On a convex wall the body samples sit u'Su/2 higher than the planar bound says (S < 0
    across the axis; the wall falls away faster still, so the bound stays conservative): with the
    planar bound the servo stalls at a body sample's bound and trails the targets inside the
    tissue, with the convex one it covers the path, in every episode, with no violation.

    The stall is that of the bound over every joint subset (``play=True``, a robot with play);
    with the ideal robot's one-row bound (from_env's default here) both cover the path."""
    env = gym.make("OCTScan-v0", config=CONVEX_BODY, schedule="gated")
    servo = QPVisualServo.from_env(env)
    obs, _ = env.reset(seed=0)
    S = servo.wall_shape(obs, convex=True)
    assert S is not None and np.linalg.eigvalsh(S)[0] < -0.5 / 129.8  # the wall falls away
    assert servo.wall_shape(obs) is None  # the concave-only prior of the tilt rule
    planar = [
        run_episode(
            env,
            QPVisualServo.from_env(env, convex_curvature=False, play=True, contact_retract=False),
            s,
        )
        for s in (2, 3)
    ]
    assert all(r.coverage < 0.5 for r in planar)
    for kw in ({"play": True}, {}, {"convex_curvature": False}):
        for s in (2, 3, 4, 5) if kw else (2, 3):
            r = run_episode(env, QPVisualServo.from_env(env, **kw), s)
            assert r.finished and r.coverage > 0.95 and r.safety_violations == 0, (kw, s)
    env.close()


def test_the_plan_is_followed_in_the_bending_form_nearest_the_servo() -> None:
    """(alpha + pi, -beta) bends the section alike: the plan's pose is steered to in the form
    nearest the servo's joints, within the joint limits, so a servo on the mirrored branch is not
    pulled across the straight section (seed 70047 of the backlash-vision random scenes sat at
    |n.m| = 0.18 from sample 11 to the time limit so)."""
    env = gym.make("OCTScan-v0")
    servo = QPVisualServo.from_env(env)
    kin = servo.kin
    for alpha, beta in ((1.68, -1.33), (-0.4, 0.9), (5.5, 1.9)):
        a, b = servo._nearest_bending(alpha, beta, alpha - math.pi + 0.2, -beta)
        assert a == pytest.approx(alpha - math.pi) and b == pytest.approx(-beta)
        p, m = kin.instrument_pose([alpha, beta, 60.0]), kin.instrument_pose([a, b, 60.0])
        np.testing.assert_allclose(m.tip, p.tip, atol=1e-9)
        np.testing.assert_allclose(m.direction, p.direction, atol=1e-12)
    # alpha - pi = -4.86 lies below the -4.71 limit: the nearest allowed form is the plan's own
    assert servo._nearest_bending(-1.72, 0.5, -4.8, -0.5) == (-1.72, 0.5)
    assert servo._nearest_bending(0.3, 0.5, 0.1, 0.4) == (0.3, 0.5)  # already nearest
    env.close()
    bv = gym.make("OCTScanBacklashVision-v0", scenario="random", schedule="gated")
    rec = run_episode(bv, QPVisualServo.from_env(bv), 70047)
    assert rec.finished and rec.coverage > 0.95 and rec.safety_violations == 0
    bv.close()


def _in_contact(env_id: str = "OCTScan-v0", **kw: object) -> tuple[gym.Env, dict, QPVisualServo]:
    env = gym.make(env_id, **kw)
    pol = QPVisualServo.from_env(env)
    obs, _ = env.reset(seed=3)
    for _ in range(40):
        obs, *_ = env.step(pol.predict(obs)[0])
    return env, obs, pol


def test_hold_tracks_the_predicted_image_and_keeps_the_bound() -> None:
    """A missed detection: the servo chases the image position dead-reckoned from the joint
    estimate (not the stale one), and its step stays within the fresh OCT gap's allowance."""
    env, obs, pol = _in_contact()
    q_then = np.asarray(obs["q"], dtype=float)
    px_then = np.asarray(obs["probe_px"], dtype=float)
    pol.compute(obs)  # a detected step: the dead reckoning's reference
    stale = dict(obs)
    stale["detected"] = np.zeros(1, dtype=np.float32)
    moved = q_then + np.array([0.0, 0.0, 0.0, 1.5, -1.0])  # camera moved 1.5 / -1 mm since
    stale["q"] = moved.astype(np.float32)
    stale["q_cmd"] = moved.astype(np.float32)
    dq = pol.compute(stale)
    assert pol.last_info["hold"]
    jac = pol.kin.jacobians(moved)
    predicted = px_then + jac["J"] @ (moved - q_then)  # first order of the dead reckoning
    e = predicted - np.asarray(stale["target_px"], dtype=float)
    assert pol.last_info["e_i"] == pytest.approx(float(np.hypot(*e)), rel=0.05)
    rates, _, _ = probe_rates(pol.kin, moved, pol.normal.value)
    tip_allowance = pol.last_info["allowance_mm"][0]
    assert worst_case_inward(rates[0], np.zeros(5), dq) <= tip_allowance + 1e-6
    env.close()


def test_point_beyond_its_bound_steps_out() -> None:
    """Indentation measured beyond the limit (delta_max - margin): the step moves the tip out by
    retreat_mm (nominally) and nothing into the tissue, rather than freezing: no joint alone on
    a robot with play (``play=True``), the step as a whole on the ideal robot (from_env's)."""
    env, obs, pol = _in_contact()
    deep = dict(obs)
    deep["oct_gap"] = np.array([-2.6], dtype=np.float32)  # 2.6 mm in, the limit is 2 mm
    deep["contact"] = np.array([0.0, 0.0, 1.0], dtype=np.float32)
    assert not pol.config.play  # the ideal robot
    for servo in (QPVisualServo.from_env(env, play=True), pol):
        servo.reset()
        dq = servo.compute(deep)
        assert not servo.last_info["solver_failed"]
        assert servo.last_info["allowance_mm"][0] == 0.0
        m = servo.normal.value
        rates, _, _ = probe_rates(servo.kin, np.asarray(deep["q"], dtype=float), m)
        assert rates[0] @ dq >= servo.config.retreat_mm - 1e-6  # out by retreat_mm (< 0.6 excess)
        if servo.config.play:
            assert worst_case_inward(rates[0], np.zeros(5), dq) <= 1e-6
    env.close()


def test_a_drifted_indentation_estimate_at_its_bound_backs_out_until_a_gap_is_seen() -> None:
    """Vision integrates the indentation in contact from the joint estimate, an upper bound that
    drifts: at its bound the probe backs out by recover_mm a step, in contact, instead of holding
    there for good, and stops doing so once the OCT sees a gap (the estimate's reset)."""
    env, obs, _ = _in_contact()
    pol = QPVisualServo.from_env(env, integrate_indentation=True)
    pol.reset()
    touch = dict(obs)
    touch["contact"] = np.array([0.0, 0.0, 1.0], dtype=np.float32)
    touch["oct_gap"] = np.array([0.0], dtype=np.float32)
    pol.compute(touch)  # first contact: the reference of the integration
    lim = pol.config.delta_max - pol.config.delta_margin
    _, depth0 = pol.indentation._ref
    pol.indentation._ref = (lim - 0.005, depth0)  # drifted to 5 um below the bound
    dq = pol.compute(touch)
    assert pol.last_info["indentation_est"] == pytest.approx(lim - 0.005, abs=1e-6)
    rates, _, _ = probe_rates(pol.kin, np.asarray(touch["q"], dtype=float), pol.normal.value)
    assert rates[0] @ dq >= pol.config.recover_mm - 1e-6  # out, though within the bound
    dq2 = pol.compute(touch)  # still in contact: still backing out
    assert rates[0] @ dq2 >= pol.config.recover_mm - 1e-3
    seen = dict(touch)
    seen["contact"] = np.array([0.0, 1.0, 0.0], dtype=np.float32)
    seen["oct_gap"] = np.array([0.4], dtype=np.float32)
    pol.compute(seen)
    assert not pol._recovering and pol.indentation.value == pytest.approx(-0.4)
    off = QPVisualServo.from_env(env, integrate_indentation=True, recover_mm=0.0)
    with pytest.raises(ConfigError, match="recover_mm"):
        QPVisualServo.from_env(env, recover_mm=1.0)  # above retreat_mm
    assert off.config.recover_mm == 0.0
    env.close()


def test_hold_never_moves_inward_beyond_the_limit_under_dropout() -> None:
    """Closed loop at dropout 0.5 on the backlash robot: no step of a hold is deeper than the
    bound (the env measures the true indentation), and holds do not stop the path."""
    env = gym.make("OCTScanBacklash-v0", camera_estimate="true", dropout_prob=0.5)
    pol = QPVisualServo.from_env(env)
    obs, _ = env.reset(seed=7)
    pol.reset()
    holds, deepest, advanced = 0, 0.0, 0
    for _ in range(250):
        obs, _, term, trunc, info = env.step(pol.predict(obs)[0])
        holds += bool(pol.last_info["hold"])
        deepest = max(deepest, float(info["errors"]["shaft_penetration_mm"]))
        advanced = int(info["target_index"])
        if term or trunc:
            break
    assert holds > 50
    assert deepest <= pol.config.delta_max - 0.5 * pol.config.delta_margin
    assert advanced > 50
    env.close()


def test_safe_servo_finishes_an_easy_backlash_episode() -> None:
    env = gym.make("OCTScanBacklash-v0", camera_estimate="true")
    pol = QPVisualServo.from_env(env)
    rec = run_episode(env, pol, seed=10002)
    assert rec.finished and rec.coverage > 0.9 and rec.safety_violations == 0
    env.close()


def test_latency_prediction_recovers_the_current_state() -> None:
    """Ideal robot, one step late: q + last increment is the true q; pixels to first order (on
    the trajectory of the servo without contact_retract, whose steps into contact are larger:
    the prediction is what is tested here)."""
    env = gym.make("OCTScan-v0", backlash={"sensing_latency": 1})
    pol = QPVisualServo.from_env(env, contact_retract=False)
    assert pol.config.latency_steps == 1
    obs, _ = env.reset(seed=5)
    base = env.unwrapped
    stale_err, pred_err = [], []
    for _ in range(40):
        obs, *_ = env.step(pol.predict(obs)[0])
        pred = predict_latency(obs, pol.kin, pol.config.range_mm, pol.config.contact_tol)
        s = base.state
        np.testing.assert_allclose(pred["q"], s.q_true, atol=1e-4)  # float32 observation
        true_px = np.array(base.kin.project_point(s.tip))
        stale_err.append(np.linalg.norm(np.asarray(obs["probe_px"], dtype=float) - true_px))
        pred_err.append(np.linalg.norm(pred["probe_px"] - true_px))
    assert np.mean(pred_err) < 0.2 * np.mean(stale_err)
    env.close()


def test_paper_config_switches_everything_off() -> None:
    c = ServoConfig.paper()
    assert not c.safety and ServoConfig().safety


def test_shaft_penetration_in_concave_cylinder() -> None:
    """Probe bent 90 deg (rigid probe perpendicular to the channel), tip touching the wall of a
    lumen whose axis is the channel axis: the straight part sits at the known lateral distance."""
    sim = STRASSimulator(EnvConfig())
    kin = sim.kin
    rob = kin.robot
    q = np.array([0.0, math.pi / 2, 10.0, 0.0, 0.0])
    pose = kin.instrument_pose(q[:3])
    R_big, r = 60.0, rob.sheath_radius
    ch_y = kin.ch2cam_R @ np.array([0.0, 1.0, 0.0])  # radial direction at the tip
    ch_z = kin.ch2cam_R @ np.array([0.0, 0.0, 1.0])  # cylinder axis: the channel axis
    center = pose.tip + (R_big - r) * ch_y  # the tip is R - r from the axis: just touching
    sim.surface = Cylinder(pose.tip - r * ch_y, ch_y, ch_z, R_big, convex=False)
    assert np.allclose(sim.surface.center, center)
    st = sim.reset(q, np.random.default_rng(0))
    lateral = rob.bend_length * (1 - math.cos(q[1])) / q[1] + rob.probe_length  # x of the tip
    expected = math.hypot(lateral, R_big - r) - (R_big - r)
    assert expected > 3.0  # deeper than delta_max: a command the contact model must not hide
    assert st.commanded_penetration == pytest.approx(expected, rel=1e-9)
    assert st.penetration == pytest.approx(0.0, abs=1e-9)  # the tip alone touches only
    # the deepest point sets the contact: the instrument deflects, the tissue takes kappa of it
    kappa = sim.cfg.contact.kappa
    assert st.indentation == pytest.approx(kappa * expected, rel=1e-9)
    assert st.shaft_penetration == pytest.approx(kappa * expected, rel=1e-6)


def test_shaft_penetration_is_reported_and_a_violation() -> None:
    env = gym.make("OCTScan-v0")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(5))
    assert info["errors"]["shaft_penetration_mm"] >= info["indentation_mm"] - 1e-9
    assert "commanded_penetration_mm" in info
    env.close()


def test_table1_json_reports_violation_episodes() -> None:
    from baselines.table1 import format_table1, table1

    res = table1(episodes=1, psis=(0,), progress=False)
    row = res["rows"][0]
    assert isinstance(row["safety_violations"], int)
    assert row["safety_violations"] == len(row["safety_violation_seeds"])
    assert res["servo"] == "paper"
    assert "violations" in format_table1(res)


def test_normal_filter_only_where_the_normal_is_noisy() -> None:
    """Only the cone disturbance (psi) is filtered: the exact (model) or board (vision) normal
    would only be lagged by a running mean, along a curved path or after a board re-fit."""
    assert QPVisualServo.from_env(gym.make("OCTScan-v0")).config.normal_filter == 1.0
    noisy = gym.make("OCTScanBacklash-v0", psi_deg=33.0)
    assert QPVisualServo.from_env(noisy).config.normal_filter < 1.0
    vision = gym.make("OCTScanVision-v0")
    assert QPVisualServo.from_env(vision).config.normal_filter == 1.0


def test_safe_servo_finishes_a_convex_cylinder_scene() -> None:
    """A random convex-cylinder scene on which the filtered normal stalled the gate at 0.16."""
    env = gym.make("OCTScan-v0", scenario="random", schedule="gated")
    rec = run_episode(env, QPVisualServo.from_env(env), 10050)
    assert env.unwrapped.scene_info["surface"]["kind"] == "cylinder"
    assert rec.finished and rec.coverage > 0.98 and rec.safety_violations == 0


def test_the_recovery_lets_a_drifted_vision_episode_finish() -> None:
    """Seed 10021 of the backlash-vision random scenes: without the recovery the drifted estimate
    holds the probe at its bound from sample 11 to the time limit; with it the path is scanned.
    (The stalled servo's step out, stall_retreat_mm, also frees it, 100 steps later, and so does
    contact_retract, which takes the indentation out: off here.)"""
    env = gym.make("OCTScanBacklashVision-v0", scenario="random")
    held = run_episode(
        env,
        QPVisualServo.from_env(env, recover_mm=0.0, stall_retreat_mm=0.0, contact_retract=False),
        10021,
    )
    done = run_episode(env, QPVisualServo.from_env(env), 10021)
    assert not held.finished and held.coverage < 0.5
    assert done.finished and done.coverage > 0.9 and done.safety_violations == 0
    env.close()


def test_the_bound_has_one_row_on_the_ideal_robot_and_every_subset_under_play() -> None:
    """from_env bounds the step as commanded on the ideal robot (``play=False``: one row per
    guarded point) and over every joint subset on the backlash robot. Under the normal
    disturbance of Table I (psi = 33 deg, the paper's scene, timed) the subsets froze the tip at
    its bound on the tilted plane for ~100 steps, where sliding along the tissue needs a joint
    that alone moves it in; the one row scans the path, with no violation. (contact_retract, off
    in the frozen servo, frees the subsets too.)"""
    assert not QPVisualServo.from_env(gym.make("OCTScan-v0")).config.play
    assert QPVisualServo.from_env(gym.make("OCTScanBacklash-v0")).config.play
    env = gym.make("OCTScan-v0", psi_deg=33.0)
    frozen = run_episode(env, QPVisualServo.from_env(env, play=True, contact_retract=False), 0)
    one_row = run_episode(env, QPVisualServo.from_env(env), 0)
    assert frozen.coverage < 0.5 and frozen.safety_violations == 0
    assert one_row.coverage > 0.95 and one_row.safety_violations == 0
    env.close()


# a 191 mm lumen wall under a circle (a concave-only draw of scenario="random", seed 60008; the
# wall of docs/results/safety_sweep_concave_r191.json)
LUMEN_191 = {
    "surface": {
        "kind": "cylinder",
        "convex": False,
        "point": [0.0, 0.0, 64.2895],
        "normal": [-0.14105, 0.015066, -0.98989],
        "axis": [-0.27846, -0.96012, 0.025065],
        "radius": 190.833,
    },
    "path": {"kind": "circle", "start_xy": [-10.24397, -7.06998], "radius": 14.17880},
}


def test_the_normal_filter_is_carried_along_a_turning_normal() -> None:
    """A normal turning at a constant rate: the plain running mean lags it by about
    rate (1 - w) / w; carried along by the predicted turn (``shift``) it does not."""
    w, rate = 0.03, 0.005  # [-], [rad / step]
    plain, carried = NormalFilter(w), NormalFilter(w)
    prev = None
    for k in range(400):
        m = np.array([math.sin(rate * k), 0.0, -math.cos(rate * k)])
        plain.update(m)
        carried.update(m, None if prev is None else m - prev)
        prev = m
    lag = math.acos(float(plain.value @ m))
    assert lag == pytest.approx(rate * (1 - w) / w, rel=0.05)
    assert math.acos(min(1.0, float(carried.value @ m))) < 1e-6
    assert carried.spread < 1e-6  # no noise: nothing to spread


def test_a_normal_turning_along_a_lumen_wall_does_not_let_the_body_in() -> None:
    """psi = 62 deg on the 191 mm lumen wall, the ideal robot: the plain mean of the disturbed
    normal lagged the wall's turn by ~8 deg, beyond the bound's two spreads, and the body entered
    the wall by 3.04 mm (seed 10005 of the safety sweep); carried along by -S dp it scans the
    path with the body under 2 mm."""
    env = gym.make("OCTScan-v0", config=LUMEN_191, psi_deg=62.0)
    lagged = run_episode(
        env, QPVisualServo.from_env(env, normal_transport=False, contact_retract=False), 10005
    )
    carried = run_episode(env, QPVisualServo.from_env(env), 10005)
    assert lagged.safety_violations > 0
    assert carried.safety_violations == 0 and carried.finished and carried.coverage > 0.95
    assert carried.max_shaft_penetration < 2.0
    env.close()


def test_in_contact_the_servo_takes_out_the_indentation() -> None:
    """contact_retract: the paper's eta_III (-0.1 mm) let the image task hold the tip ~1.1 mm in
    the tissue on the backlash robot, past coverage's 1 mm (held-out random scenes 86061 and
    86031, coverage 0.76 each); asking the depth task for the whole estimated indentation
    scans them, with less indentation and no violation."""
    env = gym.make("OCTScanBacklash-v0", scenario="random")
    on = QPVisualServo.from_env(env)
    off = QPVisualServo.from_env(env, contact_retract=False)
    assert on.config.contact_retract and not off.config.contact_retract
    for seed in (86061, 86031):
        old, new = run_episode(env, off, seed), run_episode(env, on, seed)
        assert old.coverage < 0.8 and old.max_indentation > 1.0
        assert new.finished and new.coverage > 0.95 and new.safety_violations == 0
        assert new.max_indentation < old.max_indentation
    obs, _ = env.reset(seed=86061)
    assert on.guard(obs)[1].retract == 0.0  # not in contact: eta as the paper's


def test_under_latency_the_retraction_is_the_predicted_indentation() -> None:
    """With one step of sensing latency the gap is a step old: the indentation to take out is
    the one predicted after the last increment (predict_latency), else a retraction already
    commanded is asked for twice (the one-step-latency sweep on OCTScanBacklash-v0: 32 of 40
    finished, coverage 0.926, against 40 and 0.970 with the prediction)."""
    _env, obs, pol = _in_contact("OCTScanBacklash-v0", backlash={"sensing_latency": 1})
    assert pol.config.latency_steps == 1
    o = {k: np.array(v, dtype=float) for k, v in obs.items()}
    o["contact"] = np.array([0.0, 0.0, 1.0])
    o["oct_gap"] = np.array([-0.6])  # 0.6 mm in, a step ago
    jac = pol.kin.jacobians(o["q"])
    m = o["normal"] / np.linalg.norm(o["normal"])
    rate = m @ jac["J_r"]  # (5,) gap change per joint step
    o["prev_action"] = 0.2 * rate / float(rate @ rate)  # the last step took 0.2 mm out
    assert pol.guard(o)[1].retract == pytest.approx(0.4, abs=1e-9)
    o["prev_action"] = 0.0 * rate
    pol.reset()
    assert pol.guard(o)[1].retract == pytest.approx(0.6, abs=1e-9)
    o["prev_action"] = 1.0 * rate / float(rate @ rate)  # out of the tissue by now: no retraction
    pol.reset()
    assert pol.guard(o)[1].retract == 0.0
