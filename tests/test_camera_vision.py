"""Camera rendering and the vision pipeline: markers, Kalman through dropouts, ChArUco, registration."""

from __future__ import annotations

import math
import pickle

import gymnasium as gym
import numpy as np
import pytest

import octscan_env  # noqa: F401
from baselines.servo import QPVisualServo
from octscan_env.config import EnvConfig, Occluder, RenderConfig, SurfaceConfig, VisionConfig
from octscan_env.errors import ConfigError
from octscan_env.perception.board_pose import BoardEstimator
from octscan_env.perception.markers import MarkerTracker, segment_marker
from octscan_env.perception.registration import (
    marker_points,
    register_markers,
)
from octscan_env.sensors.board import BoardModel
from octscan_env.sensors.camera import CameraRenderer, downsample, render_camera
from octscan_env.sim.kinematics import Kinematics
from octscan_env.sim.simulator import STRASSimulator

CFG = VisionConfig()


@pytest.fixture(scope="module")
def env():  # type: ignore[no-untyped-def]
    e = gym.make("OCTScanVision-v0")
    e.reset(seed=0)
    yield e.unwrapped
    e.close()


def _truth_px(kin: Kinematics, state) -> np.ndarray:  # type: ignore[no-untyped-def]
    return np.array(
        [kin.project_point(state.bend_end - state.camera), kin.project_point(state.tip_ck)]
    )


def test_render_shape_dtype_and_occlusion(env) -> None:  # type: ignore[no-untyped-def]
    p = env.sensing
    img = render_camera(p.renderer, env.state, env.sim.true_kin)
    assert img.shape == (576, 720, 3) and img.dtype == np.uint8
    tip = np.round(_truth_px(env.kin, env.state)[1]).astype(int)
    # the probe is drawn over the tissue: the tip marker pixel carries the marker colour (blue)
    r, g, b = (int(v) for v in img[tip[1], tip[0]])
    assert b > 150 and b > r + 80 and b > g + 80
    occ = Occluder((float(tip[0]), float(tip[1])), 20.0, start=0, frames=1)
    dark = p.renderer.render(
        env.state.camera,
        p.renderer.kin.probe_axis_points(env.state.q_true[:3]),
        env.state.direction,
        [occ],
        frame=0,
    )
    assert dark[tip[1], tip[0]].max() < 40
    later = p.renderer.render(
        env.state.camera,
        p.renderer.kin.probe_axis_points(env.state.q_true[:3]),
        env.state.direction,
        [occ],
        frame=1,
    )
    assert later[tip[1], tip[0]].max() > 100


@pytest.mark.parametrize(
    "render_cfg",
    [RenderConfig(), RenderConfig(noise_std=3.0, n_specular=6)],
    ids=["clean", "noise+specular"],
)
def test_marker_detection_within_one_pixel(env, render_cfg: RenderConfig) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(0)
    sim = STRASSimulator(env.cfg)
    board = BoardModel(env.cfg.surface, render_cfg, env.task.path.mean(0))
    renderer = CameraRenderer(env.cfg.camera, env.cfg.surface, env.cfg.robot, render_cfg, board)
    errs = []
    for _ in range(12):
        q = env.start_q + rng.uniform(-1, 1, 5) * np.array([0.4, 0.3, 8.0, 8.0, 8.0])
        q[2] = min(q[2], 99.0)
        state = sim.reset(q, rng)
        img = render_camera(renderer, state, sim.true_kin, rng=rng)
        truth = _truth_px(sim.kin, state)
        for k in range(2):
            z, _ = segment_marker(img, CFG.hsv_low[k], CFG.hsv_high[k], CFG.min_marker_area)
            assert z is not None, (q, k)
            errs.append(float(np.hypot(*(z - truth[k]))))
    assert max(errs) < 1.0, max(errs)


