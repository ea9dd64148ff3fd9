"""OCT gap and contact state of known poses, ray casting, paths on the surface."""

from __future__ import annotations

import math

import numpy as np
import pytest

from octscan_env.config import PathConfig, SurfaceConfig
from octscan_env.errors import UnreachableError
from octscan_env.sim.kinematics import Kinematics
from octscan_env.sim.oct import (
    ContactState,
    aline_hit_distances,
    contact_state,
    eta_for_state,
    oct_gap,
)
from octscan_env.sim.paths import make_path
from octscan_env.sim.tissue import Cylinder, Plane, make_surface

M = np.array([-0.5, 0.0, -0.866025])
M = M / np.linalg.norm(M)
P0 = np.array([0.0, 0.0, 70.0])
R = 0.6


def _parallel_dir(m: np.ndarray) -> np.ndarray:
    n = np.cross(m, [0.0, 1.0, 0.0])
    return n / np.linalg.norm(n)


@pytest.mark.parametrize("height", [0.0, 0.3, 1.5, 2.9, 5.0])
def test_plane_gap_parallel_probe(height: float) -> None:
    plane = Plane(P0, M)
    tip = P0 + (R + height) * M
    assert oct_gap(plane, tip, _parallel_dir(M), R) == pytest.approx(height, abs=1e-9)


def test_plane_gap_tilted_probe_matches_ray_casting() -> None:
    plane = Plane(P0, M)
    n = _parallel_dir(M)
    tilt = 0.3
    n = math.cos(tilt) * n - math.sin(tilt) * M  # probe pointing slightly into the tissue
    tip = P0 + 2.0 * M
    formula = oct_gap(plane, tip, n, R)
    assert formula == pytest.approx(2.0 / math.cos(tilt) - R, rel=1e-9)
    _, hits = aline_hit_distances(plane, tip, n, 4096)
    assert hits.min() - R == pytest.approx(formula, abs=1e-4)


def test_gap_never_seen_when_probe_along_normal() -> None:
    plane = Plane(P0, M)
    assert oct_gap(plane, P0 + 2.0 * M, -M, R) == math.inf


@pytest.mark.parametrize("convex", [True, False])
def test_cylinder_gap_known_pose(convex: bool) -> None:
    cyl = Cylinder(P0, M, np.array([0.0, 1.0, 0.0]), 100.0, convex)
    n = np.array([0.0, 1.0, 0.0])  # along the cylinder axis: the nearest wall is straight along -m
    tip = P0 + 1.7 * M
    assert oct_gap(cyl, tip, n, R, n_alines=720) == pytest.approx(1.7 - R, abs=1e-3)
    assert cyl.signed_distance(tip) == pytest.approx(1.7, abs=1e-9)
    np.testing.assert_allclose(cyl.normal_at(P0), M, atol=1e-12)


def test_contact_states_and_eta() -> None:
    eta = (2.0, 0.2, -0.1)
    assert contact_state(5.0, 3.0) is ContactState.NONE
    assert contact_state(1.0, 3.0) is ContactState.NEAR
    assert contact_state(0.0, 3.0) is ContactState.CONTACT
    assert contact_state(-0.2, 3.0) is ContactState.CONTACT
    assert [eta_for_state(s, eta) for s in ContactState] == list(eta)


def test_plane_ray_intersection() -> None:
    plane = Plane(P0, M)
    d = np.array([[0.0, 0.0, 1.0]])
    assert plane.intersect_rays(np.zeros((1, 3)), d)[0] == pytest.approx(70.0)
    assert plane.intersect_rays(np.zeros((1, 3)), -d)[0] == math.inf


def test_circle_path_on_surface_with_paper_spacing(kin: Kinematics) -> None:
    surf = make_surface(SurfaceConfig())
    pts = make_path(PathConfig(), surf, kin)
    assert pts.shape == (189, 3)
    np.testing.assert_allclose(pts[0, :2], [-30.0, 0.0])
    assert max(abs(surf.signed_distance(p)) for p in pts) < 1e-9
    xy_step = np.linalg.norm(np.diff(pts[:, :2], axis=0), axis=1)
    np.testing.assert_allclose(xy_step, 2 * 30 * np.sin(1 / 60), rtol=1e-9)  # chord of 1 mm of arc


@pytest.mark.parametrize("kind", ["line", "ellipse"])
def test_other_paths_on_surface(kin: Kinematics, kind: str) -> None:
    surf = make_surface(SurfaceConfig(kind="cylinder"))
    pts = make_path(PathConfig(kind=kind), surf, kin)
    assert len(pts) > 10
    assert max(abs(surf.signed_distance(p)) for p in pts) < 1e-6


