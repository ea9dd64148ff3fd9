"""Concave walls: the sweep tilts the probe off the wall, the safe servo follows that tilt."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import octscan_env  # noqa: F401
from baselines.rollout import run_episode
from baselines.servo import PARALLEL_AFTER_STEPS, QPVisualServo
from octscan_env.errors import UnreachableError
from octscan_env.sim.feasibility import (
    BODY_TOL,
    TILT_FRACTION,
    TILT_GOAL,
    _body_depth,
    check_scene,
)
from octscan_env.sim.tissue import Cylinder, shape_operator

# a lumen wall (R = 150 mm) under a small circle: lying flat (n.m = 0) the probe's back would sit
# up to ~1.7 mm in the wall where it runs across the axis; tilted by |n.m| <= 0.075 it clears it
_CIRCLE = {"kind": "circle", "start_xy": (-8.130916087958958, -7.884475710326356)}
_WALL = {
    "kind": "cylinder",
    "point": (0.0, 0.0, 57.65675119783837),
    "normal": (-0.059714579775799866, -0.1810512372932679, -0.9816591151905922),
    "axis": (1.0, 0.0, 0.0),
    "convex": False,
}
CONCAVE_R150 = {
    "surface": {**_WALL, "radius": 150.0},
    "path": {**_CIRCLE, "radius": 12.925897814554668},
}
CONCAVE_R100 = {"surface": {**_WALL, "radius": 100.0}, "path": CONCAVE_R150["path"]}


def _untilted_depth(env: gym.Env) -> float:
    """[mm] deepest body penetration along the sweep without the body check (n.m = 0)."""
    u = env.unwrapped
    tc = u.cfg.task
    feas = check_scene(u.kin, u.task.targets, u.task.normals, tc.start_height, tc.e_o_threshold)
    assert not feas.path_tilt.any()
    return max(_body_depth(u.kin, u.sim.surface, q) for q in feas.path_q)


def test_concave_wall_is_scanned_with_the_probe_tilted_off_it() -> None:
    env = gym.make("OCTScan-v0", config=CONCAVE_R150)
    u = env.unwrapped
    f, kin, surf = u.feasibility, u.kin, u.sim.surface
    assert _untilted_depth(env) > BODY_TOL + 1.0  # lying flat the body would enter the wall
    e_o = u.cfg.task.e_o_threshold
    tilt = f.path_tilt
    assert tilt.shape == (u.task.n,) and not tilt.flags.writeable
    assert tilt.min() >= -TILT_FRACTION * e_o - 1e-12 and tilt.max() <= 0.0
    assert (tilt < 0).mean() > 0.3  # the probe is tilted over a real part of the lap
    for q, t, m in zip(f.path_q, tilt, u.task.normals, strict=True):
        n = kin.instrument_pose(q[:3]).direction
        assert float(n @ m) == pytest.approx(t, abs=1e-3)  # the pose has the planned tilt
        depth = _body_depth(kin, surf, q)
        assert depth <= BODY_TOL
        if t > -TILT_FRACTION * e_o + 1e-9 and t < 0:  # the least tilt reaching the goal
            assert depth <= TILT_GOAL + 0.02
    assert f.summary()["tilt_max"] == pytest.approx(-tilt.min())


def test_concave_wall_too_tight_for_the_tilt_is_refused() -> None:
    """R = 100 mm: the largest tilt (0.75 e_o,t) leaves the body ~1 mm in the wall."""
    with pytest.raises(UnreachableError, match="instrument body would enter the tissue by"):
        gym.make("OCTScan-v0", config=CONCAVE_R100)


class _Body:
    """Deepest body penetration beyond the tip's (the commanded pose, before deflection)."""

    def __init__(self) -> None:
        self.excess = -np.inf
        self.shaft = 0.0

    def before_step(self, env: gym.Env, step: int) -> None: ...

    def after_step(self, env: gym.Env, info: dict) -> None:
        sim = env.unwrapped.sim
        body = _body_depth(sim.true_kin, sim.surface, sim.state.q_true)
        self.excess = max(self.excess, body - sim.state.penetration)
        self.shaft = max(self.shaft, float(info["errors"]["shaft_penetration_mm"]))


@pytest.mark.parametrize("follow", [True, False])
def test_safe_servo_follows_the_tilt(follow: bool) -> None:
    env = gym.make("OCTScan-v0", config=CONCAVE_R150, schedule="gated")
    pol = QPVisualServo.from_env(env, follow_tilt=follow)
    body = _Body()
    rec = run_episode(env, pol, 10000, hooks=body)
    if follow:  # the body stays where the sweep put it: within BODY_TOL of the tip's depth
        assert rec.finished and rec.coverage >= 0.95 and rec.safety_violations == 0
        assert body.excess <= BODY_TOL and body.shaft < 0.5
    else:  # lying flat the body presses the wall and lifts the tip, which the servo chases
        assert body.excess > BODY_TOL + 0.5


