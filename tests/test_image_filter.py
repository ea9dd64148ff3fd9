"""The complementary filter on the measured probe image position (baselines.image_filter)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import octscan_env  # noqa: F401
from agents.residual import make_base_policy
from baselines.image_filter import FilteredServo
from baselines.servo import QPVisualServo


def _env() -> gym.Env:
    return gym.make("OCTScanBacklash-v0")


def test_gain_one_is_the_plain_servo() -> None:
    env = _env()
    obs, _ = env.reset(seed=9000)
    plain = QPVisualServo.from_env(env, safety=False)
    filt = FilteredServo(QPVisualServo.from_env(env, safety=False), gain=1.0)
    for _ in range(5):
        a, _ = plain.predict(obs)
        b, _ = filt.predict(obs)
        np.testing.assert_allclose(a, b)
        obs, *_ = env.step(a)


def test_filter_averages_noise_without_motion() -> None:
    env = _env()
    obs, _ = env.reset(seed=9001)
    filt = FilteredServo(QPVisualServo.from_env(env), gain=0.3)
    filt.predict(obs)  # starts the estimate
    rng = np.random.default_rng(0)
    p0 = np.asarray(obs["probe_px"], dtype=float)
    meas = p0 + rng.normal(0.0, 2.0, (400, 2))  # (400, 2) [px] a still probe, noisy
    est = []
    for m in meas:
        filt._dq = np.zeros(5)  # no commanded motion: the prediction is the last estimate
        est.append(filt.filtered({**obs, "probe_px": m}).copy())
    est_arr = np.asarray(est[50:])  # (350, 2) after the transient
    assert np.std(est_arr - p0) < 0.6 * np.std(meas[50:] - p0)


def test_missed_detection_restarts_at_the_measurement() -> None:
    env = _env()
    obs, _ = env.reset(seed=9002)
    filt = FilteredServo(QPVisualServo.from_env(env), gain=0.5)
    filt.predict(obs)
    m = np.asarray(obs["probe_px"], dtype=float) + 7.0
    out = filt.filtered({**obs, "probe_px": m, "detected": np.zeros(1, np.float32)})
    np.testing.assert_allclose(out, m)


def test_filtered_base_policy_runs_and_bad_gain() -> None:
    env = _env()
    obs, _ = env.reset(seed=9003)
    base = make_base_policy(env, "adaptive_inverse_filtered", {"safety": False})
    assert isinstance(base.servo, FilteredServo)
    for _ in range(10):
        a, _ = base.predict(obs)
        assert np.all(np.isfinite(a))
        obs, *_ = env.step(a)
    with pytest.raises(ValueError, match="gain"):
        FilteredServo(base.servo.servo, gain=0.0)
