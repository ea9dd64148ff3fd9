"""Random scenes: a tissue surface and a scan path drawn from a :class:`ScenarioConfig`.

Only the geometry is drawn here (from the caller's RNG); whether the robot can scan it is decided
by the whole-path sweep of :mod:`octscan_env.sim.feasibility` (the env re-draws on failure).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np

from octscan_env.config import CameraConfig, PathConfig, SurfaceConfig
from octscan_env.config.scenario import ScenarioConfig
from octscan_env.errors import ConfigError, UnreachableError
from octscan_env.sim.tissue import orthonormal_basis

T = TypeVar("T")


def draw_surface(sc: ScenarioConfig, rng: np.random.Generator) -> SurfaceConfig:
    """Plane or cylinder through (0, 0, depth), normal tilted ``tilt_deg`` in any azimuth."""
    kind = str(sc.surfaces[int(rng.integers(len(sc.surfaces)))])
    tilt = math.radians(rng.uniform(*sc.tilt_deg))
    az = rng.uniform(0.0, 2.0 * math.pi)
    normal = (
        -math.sin(tilt) * math.cos(az),
        -math.sin(tilt) * math.sin(az),
        -math.cos(tilt),
    )
    point = (0.0, 0.0, float(rng.uniform(*sc.depth)))
    if kind == "plane":
        return SurfaceConfig(kind="plane", point=point, normal=normal)
    e1, e2 = orthonormal_basis(np.array(normal))
    psi = rng.uniform(0.0, math.pi)
    axis = math.cos(psi) * e1 + math.sin(psi) * e2  # (3,) in the tangent plane
    return SurfaceConfig(
        kind="cylinder",
        point=point,
        normal=normal,
        radius=float(rng.uniform(*sc.cylinder_radius)),
        axis=(float(axis[0]), float(axis[1]), float(axis[2])),
        convex=kind == "convex",
    )


def draw_path(
    sc: ScenarioConfig, camera: CameraConfig, depth: float, rng: np.random.Generator
) -> PathConfig:
    """Circle, ellipse, line or polyline of size ``path_size`` centred near the optical axis."""
    kind = str(sc.paths[int(rng.integers(len(sc.paths)))])
    rho, phi = sc.center_radius * math.sqrt(rng.uniform()), rng.uniform(0.0, 2.0 * math.pi)
    cx, cy = rho * math.cos(phi), rho * math.sin(phi)  # [mm] path centre in x-y
    size = float(rng.uniform(*sc.path_size))
    if kind == "circle":
        return PathConfig(kind="circle", start_xy=(cx - size, cy), radius=size)
    if kind == "ellipse":
        b = size * float(rng.uniform(*sc.ellipse_ratio))
        return PathConfig(kind="ellipse", start_xy=(cx - size, cy), semi_axes=(size, b))
    theta = rng.uniform(0.0, 2.0 * math.pi)
    if kind == "line":
        start = (cx - size * math.cos(theta), cy - size * math.sin(theta))
        return PathConfig(
            kind="line", start_xy=start, length=2.0 * size, direction_deg=math.degrees(theta)
        )
    n = int(rng.integers(sc.polyline_vertices[0], sc.polyline_vertices[1] + 1))
    ang = theta + np.sort(rng.uniform(0.0, 2.0 * math.pi, n))  # (n,) around the centre
    rad = size * rng.uniform(0.5, 1.0, n)  # (n,) [mm]
    xs, ys = cx + rad * np.cos(ang), cy + rad * np.sin(ang)
    px = tuple(
        (camera.fx * float(x) / depth + camera.cx, camera.fy * float(y) / depth + camera.cy)
        for x, y in zip(xs, ys, strict=True)
    )
    return PathConfig(kind="polyline", polyline_px=px)


def draw_scene(
    sc: ScenarioConfig, camera: CameraConfig, rng: np.random.Generator
) -> tuple[SurfaceConfig, PathConfig]:
    """One random scene (not yet checked for feasibility)."""
    surface = draw_surface(sc, rng)
    return surface, draw_path(sc, camera, surface.point[2], rng)


def scene_info(surface: SurfaceConfig, path: PathConfig) -> dict[str, Any]:
    """JSON-able description of a scene (for ``info["scene"]``)."""
    return {"surface": dataclasses.asdict(surface), "path": dataclasses.asdict(path)}


def first_feasible(
    sc: ScenarioConfig,
    camera: CameraConfig,
    rng: np.random.Generator,
    build: Callable[[SurfaceConfig, PathConfig], T],
) -> tuple[T, SurfaceConfig, PathConfig, int, list[str]]:
    """Draw scenes until ``build`` accepts one (it raises :class:`UnreachableError` otherwise;
    a draw that fails the scene configs' own checks counts as rejected too): the built object,
    the scene, the number of draws and the rejection reasons."""
    reasons: list[str] = []
    for draw in range(1, sc.max_draws + 1):
        try:  # ConfigError: a draw the scene configs reject (e.g. a polyline vertex off the image)
            surface, path = draw_scene(sc, camera, rng)
            return build(surface, path), surface, path, draw, reasons
        except ConfigError as e:  # UnreachableError included: the sweep rejects the scene
            reasons.append(str(e))
    raise UnreachableError(
        f"no feasible scene in {sc.max_draws} draws; last rejection: {reasons[-1]}"
    )
