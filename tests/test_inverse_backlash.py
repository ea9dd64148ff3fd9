"""Inverse-backlash references: true widths (privileged) and online-estimated widths (adaptive)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import octscan_env  # noqa: F401


class _ScriptedServo:
    """Stands in for the QP servo: replays fixed increments (the compensation is under test)."""

    def __init__(self, kin: object, dq_seq: list[np.ndarray]) -> None:
        self.kin = kin
        self.dq_max = np.array([0.157, 0.157, 2.0, 2.0, 2.0])
        self.seq = list(dq_seq)
        self.last_info: dict = {}

    def reset(self) -> None:
        pass

    def predict(self, obs: dict) -> tuple[np.ndarray, None]:
        return self.seq.pop(0).astype(np.float32), None


def test_inverse_backlash_adds_the_width_on_reversal() -> None:
    from baselines.inverse_backlash import InverseBacklashServo

    env = gym.make("OCTScanBacklash-v0")
    kin = env.unwrapped.kin
    w = np.array([0.1, 0.0, 0.0, 0.0, 0.0])
    up, down = np.array([0.02, 0, 0, 0, 0]), np.array([-0.02, 0, 0, 0, 0])
    pol = InverseBacklashServo(_ScriptedServo(kin, [up, up, down]), widths=w)
    obs = {"q": np.zeros(5), "q_cmd": np.zeros(5), "probe_px": np.zeros(2)}
    dq1, _ = pol.predict(obs)  # first motion: take up half the band (centre assumed)
    assert dq1[0] == pytest.approx(0.02 + 0.05)
    obs["q_cmd"] = obs["q_cmd"] + dq1
    dq2, _ = pol.predict(obs)  # engaged: plain increment
    assert dq2[0] == pytest.approx(0.02)
    obs["q_cmd"] = obs["q_cmd"] + dq2
    dq3, _ = pol.predict(obs)  # reversal: cross the whole band
    assert dq3[0] == pytest.approx(-0.02 - 0.1)


def test_increments_below_the_relative_dead_zone_get_no_compensation_jump() -> None:
    from baselines.inverse_backlash import InverseBacklashServo

    kin = gym.make("OCTScanBacklash-v0").unwrapped.kin
    w = np.array([0.1, 0.0, 0.0, 0.0, 0.0])
    small, big = np.array([0.02, 0, 0, 0, 0]), np.array([-0.03, 0, 0, 0, 0])
    pol = InverseBacklashServo(_ScriptedServo(kin, [small, big]), widths=w, deadzone_frac=0.25)
    obs = {"q": np.zeros(5), "q_cmd": np.zeros(5), "probe_px": np.zeros(2)}
    dq1, _ = pol.predict(obs)  # 0.02 < 0.25 * 0.1: the plain increment, no jump
    assert dq1[0] == pytest.approx(0.02)
    obs["q_cmd"] = obs["q_cmd"] + dq1
    dq2, _ = pol.predict(obs)  # 0.03 > 0.025: a reversal that crosses the band
    assert dq2[0] < -0.03 - 1e-6
    with pytest.raises(ValueError, match="deadzone_frac"):
        InverseBacklashServo(_ScriptedServo(kin, []), widths=w, deadzone_frac=1.0)


def test_from_env_takes_the_relative_dead_zone_only_through_the_vision_pipeline() -> None:
    from baselines.inverse_backlash import (
        VISION_DEADZONE_FRAC,
        AdaptiveInverseBacklashServo,
        InverseBacklashServo,
    )

    for cls in (InverseBacklashServo, AdaptiveInverseBacklashServo):
        assert cls.from_env(gym.make("OCTScanBacklash-v0")).deadzone_frac == 0.0
        vision = cls.from_env(gym.make("OCTScanBacklashVision-v0"))
        assert vision.deadzone_frac == VISION_DEADZONE_FRAC > 0.0


def test_inverse_backlash_bad_input() -> None:
    from baselines.inverse_backlash import InverseBacklashServo
    from baselines.servo import QPVisualServo

    env = gym.make("OCTScanBacklash-v0")
    servo = QPVisualServo.from_env(env)
    with pytest.raises(ValueError, match="widths"):
        InverseBacklashServo(servo)
    with pytest.raises(ValueError, match=">= 0"):
        InverseBacklashServo(servo, widths=np.array([0.1, -1, 0, 0, 0]))


def _mean_error(env: gym.Env, policy: object, seeds: tuple[int, ...]) -> tuple[float, float]:
    from baselines.rollout import run_episode

    rows = [run_episode(env, policy, s) for s in seeds]
    return float(np.mean([r.tracking_errors("image_px").mean() for r in rows])), float(
        np.mean([r.coverage for r in rows])
    )


SEEDS = (10_002, 10_003, 10_004)


def _qp_and_floor() -> tuple[gym.Env, float, float, float]:
    """The backlash env, the paper's QP error on it and without backlash (the noise floor)."""
    from baselines.servo import QPVisualServo
    from octscan_env.config import BacklashConfig

    env = gym.make("OCTScanBacklash-v0")
    floor_env = gym.make("OCTScanBacklash-v0", backlash=BacklashConfig.ideal())
    qp, qp_cov = _mean_error(env, QPVisualServo.from_env(env, safety=False), SEEDS)
    floor, _ = _mean_error(floor_env, QPVisualServo.from_env(floor_env, safety=False), SEEDS)
    return env, qp, qp_cov, floor


