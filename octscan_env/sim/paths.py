"""Desired scan paths on the tissue surface, in F_c0 [mm]."""

from __future__ import annotations

import math

import numpy as np

from octscan_env.config import PathConfig
from octscan_env.errors import UnreachableError
from octscan_env.sim.kinematics import Kinematics
from octscan_env.sim.tissue import Surface, project_along_optical_axis


def resample(points: np.ndarray, spacing: float) -> np.ndarray:
    """Resample a polyline (N, D) at constant arc length ``spacing``; keeps both ends."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        raise UnreachableError("path has zero length")
    n = max(2, math.floor(s[-1] / spacing + 1e-9) + 1)
    si = np.linspace(0.0, (n - 1) * spacing, n)
    return np.column_stack([np.interp(si, s, points[:, k]) for k in range(points.shape[1])])


def path_xy(cfg: PathConfig) -> np.ndarray:
    """x-y samples (N, 2) of a circle, line or ellipse in F_c0 (not for polylines)."""
    x0, y0 = cfg.start_xy
    if cfg.kind == "circle":
        r = cfg.radius
        phi = np.arange(cfg.circle_samples(), dtype=float) * cfg.spacing / r  # (N,) [rad]
        return np.column_stack([x0 + r - r * np.cos(phi), y0 - r * np.sin(phi)])
    if cfg.kind == "line":
        s = np.arange(0.0, cfg.length + 1e-9, cfg.spacing)
        a = math.radians(cfg.direction_deg)
        return np.column_stack([x0 + s * math.cos(a), y0 + s * math.sin(a)])
    if cfg.kind == "ellipse":
        a, b = cfg.semi_axes
        phi = np.linspace(0.0, 2.0 * math.pi, 2000)
        dense = np.column_stack([x0 + a - a * np.cos(phi), y0 - b * np.sin(phi)])
        return resample(dense, cfg.spacing)
    raise ValueError(f"path_xy does not handle {cfg.kind!r}")


def make_path(cfg: PathConfig, surface: Surface, kin: Kinematics) -> np.ndarray:
    """Path points (N, 3) on the surface in F_c0.

    Circle, line and ellipse are defined in x-y and put on the surface along the optical axis
    (paper §V); a polyline drawn on the initial image is back-projected through the camera centre.
    """
    if cfg.kind == "polyline":
        rays = kin.back_project(np.asarray(cfg.polyline_px, dtype=float))  # (V, 3)
        lam = surface.intersect_rays(np.zeros_like(rays), rays)
        if not np.all(np.isfinite(lam)):
            bad = np.flatnonzero(~np.isfinite(lam)).tolist()
            raise UnreachableError(f"polyline vertices {bad} do not hit the tissue surface")
        verts = rays * lam[:, None]
        pts = resample(verts, cfg.spacing)
        # resampling cuts chords of a curved surface: put the samples back on it
        rays = pts / np.linalg.norm(pts, axis=1, keepdims=True)
        return rays * surface.intersect_rays(np.zeros_like(rays), rays)[:, None]
    pts = project_along_optical_axis(surface, path_xy(cfg))
    if not np.all(np.isfinite(pts)):
        raise UnreachableError(
            "part of the path does not lie on the tissue surface (no intersection along z)"
        )
    return pts