# held-out random scene 78096 (OCTScan-v0): a 133 mm lumen wall under a polyline whose sample 34
# the sweep reaches only at the insertion limit, with n.m = -0.0999 (e_o,t = 0.1)
AT_THE_INSERTION_LIMIT = {
    "surface": {
        **_WALL,
        "point": (0.0, 0.0, 79.7212),
        "normal": (0.002264, -0.00186, -0.999996),
        "axis": (-0.300194, -0.953878, 0.001094),
        "radius": 133.02,
    },
    "path": {
        "kind": "polyline",
        "polyline_px": (
            (315.93, 292.46), (311.74, 267.05), (295.2, 219.23), (392.67, 210.99), (406.38, 272.62)
        ),
    },
}  # fmt: skip


class _TiltPastTheGate(QPVisualServo):
    """The tilt rule without its parallel target past the gate (the servo before seed 78096)."""

    def _tilt_target(self, nm: float, step: float) -> float:
        return min(0.0, max(-TILT_FRACTION * self.config.e_o_threshold, nm - step))


def test_a_probe_tilted_past_the_gate_aims_parallel() -> None:
    """Tilted more than the rule needs and past e_o,t with the gate closed for
    PARALLEL_AFTER_STEPS, the tilt target is 0 (the gate's side): where the sweep's pose sits at
    n.m = -0.0999 at the insertion limit, the rule's tilt target held the probe at -0.10..-0.11
    with the gate closed to the end; aiming parallel it finishes."""
    env = gym.make("OCTScan-v0", config=AT_THE_INSERTION_LIMIT, schedule="gated")
    feas = env.unwrapped.feasibility.summary()
    assert 0.099 < feas["orientation_max"] < 0.1 and feas["d_max_mm"] == 100.0
    servo = QPVisualServo.from_env(env)
    assert servo._tilt_target(-0.105, -0.05) == pytest.approx(-0.055)  # a swing: the rule
    servo._closed = PARALLEL_AFTER_STEPS  # the gate closed that long
    assert servo._tilt_target(-0.105, -0.05) == 0.0  # over-tilted, past the gate
    assert servo._tilt_target(-0.08, -0.05) == pytest.approx(-0.03)  # within the gate: the rule
    assert servo._tilt_target(0.01, 0.05) == pytest.approx(-0.04)  # lifting the body
    for seed in (0, 1):
        before = run_episode(env, _TiltPastTheGate.from_env(env), seed)
        assert not before.finished and before.coverage < 0.9
        rec = run_episode(env, QPVisualServo.from_env(env), seed)
        # the path takes 550-590 of the 600 steps here: coverage, not the end, is the measure
        assert rec.coverage > 0.95 and rec.safety_violations == 0


@pytest.mark.parametrize(
    "config", [{}, {"surface": {"kind": "cylinder", "radius": 100.0, "convex": True}}]
)
def test_planes_and_convex_walls_are_untouched(config: dict) -> None:
    """On a plane or a convex wall no pose is tilted and the servo's target stays n.m = 0 at
    every step (its QP unchanged)."""
    env = gym.make("OCTScanBacklash-v0", config=config)
    u = env.unwrapped
    assert not u.feasibility.path_tilt.any()
    assert u.feasibility.summary()["tilt_max"] == 0.0
    pol = QPVisualServo.from_env(env)
    obs, _ = env.reset(seed=0)
    for _ in range(80):
        assert pol.body_tilt(obs) == 0.0
        obs, *_ = env.step(pol.predict(obs)[0])


@pytest.mark.parametrize("convex", [True, False])
def test_shape_operator_gives_the_wall_height(convex: bool) -> None:
    """A tangent offset u from a surface point meets the surface u'Su/2 above the tangent
    plane: the signed distance of the offset point is -u'Su/2 (to O(u^4 / R^3))."""
    m = np.array([-0.2, 0.1, -1.0]) / np.linalg.norm([-0.2, 0.1, -1.0])
    cyl = Cylinder(np.array([1.0, 2.0, 60.0]), m, np.array([0.3, 1.0, 0.0]), 80.0, convex)
    p = np.array([1.0, 2.0, 60.0])
    S = shape_operator(cyl, p)
    assert np.allclose(S, S.T) and np.allclose(S @ m, 0.0)
    e1 = np.cross(m, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(m, e1)
    for a in np.linspace(0.0, np.pi, 7):
        u = 4.0 * (np.cos(a) * e1 + np.sin(a) * e2)
        assert cyl.signed_distance(p + u) == pytest.approx(-0.5 * u @ S @ u, abs=2e-3)
