"""State estimation under backlash: play grid filter, camera play tracker, instrument EKF, switch."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import octscan_env  # noqa: F401
from baselines.perception_report import q_drift
from octscan_env.config import EnvConfig, VisionConfig
from octscan_env.errors import ConfigError
from octscan_env.perception.camera_play import CameraPlayTracker
from octscan_env.perception.estimator import InstrumentEKF, PlayGridFilter
from octscan_env.perception.registration import marker_points
from octscan_env.sim.actuation import play_operator
from octscan_env.sim.kinematics import Kinematics

W_LO = np.array([0.05, 0.05, 0.3, 0.05, 0.05])  # BacklashConfig defaults
W_HI = np.array([0.13, 0.13, 0.8, 0.13, 0.13])


def _kin() -> Kinematics:
    cfg = EnvConfig()
    return Kinematics(cfg.robot, cfg.camera)


def _start_q(kin: Kinematics) -> np.ndarray:
    env = gym.make("OCTScanBacklash-v0")
    env.reset(seed=0)
    return np.array(env.unwrapped.state.q_true[:3])


def test_play_grid_filter_tracks_a_known_play() -> None:
    """A sine command through a play of width 0.1 starting off-centre: after the first
    reversals the filter knows the absolute joint (not only its motion) to a fraction of the width."""
    rng = np.random.default_rng(0)
    f = PlayGridFilter((0.05, 0.13), meas_std=0.002)
    w, y = 0.1, 0.035  # true width, true initial joint (command 0)
    f.reset(0.0)
    y0, errs = y, []
    for t in range(200):
        u = 0.3 * np.sin(2 * np.pi * t / 80)
        y = float(play_operator(np.array([u]), np.array([y]), np.array([w]))[0])
        f.predict(u)
        f.update(y - y0 + rng.normal(0, 0.002))
        errs.append(abs(f.estimate - y))
    assert abs(f.initial - y0) < 0.01
    assert max(errs[100:]) < 0.01  # vs 0.05 for the command alone (half the width)


def test_one_hypothesis_filter_shortcut_equals_the_weighted_mean() -> None:
    """With one (width, start) hypothesis (the ideal robot's zero play) the estimates skip the
    weighted mean; they equal it bit for bit, and so does the camera of a tracker built on such
    filters (it also caches the anchor between board updates)."""
    rng = np.random.default_rng(3)
    f = PlayGridFilter((0.0, 0.0), meas_std=0.01)
    assert len(f.y) == 1
    f.reset(0.2)
    for t in range(50):
        f.predict(float(np.sin(t / 7.0)))
        if t % 5 == 0:
            f.update(float(rng.normal(0, 0.01)))
        assert f.estimate == float(f.weights() @ f.y)
        assert f.initial == float(f.weights() @ f.y0)
    kin = _kin()
    tr = CameraPlayTracker(kin, (np.zeros(2), np.zeros(2)), meas_std_mm=0.05)
    for t in range(40):
        tr.predict(np.array([3 * np.sin(t / 9.0), -2.0 * t / 40]))
        if t % 4 == 0:
            tr.update(rng.normal(0, 0.05, 2))
        between = tr._J @ (tr._tendons() - tr._y_at_rel)
        assert np.array_equal(tr.camera, tr.anchor + tr._rel + between)


def test_camera_play_tracker_gives_the_absolute_camera() -> None:
    kin = _kin()
    rng = np.random.default_rng(1)
    tr = CameraPlayTracker(kin, (W_LO[3:], W_HI[3:]), meas_std_mm=0.05)
    width = np.array([0.1, 0.07])  # tendon widths
    y = np.array([0.04, -0.03])  # true tendons at the start (commands 0)
    y_anchor = y.copy()
    errs = []
    for t in range(300):
        cam_cmd = np.array(
            [20 * np.sin(2 * np.pi * t / 150), 20 * np.cos(2 * np.pi * t / 150) - 20]
        )
        y = play_operator(kin.J_c_inv @ cam_cmd, y, width)
        tr.predict(cam_cmd)
        if t % 5 == 0:
            rel = kin.J_c[:2] @ (y - y_anchor) + rng.normal(0, 0.05, 2)
            tr.update(rel)
        errs.append(float(np.hypot(*(tr.camera - kin.J_c[:2] @ y))))
    cmd_err = float(np.hypot(*(kin.J_c[:2] @ (y - kin.J_c_inv @ cam_cmd))))
    assert np.mean(errs[150:]) < 0.15 < cmd_err  # [mm]; the command alone is off by the play


def _ekf_run(kin: Kinematics, steps: int, seed: int) -> np.ndarray:
    """EKF on a synthetic sequence: commanded sine increments through a play, noisy markers."""
    rng = np.random.default_rng(seed)
    width = rng.uniform(W_LO[:3], W_HI[:3])
    q_cmd = _start_q(kin)
    q = q_cmd + 0.5 * width * rng.uniform(-1, 1, 3)
    ekf = InstrumentEKF(kin, (W_LO[:3], W_HI[:3]), 1.0, np.array([0.005, 0.005, 0.05]), 0.5)
    ekf.reset(q_cmd)
    errs = []
    for t in range(steps):
        q_cmd = q_cmd + np.array([0.01, 0.012, 0.15]) * np.cos(
            2 * np.pi * t / np.array([60, 90, 75])
        )
        q = play_operator(q_cmd, q, width)
        px = kin.project(marker_points(kin, q)[0]) + rng.normal(0, 0.5, (2, 2))
        ekf.predict(q_cmd)
        ekf.update_markers(px)
        ekf.update_play(q_cmd)
        errs.append(np.abs(ekf.q - q))
    return np.array(errs)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ekf_tracks_play_without_drift(seed: int) -> None:
    kin = _kin()
    e = _ekf_run(kin, 300, seed)  # (300, 3) |alpha|, |beta|, |d| errors
    assert e[:, 0].mean() < 0.01 and e[:, 1].mean() < 0.03 and e[:, 2].mean() < 0.3
    drift = q_drift(e)
    for name, tol in (("alpha_rad", 0.005), ("beta_rad", 0.01), ("d_mm", 0.1)):
        assert drift[name]["last_minus_first"] < tol, (name, drift[name])


def test_q_drift_sees_a_trend() -> None:
    t = np.arange(300.0)
    e = np.column_stack([0.01 + 0.0 * t, 0.001 * t, 0.05 * np.ones_like(t)])
    d = q_drift(e)
    assert d["beta_rad"]["last_minus_first"] == pytest.approx(0.25, abs=1e-9)
    assert d["beta_rad"]["slope"] == pytest.approx(0.1)
    assert abs(d["alpha_rad"]["last_minus_first"]) < 1e-12


def test_estimator_switch() -> None:
    with pytest.raises(ConfigError):
        VisionConfig(estimator="kalman")
    with pytest.raises(ConfigError):
        VisionConfig(camera_fit="homography")
    qs = {}
    for est in ("ekf", "registration"):
        env = gym.make("OCTScanBacklashVision-v0", config={"vision": {"estimator": est}})
        assert env.unwrapped.cfg.vision.estimator == est
        obs, _ = env.reset(seed=3)
        for t in range(8):
            obs, *_ = env.step(np.full(5, 0.02 if t < 4 else -0.02, dtype=np.float32))
        qs[est] = obs["q"][:3]
        truth = env.unwrapped.state.q_true[:3]
        assert np.all(np.abs(qs[est] - truth) < np.array([0.03, 0.1, 1.0]))
    assert not np.allclose(qs["ekf"], qs["registration"])


def test_inv3_and_the_written_out_updates_match_filterpy() -> None:
    """The EKF's closed-form updates equal filterpy's generic EKF update on the same state."""
    from filterpy.kalman import ExtendedKalmanFilter

    from octscan_env.perception.estimator import inv3

    rng = np.random.default_rng(3)
    A = rng.normal(size=(3, 3)) + 3 * np.eye(3)
    assert np.allclose(inv3(A) @ A, np.eye(3), atol=1e-12)
    kin = _kin()
    ekf = InstrumentEKF(kin, (W_LO[:3], W_HI[:3]), 1.0, np.array([0.005, 0.005, 0.05]), 0.5)
    q = _start_q(kin)
    ekf.reset(q + 0.01)
    ref = ExtendedKalmanFilter(dim_x=3, dim_z=4)
    ref.x, ref.P = ekf.ekf.x.copy(), ekf.ekf.P.copy()
    px = kin.project(marker_points(kin, q)[0])  # (2, 2)
    ekf.update_markers(px, iterations=1)  # one iteration = the plain EKF update
    ref.update(px.ravel(), lambda x: ekf._markers(x)[1], lambda x: ekf._markers(x)[0], R=np.eye(4))
    assert np.allclose(ekf.ekf.x, ref.x, atol=1e-10) and np.allclose(ekf.ekf.P, ref.P, atol=1e-12)
    ekf.update_play(q)
    ref.update(q, lambda x: np.eye(3), lambda x: x, R=ekf._R_play)
    assert np.allclose(ekf.ekf.x, ref.x, atol=1e-10) and np.allclose(ekf.ekf.P, ref.P, atol=1e-12)


def test_marker_tracker_equals_filterpy_predict_update() -> None:
    from octscan_env.perception.markers import MarkerTracker

    a, b = MarkerTracker(0.5, 0.05), MarkerTracker(0.5, 0.05)
    B = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0], [0.0, 0.0]])  # model shift on the positions
    a.init(np.array([10.0, 20.0]))
    b.init(np.array([10.0, 20.0]))
    rng = np.random.default_rng(0)
    for _ in range(20):
        shift, z = rng.normal(size=2), rng.normal(size=2) * 3 + [10.0, 20.0]
        a.predict(shift)
        b.kf.predict(u=shift, B=B)
        a.update(z)
        b.kf.update(z)
    assert np.allclose(a.kf.x, b.kf.x, atol=1e-10) and np.allclose(a.kf.P, b.kf.P, atol=1e-12)
