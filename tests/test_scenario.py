"""Whole-path feasibility at construction, circle sampling, and the random scene space."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import octscan_env  # noqa: F401
from octscan_env.config import PathConfig, ScenarioConfig
from octscan_env.errors import ConfigError, UnreachableError
from octscan_env.sim.paths import path_xy


def tilted(deg: float, azimuth_deg: float = 0.0) -> tuple[float, float, float]:
    t, a = math.radians(deg), math.radians(azimuth_deg)
    return (-math.sin(t) * math.cos(a), -math.sin(t) * math.sin(a), -math.cos(t))


def check_branch(env: gym.Env) -> None:
    """The accepted branch: inside the joint limits, parallel, continuous, start on it."""
    base = env.unwrapped
    f, rob = base.feasibility, base.cfg.robot
    lo, hi = np.asarray(rob.q_min), np.asarray(rob.q_max)
    assert f.path_q.shape == (base.task.n, 5)
    assert np.all(f.path_q >= lo - 1e-9) and np.all(f.path_q <= hi + 1e-9)
    assert lo[0] <= f.start_q[0] <= hi[0] and f.alpha_margin >= 0
    assert f.orientation < base.cfg.task.e_o_threshold and f.residual < 0.05
    steps = np.abs(np.diff(f.path_q, axis=0)).max(axis=0)  # (5,) largest move between samples
    assert np.all(steps <= 3.0 * np.asarray(rob.dq_max) + 1e-9)
    assert np.array_equal(base.start_q, f.start_q)
    assert np.allclose(base.start_q[3:5], 0.0)  # the camera starts at the origin of F_c0


@pytest.mark.parametrize(
    "config",
    [
        {},
        {"surface": {"normal": tilted(10.0)}},  # default tilt 30 deg, turned by -20 deg about y
        {"surface": {"normal": tilted(20.0, 270.0)}},
        {"surface": {"normal": (0.0, 0.0, -1.0)}, "path": {"radius": 15.0, "start_xy": [-10, 0]}},
        {"surface": {"kind": "cylinder", "radius": 100.0, "convex": True}},
    ],
    ids=["default", "tilt10", "tilt20-az270", "frontal-r15", "convex"],
)
def test_feasible_scenes_are_accepted(config: dict) -> None:
    check_branch(gym.make("OCTScan-v0", config=config))


def test_default_start_is_the_historical_pose_on_a_branch_that_fits() -> None:
    """alpha winds about 2 pi along the circle: the start is shifted by -pi (same pose)."""
    base = gym.make("OCTScan-v0").unwrapped
    f = base.feasibility
    winding = f.path_q[-1, 0] - f.path_q[0, 0]
    assert 5.5 < winding < 2 * math.pi + 0.5
    pose = base.kin.instrument_pose(f.start_q[:3])
    t0 = base.task.targets[0] + base.cfg.task.start_height * base.task.normals[0]
    assert np.linalg.norm(pose.tip - t0) < 0.05


@pytest.mark.parametrize(
    ("config", "pattern"),
    [
        ({"surface": {"point": [0.0, 0.0, 80.0]}}, r"path sample 0 of 189 .*\|n\.m\| = 0\.1"),
        (
            {"surface": {"kind": "cylinder", "convex": False}},
            r"path sample \d+ of 189 .*not reached",
        ),
    ],
    ids=["plane-z80", "concave-lumen"],
)
def test_infeasible_scenes_name_the_sample(config: dict, pattern: str) -> None:
    with pytest.raises(UnreachableError, match=pattern) as exc:
        gym.make("OCTScan-v0", config=config)
    assert isinstance(exc.value, ValueError)


@pytest.mark.parametrize(("radius", "n"), [(30.0, 189), (20.0, 126), (10.0, 63)])
def test_circle_is_one_lap_at_any_radius(radius: float, n: int) -> None:
    cfg = PathConfig(radius=radius, start_xy=(-radius, 0.0))
    xy = path_xy(cfg)  # (N, 2)
    assert len(xy) == n == cfg.lap_samples()
    steps = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    assert np.allclose(steps, 2 * radius * math.sin(0.5 / radius))  # 1 mm of arc each
    assert (n - 1) / radius < 2 * math.pi <= n / radius  # one lap, no more


def test_circle_n_samples_override_is_bounded() -> None:
    assert len(path_xy(PathConfig(n_samples=10))) == 10
    with pytest.raises(ConfigError, match="one lap"):
        PathConfig(radius=20.0, n_samples=189)


def scene_of(env: gym.Env, seed: int) -> dict:
    return env.reset(seed=seed)[1]["scene"]


def test_random_scenes_are_deterministic_and_reported() -> None:
    a, b = gym.make("OCTScan-v0", scenario="random"), gym.make("OCTScan-v0", scenario="random")
    s1, s2 = scene_of(a, 10000), scene_of(b, 10000)
    assert s1 == s2
    assert s1["kind"] == "random" and s1["draws"] >= 1 and len(s1["rejected"]) == s1["draws"] - 1
    assert s1["surface"]["kind"] in ("plane", "cylinder")
    assert s1["path"]["kind"] in ("circle", "ellipse", "line", "polyline")
    assert s1["n_samples"] == a.unwrapped.task.n
    sc = ScenarioConfig()
    tilt = math.degrees(math.acos(-s1["surface"]["normal"][2]))
    assert sc.tilt_deg[0] - 1e-9 <= tilt <= sc.tilt_deg[1] + 1e-9
    assert sc.depth[0] <= s1["surface"]["point"][2] <= sc.depth[1]
    scenes = [scene_of(a, s) for s in range(10001, 10006)]
    assert len({str(s["surface"]) + str(s["path"]) for s in scenes}) == 5
    check_branch(a)
    assert scene_of(a, 10000) == s1  # the same seed again, after other scenes


def test_fixed_scene_info_and_unchanged_config() -> None:
    env = gym.make("OCTScan-v0")
    info = env.reset(seed=0)[1]
    assert info["scene"]["kind"] == "fixed" and info["scene"]["n_samples"] == 189
    assert tuple(info["scene"]["surface"]["normal"]) == env.unwrapped.cfg.surface.normal
    assert info["scene"]["feasibility"]["orientation_max"] < 0.1


def test_redraws_are_bounded() -> None:
    sc = {"kind": "random", "depth": [95.0, 100.0], "surfaces": ["plane"], "max_draws": 3}
    env = gym.make("OCTScan-v0", scenario=sc)
    with pytest.raises(UnreachableError, match=r"no feasible scene in 3 draws.*another seed"):
        env.reset(seed=1)


def test_a_failed_draw_needs_a_reset_and_the_next_seed_can_succeed() -> None:
    """A reset that finds no feasible scene leaves no episode: step asks for a reset instead of
    going on with the last scene, and a reset with another seed works (concave walls of 60-80
    mm, where some seeds find none in 30 draws)."""
    sc = {"kind": "random", "surfaces": ["concave"], "cylinder_radius": [60.0, 80.0]}
    env = gym.make("OCTScan-v0", scenario=sc)
    env.reset(seed=80001)
    env.step(np.zeros(5))
    with pytest.raises(UnreachableError, match="no feasible scene in 30 draws"):
        env.reset(seed=80000)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(5))
    obs, info = env.reset(seed=80001)
    assert info["scene"]["surface"]["kind"] == "cylinder" and env.observation_space.contains(obs)
    env.step(np.zeros(5))


@pytest.mark.parametrize("env_id", ["OCTScanVision-v0", "OCTScanBacklash-v0"])
def test_random_scenes_for_other_robots_and_sensing(env_id: str) -> None:
    env = gym.make(env_id, scenario="random")
    space = env.observation_space
    for seed in (10000, 10003):
        obs, info = env.reset(seed=seed)
        assert space.contains(obs) and info["scene"]["kind"] == "random"
        for _ in range(3):
            obs, *_ = env.step(np.zeros(5, dtype=np.float32))
            assert space.contains(obs)
    assert env.observation_space == space


# a concave lumen wall (a random draw the sweep accepted before the body check): the rigid probe
# lies along the wall at every sample and the wall rises under its back end
CONCAVE_LINE = {
    "surface": {
        "kind": "cylinder",
        "point": [0.0, 0.0, 56.52095445900787],
        "normal": [-0.09382151077645129, 0.050607552853794334, -0.9943019660594937],
        "radius": 100.82276950375581,
        "axis": [-0.8425348822798137, -0.5361050487395187, 0.05221445066012677],
        "convex": False,
    },
    "path": {
        "kind": "line",
        "start_xy": [-4.807362850014489, -16.754282917706817],
        "direction_deg": 53.05554892780266,
        "length": 25.520820620348925,
    },
}


def test_scene_whose_instrument_body_enters_the_tissue_is_rejected() -> None:
    """Before the body check both servos drove the probe's back > 3 mm into this wall."""
    with pytest.raises(UnreachableError, match="instrument body would enter the tissue by"):
        gym.make("OCTScan-v0", config=CONCAVE_LINE)
    from octscan_env.sim.feasibility import BODY_TOL

    env = gym.make("OCTScan-v0")  # the paper's plane: the body clears it at every sample
    u = env.unwrapped
    r = u.cfg.robot.sheath_radius
    for q in u.feasibility.path_q:
        cam = np.array([q[3], q[4], 0.0])  # (3,) [mm]
        body = u.kin.centre_line(q[:3], u.kin.instrument_pose(q[:3]))[:-1] + cam
        assert (r - u.sim.surface.signed_distances(body)).max() <= BODY_TOL


def test_a_draw_the_path_config_rejects_is_redrawn() -> None:
    """Polylines on a near surface put vertices off the image: such a draw is counted and
    re-drawn like an infeasible one, never raised from ``reset`` (it stopped a training run)."""
    env = gym.make(
        "OCTScan-v0",
        scenario="random",
        config={
            "scenario": {"depth": [55.0, 56.0], "paths": ["polyline"], "path_size": [29.0, 30.0]}
        },
    )
    reasons = []
    for seed in range(12):
        _, info = env.reset(seed=seed)
        assert info["scene"]["draws"] == len(info["scene"]["rejected"]) + 1
        reasons += info["scene"]["rejected"]
    assert any("outside the 720x576 px image" in r for r in reasons)
