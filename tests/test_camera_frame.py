"""Lazy camera frames (full / region / downsampled views) and the sensor / pipeline split."""

from __future__ import annotations

import cv2
import gymnasium as gym
import numpy as np
import pytest

import octscan_env  # noqa: F401
from baselines.servo import QPVisualServo
from octscan_env.config import BScanConfig
from octscan_env.perception.markers import segment_marker
from octscan_env.sensors.bscan import POOL_COLUMNS, noise_pool
from octscan_env.sensors.camera import downsample, instrument_axis_ck
from octscan_env.sensors.camera_frame import CameraFrame, upsample_grid


def _env(**kw):  # type: ignore[no-untyped-def]
    e = gym.make("OCTScanVision-v0", **kw)
    e.reset(seed=0)
    return e


def _frame(env) -> CameraFrame:  # type: ignore[no-untyped-def]
    u = env.unwrapped
    axis = instrument_axis_ck(u.sim.true_kin, u.state)
    cam = u.sensing.camera
    return cam.capture(u.state.camera, axis, u.state.direction, np.random.default_rng(0))


@pytest.mark.parametrize("surface", ["plane", "cylinder"])
def test_full_view_equals_the_renderer(surface: str) -> None:
    env = _env(surface=surface)
    u = env.unwrapped
    r = u.sensing.renderer
    ref = r.render(u.state.camera, instrument_axis_ck(u.sim.true_kin, u.state), u.state.direction)
    assert np.array_equal(_frame(env).full(), ref)


@pytest.mark.parametrize("surface", ["plane", "cylinder"])
def test_grey_view_is_the_luma_of_the_full_frame(surface: str) -> None:
    env = _env(surface=surface)
    ref = cv2.cvtColor(_frame(env).full(), cv2.COLOR_RGB2GRAY).astype(int)
    f = _frame(env)
    grey = f.grey()
    assert f.views_rendered == ["grey"] and grey.shape == ref.shape and grey.dtype == np.uint8
    diff = np.abs(grey - ref)
    assert diff.max() <= 2 and (diff > 0).mean() < 0.01  # rounding on anti-aliased edges


@pytest.mark.parametrize("surface", ["plane", "cylinder"])
def test_region_is_the_crop_of_the_full_frame(surface: str) -> None:
    env = _env(surface=surface)
    full = _frame(env).full()
    tip = env.unwrapped.sensing.perception.detections["filtered_px"][1].astype(int)
    boxes = [(0, 0, 61, 61), (659, 515, 720, 576), (100, 50, 281, 231)]
    boxes.append((tip[0] - 30, tip[1] - 30, tip[0] + 31, tip[1] + 31))
    for u0, v0, u1, v1 in boxes:
        reg = _frame(env).region(u0, v0, u1, v1)  # a fresh frame: rendered alone
        crop = full[v0:v1, u0:u1]
        assert reg.shape == crop.shape
        diff = np.abs(reg.astype(int) - crop).max(axis=2)
        # tissue and marker bands are identical; thick sheath lines may differ on edge pixels
        assert (diff > 0).mean() < 0.01
    # the tip marker centroid is the same in the window and in the full frame
    low, high = (105, 120, 60), (130, 255, 255)
    u0, v0, u1, v1 = boxes[-1]
    z_reg, _ = segment_marker(_frame(env).region(u0, v0, u1, v1), low, high, 6)
    z_full, _ = segment_marker(full, low, high, 6, boxes[-1])
    assert z_reg is not None and z_full is not None
    assert np.allclose(z_reg + np.array([u0, v0]), z_full, atol=1e-9)


def test_region_outside_the_image_raises() -> None:
    with pytest.raises(ValueError, match="outside"):
        _frame(_env()).region(-1, 0, 10, 10)


@pytest.mark.parametrize("surface", ["plane", "cylinder"])
def test_downsampled_view_matches_the_area_average(surface: str) -> None:
    env = _env(surface=surface)
    f = _frame(env)
    small = f.downsampled((144, 180))
    assert small.shape == (144, 180, 3) and small.dtype == np.uint8
    ref = downsample(f.full(), (144, 180))
    assert np.abs(small.astype(float) - ref).mean() < 8.0  # texture filtering differs slightly
    assert "downsampled" in f.views_rendered


