"""ChArUco corner tracking between full detections (BoardEstimator.corners / track)."""

from __future__ import annotations

import cv2
import gymnasium as gym
import numpy as np
import pytest

import octscan_env  # noqa: F401
from octscan_env.config import VisionConfig
from octscan_env.perception.board_pose import (
    BoardEstimator,
    _clear_of,
    _saddle,
    instrument_outline,
)
from octscan_env.perception.vision import CHARUCO_SCALE
from octscan_env.sensors.camera import downsample, render_camera
from octscan_env.sim.simulator import STRASSimulator

S = CHARUCO_SCALE


@pytest.fixture(scope="module")
def scene():  # type: ignore[no-untyped-def]
    """A vision env, its board estimator with a reference pose at the start camera, and a renderer."""
    e = gym.make("OCTScanVision-v0")
    e.reset(seed=0)
    env = e.unwrapped
    r = env.sensing.renderer
    est = BoardEstimator(r.geometry, r.K, VisionConfig().charuco_window, full_every=5)
    q0 = env.start_q.copy()
    state0 = STRASSimulator(env.cfg).reset(q0, np.random.default_rng(0))
    grey0 = _grey(render_camera(r, state0, env.sim.true_kin))
    ids, px = est.corners(grey0, S)  # full detection: the reference corners
    ref = est.fit_pose(ids, px)
    assert ref is not None
    yield env, est, ref, state0
    e.close()


def _grey(rgb: np.ndarray) -> np.ndarray:
    """The grey frame at ``CHARUCO_SCALE`` (as ``CameraFrame.grey`` of a full frame)."""
    g = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    return downsample(g, (round(g.shape[0] * S), round(g.shape[1] * S)))


def _view(env, state0, dxy: tuple[float, float]):  # type: ignore[no-untyped-def]
    q = env.start_q.copy()
    q[3:5] += dxy
    state = STRASSimulator(env.cfg).reset(q, np.random.default_rng(0))
    img = render_camera(env.sensing.renderer, state, env.sim.true_kin)
    return _grey(img), state.camera - state0.camera  # (3,) true translation since the reference


@pytest.mark.parametrize("dxy", [(1.5, -1.0), (-3.0, 2.0)])
def test_tracked_corners_match_the_full_detection(scene, dxy) -> None:  # type: ignore[no-untyped-def]
    env, est, ref, state0 = scene
    grey, c_true = _view(env, state0, dxy)
    est.tracked = 0
    # the camera estimate is off by 0.3 mm (~2 px): the wide window absorbs it
    guess = c_true + np.array([0.3, -0.2, 0.0])
    tracked = est.track(grey, S, ref, guess, np.zeros((0, 2)), np.zeros(0))
    full = est.detect(grey)
    assert tracked is not None and full is not None
    ids_t, px_t = tracked
    ids_f, px_f = full[0], (full[1] + 0.5) / S - 0.5
    common = np.intersect1d(ids_t, ids_f)
    assert len(common) >= 0.8 * len(ids_f)
    d = np.hypot(*(px_t[np.searchsorted(ids_t, common)] - px_f[np.searchsorted(ids_f, common)]).T)
    assert np.median(d) < 0.2 and d.max() < 1.0, d
    c_t = est.translation(ids_t, px_t, ref, guess)
    c_f = est.translation(ids_f, px_f, ref, guess)
    # both fits see the true camera motion; tracking is no worse than the detector
    assert np.linalg.norm(c_t[:2] - c_true[:2]) < 0.05
    assert np.linalg.norm(c_t[:2] - c_f[:2]) < 0.05


def test_tracking_fails_when_the_prediction_disagrees(scene) -> None:  # type: ignore[no-untyped-def]
    env, est, ref, state0 = scene
    grey, c_true = _view(env, state0, (1.0, 1.0))
    for off in (1.5, 2.5, 5.0):  # 10-30 px off: beyond the wide window (points left in flat
        # regions, or pulled to a marker's corners, are no chessboard saddles)
        wrong = c_true + np.array([off, -0.3 * off, 0.0])
        assert est.track(grey, S, ref, wrong, np.zeros((0, 2)), np.zeros(0)) is None
    # corners(): tracking is due but fails, so the full detection runs (and resets the count)
    est.tracked = 1
    det = est.corners(grey, S, ref, wrong)
    assert det is not None and est.tracked == 0 and est.reference_ids is not None


def test_full_detection_period(scene) -> None:  # type: ignore[no-untyped-def]
    env, est, ref, state0 = scene
    grey, c_true = _view(env, state0, (0.5, 0.5))
    est.reference_ids = None  # nothing to track: a full detection (the reference corners)
    est.corners(grey, S, ref, c_true)
    kinds = []
    for _ in range(6):
        before = est.tracked
        est.corners(grey, S, ref, c_true)
        kinds.append("track" if est.tracked == before + 1 else "full")
    assert kinds == ["track", "track", "track", "track", "full", "track"]
    one = BoardEstimator(est.geometry, est.K, est.window, full_every=1)
    one.corners(grey, S)
    one.corners(grey, S, ref, c_true)
    assert one.tracked == 0  # full_every=1: never tracks


def test_corners_under_the_instrument_are_skipped() -> None:
    line = np.array([[0.0, 0.0], [100.0, 0.0]])
    half = np.array([10.0, 20.0])  # the band widens along the segment
    pts = np.array(
        [[0.0, 5.0], [0.0, 15.0], [100.0, 15.0], [50.0, 14.0], [50.0, 16.0], [130.0, 0.0]]
    )
    assert _clear_of(pts, line, half).tolist() == [False, True, False, False, True, True]
    assert _clear_of(pts, line[:1], half[:1]).all()  # no segment: nothing hidden


def test_instrument_outline_is_clipped_at_the_near_plane() -> None:
    e = gym.make("OCTScanVision-v0")
    e.reset(seed=0)
    env = e.unwrapped
    kin, q = env.sim.kin, env.start_q[:3]
    line, half = instrument_outline(kin, q, 0.6, 1.0, 3.0)
    assert kin.probe_axis_points(q)[0, 2] < 3.0  # the channel exit lies behind the near plane
    assert np.all(np.isfinite(line)) and np.all(half > 0)
    assert half[0] == pytest.approx(0.6 * kin.camera.fx / 3.0)  # the clipped end at z = near
    tip_px = kin.project_point(kin.instrument_pose(q).tip)
    assert np.min(np.hypot(*(line - np.array(tip_px)).T)) < 1e-6  # passes through the tip
    e.close()


def test_saddle_accepts_chessboard_corners_only() -> None:
    img = np.full((40, 40), 230, dtype=np.uint8)
    img[:20, :20] = img[20:, 20:] = 20  # a chessboard corner at (19.5, 19.5)
    img[30:, :10] = 20  # an L-shaped (single dark quadrant) corner at (9.5, 29.5)
    q = np.array([[19.5, 19.5], [5.0, 10.0], [19.5, 5.0], [9.5, 29.5]])
    # corner, flat region, edge, L corner
    assert _saddle(img, q).tolist() == [True, False, False, False]
