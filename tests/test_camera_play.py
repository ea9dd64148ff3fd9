"""Camera play tracker with an uncertain J_c, and the motion-triggered ChArUco frames."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import octscan_env  # noqa: F401
from baselines.servo import QPVisualServo
from octscan_env.config import EnvConfig
from octscan_env.perception.camera_play import CameraPlayTracker, inverse_rows_prior
from octscan_env.sim.actuation import play_operator
from octscan_env.sim.kinematics import Kinematics

W_LO, W_HI = np.array([0.05, 0.05]), np.array([0.13, 0.13])  # BacklashConfig camera tendons
GAINS, ROT = (0.97, 1.03), (-0.02, 0.02)  # BacklashConfig J_c ranges


def _kin() -> Kinematics:
    cfg = EnvConfig()
    return Kinematics(cfg.robot, cfg.camera)


def _true_jc(kin: Kinematics, gains: tuple[float, float], rot: float) -> np.ndarray:
    c, s = np.cos(rot), np.sin(rot)
    return np.array([[c, -s], [s, c]]) @ kin.J_c[:2] @ np.diag(gains)  # as model_errors does


def _run(
    tracker: CameraPlayTracker, kin: Kinematics, J: np.ndarray, rng: np.random.Generator
) -> tuple[float, float]:
    """A random-scene-like camera motion (20 mm out at 2 mm a step, 9 mm back, 9 mm sideways),
    a board fit every step; the anchor error and the mean camera error after the reversal [mm]."""
    width = rng.uniform(W_LO, W_HI)  # (2,) tendon widths
    y = 0.5 * width * rng.uniform(-1, 1, 2)  # (2,) true tendons at the start (commands 0)
    y_anchor, cam0 = y.copy(), J @ y
    tracker.reset(np.zeros(2))
    tracker.update(np.zeros(2))  # the first board detection
    d = rng.choice([-1.0, 1.0], 2) / np.sqrt(2.0)  # both tendons move (and reverse)
    side = np.array([-d[1], d[0]])
    out = [2.0 * k * d for k in range(1, 11)]
    back = [(20 - 1.5 * k) * d for k in range(1, 7)]
    cmds = out + back + [11 * d + 1.5 * k * side for k in range(1, 7)]
    errs = []
    for cam_cmd in cmds:
        y = play_operator(kin.J_c_inv @ cam_cmd, y, width)
        tracker.predict(cam_cmd)
        tracker.update(J @ (y - y_anchor) + rng.normal(0, 0.01, 2))  # the board: accurate
        errs.append(float(np.hypot(*(tracker.camera - J @ y))))
    return float(np.hypot(*(tracker.anchor - cam0))), float(np.mean(errs[len(out) + 2 :]))


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_tracker_learns_jc_and_the_start_offset(seed: int) -> None:
    """With J_c off by 2-3 % / 0.015 rad, the regressed filter recovers J_c and places the
    camera's start inside its 0.8-2 mm play to a fraction of it; a filter that assumes the
    nominal J_c (the former tracker's model) settles on a wrong hypothesis."""
    kin = _kin()
    rng = np.random.default_rng(seed)
    gains = (1.0 + rng.choice([-1, 1]) * 0.025, 1.0 + rng.choice([-1, 1]) * 0.025)
    J = _true_jc(kin, gains, rng.choice([-1, 1]) * 0.015)
    tr = CameraPlayTracker(kin, (W_LO, W_HI), 0.05, (GAINS, ROT))
    anchor_err, cam_err = _run(tr, kin, J, np.random.default_rng(seed + 100))
    assert np.abs(tr.jacobian - J).max() < 0.1  # [mm/mm] of 15.4: the prior std is 0.27
    # the former tracker (nominal J_c, a 9 x 17 grid): anchor 0.07-0.25 mm off at these seeds
    assert anchor_err < 0.1 and cam_err < 0.1  # [mm]
    nominal = CameraPlayTracker(kin, (W_LO, W_HI), 0.05)  # J_c assumed exact
    _, nominal_cam = _run(nominal, kin, J, np.random.default_rng(seed + 100))
    assert nominal_cam > 2 * cam_err


def test_inverse_rows_prior_spans_the_ranges() -> None:
    """The rows' prior std matches the J_c draws' spread (gain and rotation ranges)."""
    kin = _kin()
    A = kin.J_c_inv
    covs = inverse_rows_prior(A, GAINS, ROT)
    assert inverse_rows_prior(A, (1.0, 1.0), (0.0, 0.0)) == [None, None]  # J_c known
    rng = np.random.default_rng(0)
    rows = np.array(
        [
            np.linalg.inv(_true_jc(kin, tuple(rng.uniform(*GAINS, 2)), rng.uniform(*ROT)))
            for _ in range(4000)
        ]
    )  # (4000, 2, 2)
    for i in range(2):
        np.testing.assert_allclose(rows[:, i].mean(axis=0), A[i], atol=2e-4)
        np.testing.assert_allclose(np.cov(rows[:, i].T), covs[i], rtol=0.1, atol=1e-7)


def _fits(config: dict, steps: int = 12) -> tuple[list[bool], list[np.ndarray]]:
    env = gym.make("OCTScanBacklashVision-v0", config=config)
    pol = QPVisualServo.from_env(env)
    obs, _ = env.reset(seed=0)
    b = env.unwrapped
    ran, cmds = [], [np.array(b.state.q_cmd[3:5])]  # the commanded camera at reset first
    for t in range(steps):
        obs, *_ = env.step(pol.predict(obs, episode_start=np.array([t == 0]))[0])
        ran.append(bool(b.sensing.perception.detections["charuco_ran"]))
        cmds.append(np.array(b.state.q_cmd[3:5]))
    return ran, cmds


def test_board_fit_when_the_camera_command_moved() -> None:
    """charuco_motion: a ChArUco frame exactly when the commanded camera moved that far (either
    axis) since the last one; without it only the period triggers one."""
    period = {"charuco_every": 1000}
    ran, _ = _fits({"vision": {**period, "charuco_motion": 0.0}})
    assert not any(ran)  # frame 0 (reset) only
    ran, cmds = _fits({"vision": {**period, "charuco_motion": 0.5}})
    last = cmds[0]
    for fit, cmd in zip(ran, cmds[1:], strict=True):
        assert fit == bool(np.abs(cmd - last).max() >= 0.5)
        last = cmd if fit else last
    assert any(ran)
