"""The play-aware state estimate under the QP servo (baselines.play_estimator)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import octscan_env  # noqa: F401
from agents.config import TrainConfig
from agents.residual import make_base_policy
from baselines.play_estimator import JointPlayFilter, PlayEstimatingServo
from octscan_env.errors import ConfigError, OctscanError
from octscan_env.sim.actuation import play_operator


def _commands(rng: np.random.Generator, n: int, step: float) -> np.ndarray:
    """(n,) a command that ramps and reverses (a random walk of +-step runs)."""
    runs = rng.integers(5, 30, size=n)
    signs = np.repeat(np.where(np.arange(len(runs)) % 2 == 0, 1.0, -1.0), runs)[:n]
    return np.cumsum(step * signs)


def _run(filt: JointPlayFilter, u: np.ndarray, y0: float, width: float, noise: float, rng):
    """Drive one joint: returns the true outputs, measurements and estimates, each (n,)."""
    y = y0
    true, est, meas = [], [], []
    filt.reset(np.array([u[0]]))
    for k, uk in enumerate(u):
        if k:
            filt.predict(np.array([uk]))
            y = float(play_operator(np.array([uk]), np.array([y]), np.array([width]))[0])
        m = y + noise * rng.standard_normal()
        filt.update(np.array([m]))
        true.append(y)
        meas.append(m)
        est.append(filt.estimate[0])
    return np.array(true), np.array(meas), np.array(est)


def test_exact_on_a_grid_hypothesis() -> None:
    """Width and start on the grid, tiny noise: after reversals the estimate is the truth."""
    rng = np.random.default_rng(0)
    filt = JointPlayFilter(np.array([0.05]), np.array([0.13]), np.array([1e-4]), 9, 9, 1.0)
    width = 0.05 + 0.08 * 5 / 8  # a grid width
    u = _commands(rng, 300, 0.01)
    true, _, est = _run(filt, u, u[0] + 0.5 * width * 0.25, width, 1e-5, rng)
    np.testing.assert_allclose(est[100:], true[100:], atol=1e-4)
    assert filt.width_estimate[0] == pytest.approx(width, abs=1e-4)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_estimate_beats_the_measurement_under_noise(seed: int) -> None:
    """Off-grid width and start, noise as the markers': the estimate is well inside the noise,
    the width identified to a fraction of the range."""
    rng = np.random.default_rng(seed)
    noise = 0.005
    width = float(rng.uniform(0.05, 0.13))
    filt = JointPlayFilter(np.array([0.05]), np.array([0.13]), np.array([noise]))
    u = _commands(rng, 400, 0.004)
    y0 = u[0] + 0.5 * width * rng.uniform(-1, 1)
    true, meas, est = _run(filt, u, y0, width, noise, rng)
    err_est = np.sqrt(np.mean((est[100:] - true[100:]) ** 2))
    err_meas = np.sqrt(np.mean((meas[100:] - true[100:]) ** 2))
    assert err_est < 0.5 * err_meas
    assert abs(filt.width_estimate[0] - width) < 0.1 * 0.08


def test_bad_filter_arguments() -> None:
    one = np.array([0.1])
    with pytest.raises(ValueError, match="one length"):
        JointPlayFilter(one, np.array([0.1, 0.2]), one)
    with pytest.raises(ValueError, match="meas_std > 0"):
        JointPlayFilter(one, one, np.array([0.0]))
    with pytest.raises(ValueError, match="width_low <= width_high"):
        JointPlayFilter(np.array([0.2]), one, one)
    with pytest.raises(ValueError, match="forget"):
        JointPlayFilter(one, one, one, forget=0.0)
    with pytest.raises(ValueError, match="n_width"):
        JointPlayFilter(one, one, one, n_width=0)


def test_servo_estimates_the_joints_better_than_measured() -> None:
    """Over an episode of OCTScanBacklash-v0 the servo's joint estimate is closer to the true
    joints than the markers' measurement, and the episode finishes the path."""
    env = gym.make("OCTScanBacklash-v0")
    obs, _ = env.reset(seed=321)
    servo = PlayEstimatingServo.from_env(env, safety=False)
    servo.reset()
    err_est, err_meas = [], []
    for k in range(400):
        a, _ = servo.predict(obs, episode_start=np.array([k == 0]))
        true = env.unwrapped.state.q_true  # (5,) before the step: what obs measured
        err_meas.append(np.abs(np.asarray(obs["q"], dtype=float) - true)[:3])
        err_est.append(np.abs(servo._q_hat - true)[:3])
        obs, _, terminated, truncated, info = env.step(a)
        if terminated or truncated:
            break
    assert info["path_finished"] and not info["safety_violation"]
    assert info["coverage"] >= 0.95
    e, m = np.mean(err_est[50:], axis=0), np.mean(err_meas[50:], axis=0)  # (3,) alpha, beta, d
    assert np.all(e < 0.6 * m), (e, m)


def test_base_policy_name_and_refusals() -> None:
    assert TrainConfig(base_policy="play_estimator").base_policy == "play_estimator"
    with pytest.raises(OctscanError, match="play_estimator"):
        TrainConfig(base_policy="kalman")
    env = gym.make("OCTScanBacklash-v0")
    assert isinstance(make_base_policy(env, "play_estimator"), PlayEstimatingServo)
    enc = gym.make("OCTScanBacklash-v0", camera_estimate="commanded")
    with pytest.raises(ConfigError, match="camera_estimate"):
        PlayEstimatingServo.from_env(enc)
    with pytest.raises(ValueError, match="gain"):
        PlayEstimatingServo(PlayEstimatingServo.from_env(env).servo, *[np.full(5, 0.1)] * 3, 0.0)


