"""Model-mode perception: cone disturbance (both conventions), pixel noise, dropouts."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import octscan_env  # noqa: F401
from octscan_env.config import PerceptionConfig
from octscan_env.perception import sample_cone


@pytest.mark.parametrize("sampling", ["cap", "angle"])
def test_cone_samples_stay_in_cone_and_fill_it(sampling: str) -> None:
    rng = np.random.default_rng(0)
    axis = np.array([-0.5, 0.0, -0.866025])
    axis /= np.linalg.norm(axis)
    half = math.radians(42.0)
    ang = np.array(
        [
            math.acos(np.clip(sample_cone(axis, half, *rng.random(2), sampling) @ axis, -1, 1))
            for _ in range(4000)
        ]
    )
    assert ang.max() <= half + 1e-9
    assert ang.max() > 0.97 * half
    # cap sampling: P(angle < h/2) = (1 - cos(h/2)) / (1 - cos h); angle sampling: 1/2
    expected = (1 - math.cos(half / 2)) / (1 - math.cos(half)) if sampling == "cap" else 0.5
    assert np.mean(ang < half / 2) == pytest.approx(expected, abs=0.03)


def test_scalar_cone_sample_matches_the_vector_formula() -> None:
    """The scalar sample_cone is the cross-product construction written with NumPy."""
    rng = np.random.default_rng(1)
    for _ in range(200):
        a = rng.standard_normal(3)
        a /= np.linalg.norm(a)
        half, u1, u2 = 0.7, *rng.random(2)
        cos_t = 1.0 - u1 * (1.0 - math.cos(half))
        sin_t, phi = math.sqrt(1.0 - cos_t**2), 2.0 * math.pi * u2
        e1 = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        ref = cos_t * a + sin_t * (math.cos(phi) * e1 + math.sin(phi) * np.cross(a, e1))
        np.testing.assert_allclose(sample_cone(a, half, u1, u2), ref, rtol=0, atol=1e-14)


def test_psi_conventions() -> None:
    assert PerceptionConfig(psi_deg=84.0, psi_convention="full").half_angle == pytest.approx(
        math.radians(42.0)
    )
    assert PerceptionConfig(psi_deg=84.0, psi_convention="half").half_angle == pytest.approx(
        math.radians(84.0)
    )


def test_normal_disturbance_in_observation() -> None:
    env = gym.make("OCTScan-v0", psi_deg=62.0)
    obs, _ = env.reset(seed=0)
    m = env.unwrapped.task.normals[0]
    angles = []
    for _ in range(50):
        obs, *_ = env.step(np.zeros(5, dtype=np.float32))
        angles.append(math.degrees(math.acos(np.clip(obs["normal"].astype(float) @ m, -1, 1))))
    assert max(angles) <= 31.0 + 1e-3 and np.std(angles) > 1.0


def test_pixel_noise_and_dropout() -> None:
    env = gym.make("OCTScan-v0", pixel_noise=1.0, dropout_prob=0.5)
    env.reset(seed=0)
    base = env.unwrapped
    diffs, held = [], 0
    prev = None
    for _ in range(200):
        obs, *_ = env.step(np.zeros(5, dtype=np.float32))
        true_px = np.array(base.kin.project_point(base.state.tip))
        diffs.append(obs["probe_px"] - true_px)
        held += int(prev is not None and np.array_equal(prev, obs["probe_px"]))
        prev = obs["probe_px"].copy()
    d = np.array(diffs)
    assert 0.6 < d[:, 0].std() < 1.5
    assert 60 < held < 140  # about half the detections missed and held


def test_ideal_perception_is_exact() -> None:
    env = gym.make("OCTScan-v0")
    obs, _ = env.reset(seed=0)
    base = env.unwrapped
    np.testing.assert_allclose(obs["q"], base.state.q_true, rtol=1e-6)
    np.testing.assert_allclose(obs["probe_px"], base.kin.project_point(base.state.tip), atol=1e-3)
