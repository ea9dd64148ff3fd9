"""The vision pipeline's scalar / special-case fast paths give what the generic code gives."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import octscan_env  # noqa: F401
from baselines.servo import QPVisualServo
from octscan_env.perception.estimator import PlayGridFilter
from octscan_env.perception.rays import ray_depth
from octscan_env.sensors.bscan import BScanSimulator
from octscan_env.sim.actuation import play_operator
from octscan_env.sim.tissue import Cylinder, Plane, Surface


class _GenericPlane(Plane):
    """A plane that takes the generic code paths (they test ``type(s) is Plane``)."""


def _planes() -> list[tuple[Plane, Plane]]:
    out = []
    for point, normal in (
        ((0.0, 0.0, 40.0), (0.0, 0.0, -1.0)),
        ((1.0, -2.0, 35.0), (0.2, -0.1, -1.0)),
        ((0.0, 0.0, 30.0), (0.9, 0.0, -0.3)),
    ):
        p, n = np.array(point), np.array(normal)
        out.append((Plane(p, n), _GenericPlane(p, n)))
    return out


@pytest.mark.parametrize("tip_z", [20.0, 33.0, 50.0])  # above, near, below (inside) the plane
def test_bscan_plane_hit_gaps_equal_intersect_rays(tip_z: float) -> None:
    b = BScanSimulator(r_sheath=0.6)
    rng = np.random.default_rng(0)
    for fast, generic in _planes():
        for _ in range(5):
            tip = np.array([*rng.normal(size=2), tip_z])
            n = rng.normal(size=3)
            n /= np.linalg.norm(n)
            np.testing.assert_allclose(
                b.hit_gaps(fast, tip, n), b.hit_gaps(generic, tip, n), rtol=1e-12, atol=1e-12
            )


def test_play_grid_filter_without_play_follows_the_command() -> None:
    f = PlayGridFilter((0.0, 0.0), meas_std=0.002)
    f.reset(0.3)
    for u in (0.5, -0.2, 1.7):
        f.predict(u)
        ref = play_operator(np.full_like(f.y, u), f.y, f.width)
        assert np.array_equal(f.y, ref) and f.estimate == u


def _vision_env(surface: str):  # type: ignore[no-untyped-def]
    env = gym.make("OCTScanVision-v0", surface=surface)
    pol = QPVisualServo.from_env(env)
    obs, _ = env.reset(seed=0)
    pol.reset()
    for _ in range(25):  # past the first board pose: a surface estimate exists
        obs, *_ = env.step(pol.predict(obs)[0])
    return env


class _GenericCylinder(Cylinder):
    """A cylinder that takes the generic code paths."""


def _surfaces() -> list[tuple[Surface, Surface]]:
    out: list[tuple[Surface, Surface]] = list(_planes())
    for convex in (True, False):
        args = (np.array([0.5, 0.0, 38.0]), np.array([0.1, 0.0, -1.0]), np.array([0.0, 1.0, 0.0]))
        out.append((Cylinder(*args, 25.0, convex), _GenericCylinder(*args, 25.0, convex)))
    return out


def test_ray_depth_fast_paths_equal_the_generic_surface_methods() -> None:
    rng = np.random.default_rng(1)
    n_finite = 0
    for fast, generic in _surfaces():
        for _ in range(30):
            ray = np.array([*rng.normal(scale=0.4, size=2), 1.0])
            ray /= np.linalg.norm(ray)
            cam = rng.normal(scale=2.0, size=2)
            for gap in (0.0, 0.3):
                a, b = ray_depth(fast, ray, cam, gap), ray_depth(generic, ray, cam, gap)
                assert (np.isnan(a) and np.isnan(b)) or a == pytest.approx(b, rel=1e-9, abs=1e-12)
                n_finite += bool(np.isfinite(a))
    assert n_finite > 100  # mostly hits: the comparison is not all nan


def test_vision_ray_depth_uses_the_estimated_axis_surface() -> None:
    env = _vision_env("plane")
    p = env.unwrapped.sensing.perception
    assert p.axis_surface_est is not None
    ray = np.array([0.0, 0.0, 1.0])
    assert p._ray_depth(ray, np.zeros(2), 0.0) == ray_depth(
        p.axis_surface_est, ray, np.zeros(2), 0.0
    )
    env.close()


def test_curved_surface_targets_batched_equal_one_at_a_time() -> None:
    env = _vision_env("cylinder")
    p = env.unwrapped.sensing.perception
    assert p.axis_surface_est is not None and p._targets is not None
    for idx in (0, len(p.target_px) // 2, len(p.target_px) - 1):
        one = p.target_points_c0(np.array([idx]))[0]
        np.testing.assert_allclose(p._targets[idx], one, rtol=0, atol=1e-12)
    env.close()