def test_tip_fusion_geometry_is_exact_without_noise() -> None:
    """Noiseless, at the true joints: ``tip_px`` moved to F_c0 by the camera translation lands on
    ``probe_px`` (the fused measurement equals it), with the camera moved off zero. Up to 0.1 px:
    in contact the OCT point sits off the rigid model by the tissue's give (its depth, which
    scales the translation, by up to ~0.1 mm)."""
    cfg = {"perception": {"pixel_noise": 0.0, "q_noise": (0.0,) * 5, "camera_estimate": "board"}}
    env = gym.make("OCTScan-v0", config=cfg)
    obs, _ = env.reset(seed=1)
    servo = PlayEstimatingServo.from_env(env, safety=False, tip_fusion=True, camera_gain=0.5)
    moved = 0.0
    for _ in range(120):
        q_true = env.unwrapped.state.q_true.copy()
        fused = servo._image_measurement(obs, q_true)
        servo._q_hat = q_true  # the camera filter predicts from here on the next call
        np.testing.assert_allclose(fused, obs["probe_px"], atol=0.1)
        moved = max(moved, float(np.abs(obs["probe_px"] - obs["tip_px"]).max()))
        a, _ = servo.servo.predict(obs)
        obs, *_ = env.step(a)
    assert moved > 20.0  # the camera moved: the translation term was exercised


def test_fused_measurement_is_less_noisy() -> None:
    """On OCTScanBacklash-v0's default noise, the fused image measurement (tip fusion + camera
    filter) is closer to the probe's true F_c0 pixel than ``probe_px`` is."""
    env = gym.make("OCTScanBacklash-v0")
    obs, _ = env.reset(seed=77)
    servo = PlayEstimatingServo.from_env(env, safety=False, tip_fusion=True, camera_gain=0.4)
    kin = servo.servo.kin
    seen: list[np.ndarray] = []
    inner = servo._image_measurement
    servo._image_measurement = lambda o, q: seen.append(inner(o, q)) or seen[-1]  # type: ignore
    err_raw, err_fused = [], []
    for k in range(300):
        true_px = np.array(kin.project_point(env.unwrapped.state.tip))  # (2,) what obs measured
        a, _ = servo.predict(obs, episode_start=np.array([k == 0]))
        err_raw.append(np.linalg.norm(np.asarray(obs["probe_px"], dtype=float) - true_px))
        err_fused.append(np.linalg.norm(seen[-1] - true_px))
        obs, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            break
    raw, fused = np.sqrt(np.mean(np.square(err_raw))), np.sqrt(np.mean(np.square(err_fused)))
    assert fused < 0.85 * raw, (fused, raw)


def test_fusion_options_bad_input() -> None:
    env = gym.make("OCTScanBacklash-v0")
    with pytest.raises(ValueError, match="camera_gain"):
        PlayEstimatingServo.from_env(env, camera_gain=1.5)
    with pytest.raises(ValueError, match="camera_gain"):
        PlayEstimatingServo.from_env(env, camera_gain="0.4")
    with pytest.raises(ValueError, match="tip_fusion"):
        PlayEstimatingServo.from_env(env, tip_fusion="yes")
    servo = PlayEstimatingServo.from_env(env, tip_fusion=True)
    obs, _ = env.reset(seed=0)
    obs = {k: v for k, v in obs.items() if k != "tip_px"}
    with pytest.raises(ValueError, match="tip_px"):
        servo.predict(obs)
    vision = gym.make("OCTScanBacklashVision-v0")
    with pytest.raises(ConfigError, match="vision"):
        PlayEstimatingServo.from_env(vision, tip_fusion=True)
    # the options are servo_kwargs of the play_estimator base only
    from agents.config import validate

    good = TrainConfig(base_policy="play_estimator", servo_kwargs={"tip_fusion": True})
    validate(good, "sac", "OCTScanBacklash-v0")
    bad = TrainConfig(base_policy="qp", servo_kwargs={"tip_fusion": True})
    with pytest.raises(ConfigError, match="tip_fusion"):
        validate(bad, "sac", "OCTScanBacklash-v0")


def test_safe_servo_on_the_play_aware_estimate_covers_random_backlash_scenes() -> None:
    """``qp-play-estimator-safe`` (our safe servo on the play-aware estimate and inverse): on
    held-out random scenes where the QP servo, which does not compensate the play, leaves samples
    unscanned (coverage 0.83 / 0.84, seeds 10000 and 10092, without contact_retract; 0.92 / 0.99
    with it), it covers the path, with no violation."""
    from agents.benchmark import policy_factory
    from baselines.rollout import run_episode
    from baselines.servo import QPVisualServo

    env = gym.make("OCTScanBacklash-v0", scenario="random", schedule="gated")
    safe_play = policy_factory("qp-play-estimator-safe")(env)
    qp = QPVisualServo.from_env(env, contact_retract=False)
    for seed in (10000, 10092):
        assert run_episode(env, qp, seed).coverage < 0.9
        rec = run_episode(env, safe_play, seed)
        assert rec.finished and rec.coverage > 0.97 and rec.safety_violations == 0