def test_upsample_grid_crop_is_bit_identical_to_the_full_resize() -> None:
    rng = np.random.default_rng(0)
    grid = rng.integers(0, 256, (48, 60), dtype=np.uint8)
    big = cv2.resize(grid, (720, 576), interpolation=cv2.INTER_LINEAR)
    for u0, v0, w, h in [(0, 0, 61, 61), (331, 207, 61, 61), (659, 515, 61, 61)]:
        crop = upsample_grid(grid, (720, 576), (1.0, 1.0), (float(u0), float(v0)), (w, h))
        assert np.array_equal(crop, big[v0 : v0 + h, u0 : u0 + w])
    # the general (matrix) path agrees with resize to rounding
    gf = grid.astype(np.float32)
    bigf = cv2.resize(gf, (720, 576), interpolation=cv2.INTER_LINEAR)
    out = upsample_grid(gf, (720, 576), (0.5, 0.5), (10.0, 20.0), (40, 30))
    u = (np.arange(40) + 0.5) / 0.5 - 0.5 + 10.0
    v = (np.arange(30) + 0.5) / 0.5 - 0.5 + 20.0
    # samples at half-pixel positions of the full map: bilinear between its pixels
    ref = cv2.remap(
        bigf, *np.meshgrid(u.astype(np.float32), v.astype(np.float32)), cv2.INTER_LINEAR
    )
    assert np.abs(out - ref).max() < 0.5


def test_pipeline_renders_only_marker_windows_between_charuco_frames() -> None:
    env = _env()
    u = env.unwrapped
    p = u.sensing.perception
    policy = QPVisualServo.from_env(env)
    obs, _ = env.reset(seed=1)
    policy.reset()
    views: list[list[str]] = []
    for _ in range(45):
        obs, _, term, trunc, _ = env.step(policy.predict(obs)[0])
        views.append(list(u.sensing.last_reading.frame.views_rendered))
        assert p.detections["raw_px"][1] is not None
        if term or trunc:
            break
    for k, v in enumerate(views, start=1):  # frame k (frame 0 was the reset)
        assert ("grey" in v) == (k % p.cfg.charuco_every == 0)  # the ChArUco frames
        assert "full" not in v
        assert "downsampled" in v
    assert not hasattr(p, "sim")  # the pipeline reads the world only through its sensors


@pytest.mark.parametrize("render", [{}, {"noise_std": 2.0, "n_specular": 3}])
def test_same_seed_same_images(render: dict) -> None:
    kw = {"vision": {"render": render}}
    a, b = gym.make("OCTScanVision-v0", **kw), gym.make("OCTScanVision-v0", **kw)
    oa, _ = a.reset(seed=3)
    ob, _ = b.reset(seed=3)
    act = np.zeros(5, dtype=np.float32)
    for _ in range(25):
        assert np.array_equal(oa["camera"], ob["camera"]) and np.array_equal(oa["oct"], ob["oct"])
        oa, *_ = a.step(act)
        ob, *_ = b.step(act)
    assert np.array_equal(
        a.unwrapped.sensing.last_reading.camera, b.unwrapped.sensing.last_reading.camera
    )  # the full frame on demand is deterministic too


def test_bscan_noise_pool_follows_the_pixel_model() -> None:
    """Pool pixels: independent across columns, shifted windows of one depth profile, and the
    model's mean grey (background, Beer-Lambert decay below the surface)."""
    cfg = BScanConfig()
    band, windows = noise_pool(cfg)
    L = cfg.rows - cfg.band
    assert band.shape == (POOL_COLUMNS, cfg.band) and windows.shape == (POOL_COLUMNS, L + 1, L)
    assert np.array_equal(windows[:, 3, 1:], windows[:, 4, :-1])  # window o + 1 = o shifted
    surface = windows[:, L, :].astype(float)  # tissue from the first row below the bands
    assert surface[:, 0].mean() > surface[:, 20].mean() + 40  # decay with depth
    rng = np.random.default_rng(0)
    k = 255.0 / cfg.dynamic_range_db
    bg = 10 ** (cfg.noise_floor_db / 10) * rng.standard_exponential(200_000)
    g = 10 * k * (
        np.log10(bg) + cfg.dynamic_range_db / 10
    ) + cfg.additive_std * rng.standard_normal(bg.size)
    expected = np.clip(g, 0, 255).mean()
    assert abs(windows[:, 0, :].astype(float).mean() - expected) < 1.0  # background only
    corr = np.corrcoef(surface[:-1, 5], surface[1:, 5])[0, 1]
    assert abs(corr) < 0.05


@pytest.mark.parametrize("convex", [True, False])
def test_cylinder_ray_grid_matches_the_generic_ray_cast(convex: bool) -> None:
    from octscan_env.config import EnvConfig, SurfaceConfig
    from octscan_env.sensors.camera import CameraRenderer
    from octscan_env.sensors.camera_grid import CylinderRayGrid

    cfg = EnvConfig(surface=SurfaceConfig(kind="cylinder", radius=60.0, convex=convex))
    r = CameraRenderer(cfg.camera, cfg.surface, cfg.robot)
    grid = CylinderRayGrid(r)
    for cam in (np.zeros(3), np.array([3.0, -2.0, 0.0]), np.array([-10.0, 5.0, 0.0])):
        light, X = r.coarse_light(cam)
        assert X is not None
        mx, my = r.cylinder_texture_grid(X)
        light2, mx2, my2 = grid(cam)
        assert np.allclose(light, light2, atol=1e-12)
        assert np.allclose(mx, mx2, atol=1e-3) and np.allclose(my, my2, atol=1e-3)
