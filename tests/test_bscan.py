"""B-scan synthesis and the §VI-B contact detection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from octscan_env.config import BScanConfig, SurfaceConfig
from octscan_env.errors import ConfigError
from octscan_env.perception.contact import detect_contact
from octscan_env.sensors.bscan import BScanSimulator
from octscan_env.sim.oct import ContactState, contact_state, oct_gap
from octscan_env.sim.tissue import Plane, make_surface

R_SHEATH = 0.6
RANGE = 3.0
M = np.array([-0.5, 0.0, -0.866025])
M = M / np.linalg.norm(M)
P0 = np.array([0.0, 0.0, 70.0])


def _parallel_dir(m: np.ndarray, roll: float = 0.0) -> np.ndarray:
    a = np.cross(m, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(m, a)
    return math.cos(roll) * a + math.sin(roll) * b


def test_known_pose_gives_expected_h_i_and_state() -> None:
    cfg = BScanConfig()
    sim = BScanSimulator(cfg, R_SHEATH)
    plane = Plane(P0, M)
    n = _parallel_dir(M)
    rng = np.random.default_rng(0)
    for gap, h_expected, state in [
        (0.5, cfg.band + math.ceil(0.5 / cfg.pixel_size), ContactState.NEAR),
        (1.0, cfg.band + math.ceil(1.0 / cfg.pixel_size), ContactState.NEAR),
        (-0.05, cfg.band, ContactState.CONTACT),
        (0.0, cfg.band, ContactState.CONTACT),
        (0.03, cfg.band + 1, ContactState.NEAR),
        (2.9, cfg.band + math.ceil(2.9 / cfg.pixel_size), ContactState.NEAR),
    ]:
        tip = P0 + M * (R_SHEATH + gap)
        img = sim.render(plane, tip, n, rng)
        assert img.dtype == np.uint8 and img.shape == (cfg.rows, cfg.n_alines)
        det = detect_contact(img, cfg, RANGE)
        assert det.h_i == h_expected, (gap, det.h_i, h_expected)
        assert det.state == state
        assert det.gap_mm == pytest.approx((h_expected - cfg.band) * cfg.pixel_size)
    far = sim.render(plane, P0 + M * (R_SHEATH + 8.0), n, rng)
    det = detect_contact(far, cfg, RANGE)
    assert det.state == ContactState.NONE and det.h_i is None
    assert not det.processed.any()


def test_bands_and_decay_are_visible() -> None:
    cfg = BScanConfig()
    sim = BScanSimulator(cfg, R_SHEATH)
    gaps = np.full(cfg.n_alines, 1.0)
    img = sim.synthesize(gaps, np.random.default_rng(1)).astype(float)
    start = cfg.band + math.ceil(1.0 / cfg.pixel_size)
    assert img[: cfg.h_s].mean() > 230  # bright sheath
    assert img[cfg.band : start - 2].mean() < 80  # dark gap
    # Beer-Lambert: mean brightness decreases with depth in the tissue
    assert img[start : start + 3].mean() > img[start + 12 : start + 15].mean() + 20


def test_filters_remove_salt_and_small_clusters() -> None:
    """Noise alone (salt + clusters, no tissue) must classify as I, and each filter is needed."""
    cfg = BScanConfig(salt_prob=0.01, cluster_rate=6.0)
    sim = BScanSimulator(cfg, R_SHEATH)
    rng = np.random.default_rng(2)
    states = [
        detect_contact(sim.synthesize(np.full(cfg.n_alines, np.inf), rng), cfg, RANGE).state
        for _ in range(30)
    ]
    assert all(s == ContactState.NONE for s in states)
    # without the filters the same noise creates false detections: the neighbour count removes
    # the salt, only the area threshold removes the clusters
    kw = {"salt_prob": 0.01, "cluster_rate": 6.0}
    configs = {
        "none": BScanConfig(**kw, min_neighbours=0, min_area=1),
        "neighbours only": BScanConfig(**kw, min_area=1),
        "area only": BScanConfig(**kw, min_neighbours=0),
    }
    false = dict.fromkeys(configs, 0)
    for seed in range(20):
        img = sim.synthesize(np.full(cfg.n_alines, np.inf), np.random.default_rng(100 + seed))
        for name, c in configs.items():
            false[name] += detect_contact(img, c, RANGE).state != ContactState.NONE
    assert false["none"] == 20 and false["neighbours only"] >= 18 and false["area only"] == 0, false


def test_tissue_across_the_seam_is_kept() -> None:
    cfg = BScanConfig()
    sim = BScanSimulator(cfg, R_SHEATH)
    gaps = np.full(cfg.n_alines, np.inf)
    gaps[:3] = 0.5  # a narrow group split by the 0 / 360 deg seam
    gaps[-3:] = 0.5
    det = detect_contact(sim.synthesize(gaps, np.random.default_rng(3)), cfg, RANGE)
    assert det.state == ContactState.NEAR


def _sweep(surface_cfg: SurfaceConfig, n_poses: int, seed: int) -> float:
    cfg = BScanConfig()
    sim = BScanSimulator(cfg, R_SHEATH)
    surf = make_surface(surface_cfg)
    rng = np.random.default_rng(seed)
    correct = 0
    for _ in range(n_poses):
        gap0 = rng.uniform(-0.3, 3.6)
        # probe near-parallel to the surface (tilt up to 25 deg), random roll
        tilt = math.radians(rng.uniform(-25, 25))
        n = _parallel_dir(M, rng.uniform(0, 2 * math.pi))
        n = math.cos(tilt) * n + math.sin(tilt) * M
        n /= np.linalg.norm(n)
        base = P0 + rng.uniform(-5, 5) * _parallel_dir(M, 1.0)
        base = base - surf.signed_distance(base) * surf.normal_at(base)  # onto the surface
        tip = base + M * (R_SHEATH + gap0)
        truth = contact_state(oct_gap(surf, tip, n, R_SHEATH, cfg.n_alines), RANGE)
        det = detect_contact(sim.render(surf, tip, n, rng), cfg, RANGE)
        correct += int(det.state == truth)
    return correct / n_poses


@pytest.mark.parametrize(
    "surface",
    [
        SurfaceConfig(),
        SurfaceConfig(kind="cylinder", radius=30.0),
        SurfaceConfig(kind="cylinder", radius=40.0, convex=False),
    ],
    ids=["plane", "convex-cylinder", "lumen"],
)
def test_contact_classification_sweep_is_99_percent_correct(surface: SurfaceConfig) -> None:
    assert _sweep(surface, 400, seed=7) >= 0.99


def test_synthesis_is_deterministic_given_rng() -> None:
    sim = BScanSimulator()
    gaps = np.linspace(0.0, 2.0, sim.cfg.n_alines)
    a = sim.synthesize(gaps, np.random.default_rng(5))
    b = sim.synthesize(gaps, np.random.default_rng(5))
    c = sim.synthesize(gaps, np.random.default_rng(6))
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_bad_inputs() -> None:
    cfg = BScanConfig()
    sim = BScanSimulator(cfg)
    with pytest.raises(ValueError, match="shape"):
        sim.synthesize(np.zeros(3), np.random.default_rng(0))
    with pytest.raises(ValueError, match="NaN"):
        sim.synthesize(np.full(cfg.n_alines, np.nan), np.random.default_rng(0))
    with pytest.raises(ValueError, match="uint8 B-scan"):
        detect_contact(np.zeros((10, 10), np.uint8), cfg, RANGE)
    with pytest.raises(ValueError, match="range_mm"):
        detect_contact(np.zeros((cfg.rows, cfg.n_alines), np.uint8), cfg, 0.0)
    with pytest.raises(ValueError, match="r_sheath"):
        BScanSimulator(cfg, -1.0)
    with pytest.raises(ConfigError, match="rows"):
        BScanConfig(rows=20)
    with pytest.raises(ConfigError, match="min_area"):
        BScanConfig(min_area=0)
    with pytest.raises(ConfigError, match="pixel_size"):
        BScanConfig(pixel_size=0.0)


def test_windowed_top_row_equals_labelling_every_row() -> None:
    """_large_groups labels TOP_WINDOW rows only; it must give the top of the whole labelling."""
    from octscan_env.perception.contact import TOP_WINDOW, _large_groups, _top_of_large

    rng = np.random.default_rng(0)
    for i in range(600):
        binary = (rng.random((70, 96)) < rng.uniform(0.005, 0.2)).astype(np.uint8)
        if i % 3 == 1:  # a thin line: small in the window, large below it
            c, r = rng.integers(0, 96), rng.integers(0, 50)
            binary[r : r + rng.integers(3, 2 * TOP_WINDOW), c] = 1
        if i % 3 == 2:  # a group across the 0/360 deg seam
            r = rng.integers(0, 60)
            binary[r, :3] = binary[r, -4:] = binary[r + 1, 0] = 1
        for min_area in (3, 12):
            assert _large_groups(binary, min_area, 10)[0] == _top_of_large(binary, min_area)
    line = np.zeros((70, 96), dtype=np.uint8)
    line[5 : 5 + 2 * TOP_WINDOW, 40] = 1  # 24 px: large, though only 12 in the window
    line[30:, :] = 1
    assert _large_groups(line, 20, 10)[0] == 5
