"""The servo's speed paths (issue 10) equal their references: the float assembly of
:class:`baselines.servo_qp.ServoQP` for any weights and a tilted channel (bit for bit), DAQP on
the stacked bounds, the float clip, and the analytic centre-line rates of the safety layer."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
from test_fast_paths import _reference_problem, _same

import octscan_env  # noqa: F401
from baselines.qp import DAQPSolver, QpsolversSolver, clip_box
from baselines.safety import probe_rates
from baselines.servo import QPVisualServo, ServoConfig
from octscan_env.config import EnvConfig
from octscan_env.sim.kinematics import Kinematics


def _observations(env_id: str, n: int, seed: int) -> list[dict[str, np.ndarray]]:
    env = gym.make(env_id)
    pol = QPVisualServo.from_env(env, solver="daqp")
    obs, _ = env.reset(seed=seed)
    out = []
    for _ in range(n):
        out.append(obs)
        obs, _, term, trunc, _ = env.step(pol.predict(obs)[0])
        if term or trunc:
            obs, _ = env.reset()
            pol.reset()
    env.close()
    return out


@pytest.mark.parametrize(
    ("weights", "tilt"),
    [
        ({"chi_o": 2.5, "chi_i": 0.3, "chi_d": 4.0, "chi_c": 3e-4, "chi_a": 2e-6}, 0.0),
        ({}, 0.2),  # a tilted channel: the general path of Kinematics.jacobians
    ],
)
def test_float_assembly_is_bit_identical(weights: dict[str, float], tilt: float) -> None:
    cfg = EnvConfig()
    robot = dataclasses.replace(cfg.robot, channel_tilt=tilt)
    pol = QPVisualServo(robot, cfg.camera, ServoConfig(**weights), solver="daqp")
    for obs in _observations("OCTScan-v0", 40, 7):
        for relax in (False, True):
            ref = _reference_problem(pol, obs, relax, None)
            fast, _ = pol.build_problem(obs, relax)
            for f in ("P", "q", "G", "h", "lb", "ub"):
                assert _same(getattr(fast, f), getattr(ref, f)), f


def test_daqp_reads_the_stacked_bounds_only() -> None:
    """``lb``, ``ub`` and ``h`` are views of DAQP's stacked bounds: solving leaves them as
    built, and gives qpsolvers' daqp solution."""
    env = gym.make("OCTScanBacklash-v0")
    pol = QPVisualServo.from_env(env, solver="daqp")
    direct, via = DAQPSolver(), QpsolversSolver("daqp")
    for obs in _observations("OCTScanBacklash-v0", 40, 2):
        o2, g = pol.guard(obs)
        for guard in (None, g, g.with_cuts(None)):
            problem, _ = pol.build_problem(o2, False, guard)
            before = [getattr(problem, f).copy() for f in ("lb", "ub", "h")]
            res = direct.solve(problem)
            for f, b in zip(("lb", "ub", "h"), before, strict=True):
                assert np.array_equal(getattr(problem, f), b), f
            ref = via.solve(problem)
            assert (res.x is None) == (ref.x is None)
            if res.x is not None:
                assert np.array_equal(res.x, ref.x)
                assert np.array_equal(res.solution.z, ref.solution.z)


def test_clip_box_is_numpys_clip() -> None:
    rng = np.random.default_rng(3)
    for _ in range(300):
        lb = rng.uniform(-1, 0, 5)
        ub = lb + rng.uniform(0, 1, 5)
        x = rng.uniform(-1.5, 1.5, 5)
        x[rng.integers(5)] = rng.choice([0.0, -0.0, lb[0]])
        lb[rng.integers(5)] = rng.choice([0.0, -0.0])
        ub = np.maximum(ub, lb)
        ref = np.clip(x, lb, ub)
        assert _same(np.array(clip_box(x, (lb.tolist(), ub.tolist()))), ref)


def _fd_rates(kin: Kinematics, q: np.ndarray, m: np.ndarray, h: float) -> np.ndarray:
    """``m' J_p`` (P, 5) by central differences of :meth:`Kinematics.centre_line` (tip first)."""

    def line(x: np.ndarray) -> np.ndarray:
        pts = kin.centre_line(x, kin.instrument_pose(x))[1:]
        return np.vstack([pts[-1:], pts[:-1]])  # (P, 3)

    cols = []
    for k in range(3):
        dq = np.zeros(3)
        dq[k] = h
        cols.append((line(q[:3] + dq) - line(q[:3] - dq)) @ m / (2.0 * h))  # (P,)
    P = len(cols[0])
    return np.column_stack([*cols, np.full(P, m[0]), np.full(P, m[1])])


@pytest.mark.parametrize("tilt", [0.0, 0.3])
def test_analytic_probe_rates_match_central_differences(tilt: float) -> None:
    cfg = EnvConfig()
    kin = Kinematics(dataclasses.replace(cfg.robot, channel_tilt=tilt), cfg.camera)
    rng = np.random.default_rng(4)
    for i in range(200):
        q = rng.uniform([-3, -1.5, 5, -20, -20], [3, 1.5, 80, 20, 20])
        near_zero = i % 4 == 0
        if near_zero:
            q[1] = rng.uniform(-1e-6, 1e-6)  # the series branch of the curvature functions
        m = rng.normal(size=3)
        m /= np.linalg.norm(m)
        a, below, dist = probe_rates(kin, q, m)
        # a wide step near beta = 0 (the general formula cancels there), truncation ~h^2
        ref = _fd_rates(kin, q, m, 1e-3 if near_zero else 1e-5)
        np.testing.assert_allclose(a, ref, rtol=0, atol=1e-4 if near_zero else 1e-7)
        pts = kin.centre_line(q[:3], kin.instrument_pose(q[:3]))[1:]
        pts = np.vstack([pts[-1:], pts[:-1]])
        np.testing.assert_allclose(below, (pts[0] - pts) @ m, rtol=0, atol=1e-12)
        np.testing.assert_allclose(dist, np.linalg.norm(pts[0] - pts, axis=1), atol=1e-12)