def test_kalman_bridges_a_dropout(env) -> None:  # type: ignore[no-untyped-def]
    e = gym.make("OCTScanVision-v0")
    base = e.unwrapped
    pol = QPVisualServo.from_env(e)
    obs, _ = e.reset(seed=3)
    errors, missed = [], 0
    for k in range(45):
        if k == 25:  # a dark blob over both markers for 10 frames
            truth = _truth_px(base.kin, base.state)
            cu, cv = (float(v) for v in truth.mean(axis=0))
            base.sensing.occluders.append(Occluder((cu, cv), 110.0, base.sensing.frame, 10))
        a, _ = pol.predict(obs)
        obs, *_ = e.step(a)
        if 25 <= k < 35:
            det = base.sensing.perception.detections
            missed += sum(z is None for z in det["raw_px"])
            truth = _truth_px(base.kin, base.state)
            errors.append(np.hypot(*(det["filtered_px"] - truth).T).max())
    assert missed == 20  # both markers really lost for 10 frames
    assert max(errors) < 3.0, errors
    # and the detections are picked up again afterwards
    assert all(z is not None for z in base.sensing.perception.detections["raw_px"])
    e.close()


def test_tracker_reacquires_after_drift() -> None:
    """A prediction that drifted beyond the gate is abandoned after ``reinit_after`` frames."""
    e = gym.make("OCTScanVision-v0")
    base = e.unwrapped
    pol = QPVisualServo.from_env(e)
    obs, _ = e.reset(seed=4)
    for _ in range(5):
        obs, *_ = e.step(pol.predict(obs)[0])
    trk = base.sensing.perception.trackers[1]
    trk.kf.x[0] += 60.0  # corrupt the tip track: far outside the 25 px gate
    n = base.sensing.perception.cfg.reinit_after
    errors = []
    for _ in range(n + 3):
        obs, *_ = e.step(pol.predict(obs)[0])
        truth = _truth_px(base.kin, base.state)[1]
        errors.append(
            float(np.hypot(*(base.sensing.perception.detections["filtered_px"][1] - truth)))
        )
    assert errors[0] > 20.0  # really lost (detections gated out) ...
    assert errors[-1] < 1.0  # ... and re-acquired
    e.close()


def test_tracker_prediction_uses_model_shift() -> None:
    trk = MarkerTracker(0.5, 0.5)
    trk.init(np.array([100.0, 50.0]))
    assert np.allclose(trk.predict(np.array([3.0, -2.0])), [103.0, 48.0])
    trk.update(np.array([103.2, 48.1]))
    assert np.allclose(trk.position, [103.2, 48.1], atol=0.2)


@pytest.mark.parametrize("camera_xy", [(0.0, 0.0), (8.0, -6.0), (-10.0, 12.0), (14.0, 9.0)])
def test_charuco_normal_within_two_degrees(env, camera_xy: tuple[float, float]) -> None:  # type: ignore[no-untyped-def]
    r = env.sensing.renderer
    est = BoardEstimator(r.geometry, r.K)
    q = env.start_q.copy()
    q[3:5] = camera_xy
    state = STRASSimulator(env.cfg).reset(q, np.random.default_rng(0))
    img = render_camera(r, state, env.sim.true_kin)
    pose = est.estimate(img)
    assert pose is not None and pose.n_corners >= 20
    m_est = -pose.R[:, 2]  # board z points into the tissue
    m_true = np.asarray(env.cfg.surface.normal) / np.linalg.norm(env.cfg.surface.normal)
    angle = math.degrees(math.acos(np.clip(m_est @ m_true, -1, 1)))
    assert angle < 2.0, angle
    # translation: the board origin seen from the translated camera
    assert np.allclose(pose.t, r.geometry.board2c0_t - state.camera, atol=1.0)