def test_polyline_back_projection(kin: Kinematics) -> None:
    surf = make_surface(SurfaceConfig())
    verts = ((200.0, 250.0), (400.0, 260.0), (450.0, 400.0))
    pts = make_path(PathConfig(kind="polyline", polyline_px=verts), surf, kin)
    assert max(abs(surf.signed_distance(p)) for p in pts) < 1e-9
    np.testing.assert_allclose(kin.project(pts[0]), verts[0], atol=1e-6)
    spacing = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert np.all(np.abs(spacing - 1.0) < 0.05)


def test_polyline_missing_the_surface_is_rejected(kin: Kinematics) -> None:
    surf = make_surface(SurfaceConfig(kind="cylinder", convex=True, radius=5.0))
    with pytest.raises(UnreachableError, match="do not hit"):
        make_path(PathConfig(kind="polyline", polyline_px=((0.0, 0.0), (10.0, 10.0))), surf, kin)


def test_cross3_is_np_cross() -> None:
    from octscan_env.sim.tissue import cross3

    rng = np.random.default_rng(0)
    for _ in range(1000):
        a, b = rng.standard_normal(3) * 10 ** rng.uniform(-3, 3), rng.standard_normal(3)
        assert np.array_equal(cross3(a, b), np.cross(a, b))


def _generic_cylinder_hits(cyl: Cylinder, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Ray-cylinder distances written out from the definition (the quadratic in lam of
    |perp(o + lam d - c)| = R), row by row: the reference for the one-origin fast paths."""
    out = np.empty(len(dirs))
    for k, (o, d) in enumerate(zip(origins, dirs, strict=True)):
        w = (o - cyl.center) - ((o - cyl.center) @ cyl.axis) * cyl.axis
        u = d - (d @ cyl.axis) * cyl.axis
        A, B, C = u @ u, 2.0 * (w @ u), w @ w - cyl.radius**2
        if (C < 0) if cyl.convex else (C > 0):
            out[k] = 0.0  # the origin in the tissue
            continue
        disc = B * B - 4.0 * A * C
        if A <= 1e-15 or disc < 0:
            out[k] = math.inf
            continue
        lam = (-B - math.sqrt(disc)) / (2 * A) if cyl.convex else (-B + math.sqrt(disc)) / (2 * A)
        out[k] = lam if lam >= 0 else math.inf
    return out


@pytest.mark.parametrize("convex", [True, False])
def test_cylinder_one_origin_ray_casts_match_the_definition(convex: bool) -> None:
    """The one-origin paths (a broadcast row, intersect_fan of the A-lines around a probe, the
    scalar A-line basis) give the distances of the definition: inf on a miss, 0 with the origin
    in the tissue, rays along the axis included."""
    from octscan_env.sim.tissue import aline_basis, aline_cos_sin, orthonormal_basis

    rng = np.random.default_rng(7)
    for _ in range(300):
        m = rng.standard_normal(3)
        m[2] = -abs(m[2]) - 0.2
        m /= np.linalg.norm(m)
        cyl = Cylinder(P0, m, rng.standard_normal(3), float(rng.uniform(8.0, 300.0)), convex)
        tip = P0 + rng.uniform(-3.0, 12.0) * m + rng.uniform(-20.0, 20.0, 3)
        n = rng.standard_normal(3)
        n /= np.linalg.norm(n)
        if rng.random() < 0.1:
            n = cyl.axis.copy()  # the probe along the axis: its A-lines are perpendicular to it
        e1, e2 = orthonormal_basis(n)
        f1, f2 = aline_basis(n)
        np.testing.assert_allclose(f1, e1, rtol=0, atol=1e-15)
        np.testing.assert_allclose(f2, e2, rtol=0, atol=1e-15)
        cs = aline_cos_sin(64)
        dirs = cs @ np.array([e1, e2])  # (64, 3)
        if rng.random() < 0.2:
            dirs[0] = cyl.axis  # a ray along the axis never meets the wall
        ref = _generic_cylinder_hits(cyl, np.tile(tip, (64, 1)), dirs)
        for got in (
            cyl.intersect_rays(np.broadcast_to(tip, dirs.shape), dirs),  # one origin, broadcast
            cyl.intersect_rays(tip[None, :], dirs),  # one origin, one row
            cyl.intersect_rays(np.tile(tip, (64, 1)), dirs),  # 64 origin rows: the general path
        ):
            assert np.array_equal(np.isinf(got), np.isinf(ref)) and np.array_equal(
                got == 0, ref == 0
            )
            fin = np.isfinite(ref)
            np.testing.assert_allclose(got[fin], ref[fin], rtol=1e-9, atol=1e-9)
        fan = cyl.intersect_fan(tip, f1, f2, cs)
        full = cyl.intersect_rays(np.broadcast_to(tip, (64, 3)), cs @ np.array([e1, e2]))
        assert np.array_equal(np.isinf(fan), np.isinf(full))
        np.testing.assert_allclose(fan[np.isfinite(fan)], full[np.isfinite(full)], rtol=1e-9)
        assert cyl.signed_distance(tip) == pytest.approx(
            float(cyl.signed_distances(tip[None, :])[0]), abs=1e-9
        )