def test_inverse_backlash_reduces_the_qp_error() -> None:
    """With the true widths, the feed-forward removes most of what backlash adds to the error."""
    from baselines.inverse_backlash import InverseBacklashServo

    env, qp, qp_cov, floor = _qp_and_floor()
    ib, ib_cov = _mean_error(env, InverseBacklashServo.from_env(env, safety=False), SEEDS)
    assert qp > floor + 0.5  # backlash does cost the servo
    assert ib - floor < 0.5 * (qp - floor)
    assert ib_cov >= qp_cov


def test_adaptive_widths_converge_to_the_true_ones() -> None:
    """On a commanded sine through a play operator, the estimate reaches the true widths."""
    from baselines.inverse_backlash import AdaptiveInverseBacklashServo
    from octscan_env.sim.actuation import play_operator

    env = gym.make("OCTScanBacklash-v0")
    kin = env.unwrapped.kin
    lo, hi = np.array([0.05, 0.05, 0.3, 0.05, 0.05]), np.array([0.13, 0.13, 0.8, 0.13, 0.13])
    true_w = np.array([0.11, 0.06, 0.5, 0.1, 0.1])
    steps = 120
    seq = [np.zeros(5) for _ in range(steps)]
    pol = AdaptiveInverseBacklashServo(_ScriptedServo(kin, seq), lo, hi, smoothing=1.0)
    pol.reset()
    rng = np.random.default_rng(0)
    y = np.zeros(5)
    for k in range(steps):
        x = (
            0.3
            * np.sin(np.array([k, k, 10 * k, k, k]) * 2 * np.pi / 40)
            * np.array([1, 1, 5, 1, 1])
        )
        y = play_operator(x, y, true_w)
        q = np.concatenate([y[:3] + rng.normal(0, 1e-4, 3), x[3:5]])
        pol.predict({"q": q, "q_cmd": x, "probe_px": np.zeros(2)})
    np.testing.assert_allclose(pol.widths[:3], true_w[:3], atol=2e-3)
    # the camera tendons are not observed: they keep the middle of the range
    np.testing.assert_allclose(pol.widths[3:], 0.5 * (lo + hi)[3:])


def test_adaptive_inverse_beats_the_qp_without_privileged_widths() -> None:
    from baselines.inverse_backlash import AdaptiveInverseBacklashServo

    env, qp, _, floor = _qp_and_floor()
    pol = AdaptiveInverseBacklashServo.from_env(env, safety=False)
    assert pol.env is None  # never reads the episode's draws
    ad, _ = _mean_error(env, pol, SEEDS)
    assert ad - floor < 0.8 * (qp - floor)
    with pytest.raises(ValueError, match="smoothing"):
        AdaptiveInverseBacklashServo(pol.servo, np.zeros(5), np.ones(5), smoothing=0.0)