def test_charuco_on_cylinder_gives_local_normal() -> None:
    cfg = EnvConfig(surface=SurfaceConfig(kind="cylinder", radius=60.0))
    r = CameraRenderer(cfg.camera, cfg.surface, cfg.robot, RenderConfig())
    est = BoardEstimator(r.geometry, r.K)
    # instrument withdrawn behind the camera: only the board is seen
    axis = np.array([[-13.3, 6.2, -34.3 + 1.0], [-13.3, 6.2, -30.0]])
    img = r.render(np.array([3.0, -2.0, 0.0]), axis, np.array([0.0, 0.0, 1.0]))
    pose = est.estimate(img)
    assert pose is not None
    surf = est.surface_c0(pose, np.array([3.0, -2.0, 0.0]))
    rays = np.array([[x, y, 1.0] for x in (-0.1, 0.0, 0.15) for y in (-0.1, 0.1)])
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    lam = r.surface.intersect_rays(np.zeros_like(rays), rays)
    assert np.all(np.isfinite(lam))
    normals_true = np.array([r.surface.normal_at(p) for p in rays * lam[:, None]])
    assert np.ptp(normals_true[:, 0]) > 0.1  # the normal really changes across the view
    for p, n_true in zip(rays * lam[:, None], normals_true, strict=True):
        ang = math.degrees(math.acos(np.clip(surf.normal_at(p) @ n_true, -1, 1)))
        assert ang < 2.0, (p, ang)


def test_registration_recovers_q_ins(kin: Kinematics) -> None:
    rng = np.random.default_rng(4)
    for _ in range(10):
        q_true = np.array([rng.uniform(0.5, 2.5), rng.uniform(0.6, 1.8), rng.uniform(60, 95)])
        px = kin.project(marker_points(kin, q_true)[0])
        prior = q_true + rng.uniform(-1, 1, 3) * np.array([0.05, 0.05, 1.5])
        q, rms = register_markers(
            kin, prior, px, np.array([0.3, 0.3, 3.0]), np.zeros(3), iterations=6
        )
        assert rms < 1e-3
        assert np.allclose(q, q_true, atol=np.array([1e-4, 1e-4, 1e-2])), (q, q_true)
        # the estimate stays on the prior's (alpha, beta) branch
        assert abs(q[0] - q_true[0]) < 0.1 and np.sign(q[1]) == np.sign(q_true[1])


def test_registration_respects_the_box(kin: Kinematics) -> None:
    q_true = np.array([1.0, 1.2, 80.0])
    px = kin.project(marker_points(kin, q_true)[0])
    prior = q_true + np.array([0.5, 0.0, 0.0])
    box = np.array([0.1, 0.1, 1.0])
    q, _ = register_markers(kin, prior, px, box, np.zeros(3), iterations=5)
    assert np.all(np.abs(q - prior) <= box + 1e-9)


def test_downsample_and_bad_inputs() -> None:
    img = np.random.default_rng(0).integers(0, 255, (576, 720, 3), dtype=np.uint8)
    small = downsample(img, (144, 180))
    assert small.shape == (144, 180, 3) and small.dtype == np.uint8
    ref = img.reshape(144, 4, 180, 4, 3).mean(axis=(1, 3))
    assert np.abs(small.astype(float) - ref).max() <= 1.0  # a 4x4 box average
    assert downsample(img, (100, 90)).shape == (100, 90, 3)
    with pytest.raises(ValueError, match="positive"):
        downsample(img, (0, 10))
    with pytest.raises(ConfigError, match="marker_mm"):
        RenderConfig(marker_mm=12.0)
    with pytest.raises(ConfigError, match="dictionary"):
        RenderConfig(dictionary="DICT_NOPE")
    with pytest.raises(ConfigError, match="charuco_every"):
        VisionConfig(charuco_every=0)
    with pytest.raises(ConfigError, match="camera_source"):
        VisionConfig(camera_source="oracle")


def test_renderer_pickles(env) -> None:  # type: ignore[no-untyped-def]
    r = env.sensing.renderer
    r2 = pickle.loads(pickle.dumps(r))
    axis = r.kin.probe_axis_points(env.state.q_true[:3])
    a = r.render(env.state.camera, axis, env.state.direction)
    b = r2.render(env.state.camera, axis, env.state.direction)
    assert np.array_equal(a, b)
