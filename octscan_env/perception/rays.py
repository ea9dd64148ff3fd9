"""One camera ray against the estimated surface, in scalar math for the builtin surfaces.

The vision pipeline casts one ray per frame (the tip marker's pixel onto the axis surface):
``Surface.intersect_rays`` and ``normal_at`` on (1, 3) arrays cost several times the arithmetic
in NumPy call overhead, so a plane and a cylinder are written out here (the same formulas as
:mod:`octscan_env.sim.tissue`, to rounding); other surfaces take the generic methods.
"""

from __future__ import annotations

import math

import numpy as np

from octscan_env.sim.tissue import Cylinder, Plane, Surface

GRAZING_COS = -0.2  # a ray meeting the surface at |cos| below this gives no gap depth


def ray_depth(surface: Surface, ray: np.ndarray, cam: np.ndarray, gap: float) -> float:
    """Length along the unit ray (3,) from the camera at ``cam`` (2,) [mm] (z = 0 in F_c0) to
    the surface ``gap`` [mm] outside ``surface`` (first order in the gap: the local normal), nan
    when it misses or grazes."""
    o = (float(cam[0]), float(cam[1]), 0.0)
    d = (float(ray[0]), float(ray[1]), float(ray[2]))
    if type(surface) is Plane:
        m = surface.normal_xyz
        sd = m[0] * o[0] + m[1] * o[1] - surface.offset
        cos = m[0] * d[0] + m[1] * d[1] + m[2] * d[2]
        lam = 0.0 if sd < 0 else (-sd / cos if cos < -1e-12 else math.nan)
    elif type(surface) is Cylinder:
        lam = _cylinder_hit(surface, o, d)
        if gap == 0.0 or math.isnan(lam):
            return lam
        cos = _dot(_cylinder_normal(surface, [o[k] + lam * d[k] for k in range(3)]), d)
    else:
        cam3 = np.array(o)
        lam = float(surface.intersect_rays(cam3[None], ray[None])[0])
        if not np.isfinite(lam):  # a miss (intersect_rays gives inf)
            return math.nan
        if gap == 0.0:
            return lam
        cos = float(np.asarray(surface.normal_at(cam3 + lam * ray), dtype=float) @ ray)
    if gap == 0.0 or math.isnan(lam):
        return lam
    return lam + gap / cos if cos < GRAZING_COS else math.nan  # cos < 0: the normal faces us


def _dot(a: tuple[float, ...] | list[float], b: tuple[float, ...] | list[float]) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _perp(s: Cylinder, p: tuple[float, ...] | list[float]) -> list[float]:
    """``p`` (3,) minus the cylinder centre, without its component along the axis."""
    a = s.axis
    w = [p[0] - float(s.center[0]), p[1] - float(s.center[1]), p[2] - float(s.center[2])]
    t = w[0] * float(a[0]) + w[1] * float(a[1]) + w[2] * float(a[2])
    return [w[0] - t * float(a[0]), w[1] - t * float(a[1]), w[2] - t * float(a[2])]


def _cylinder_hit(s: Cylinder, o: tuple[float, ...], d: tuple[float, ...]) -> float:
    """``Cylinder.intersect_rays`` of one ray: 0 from inside the tissue, nan for a miss."""
    w = _perp(s, o)
    a = s.axis
    t = d[0] * float(a[0]) + d[1] * float(a[1]) + d[2] * float(a[2])
    u = [d[0] - t * float(a[0]), d[1] - t * float(a[1]), d[2] - t * float(a[2])]
    A, B, C = _dot(u, u), 2.0 * _dot(w, u), _dot(w, w) - s.radius**2
    if (C < 0) if s.convex else (C > 0):
        return 0.0
    disc = B * B - 4.0 * A * C
    if A <= 1e-15 or (s.convex and disc < 0):
        return math.nan
    sq = math.sqrt(max(disc, 0.0))
    lam = (-B - sq) / (2.0 * A) if s.convex else (-B + sq) / (2.0 * A)
    return lam if lam >= 0 else math.nan


def _cylinder_normal(s: Cylinder, p: list[float]) -> list[float]:
    """``Cylinder.normal_at`` of one point."""
    w = _perp(s, p)
    n = math.sqrt(_dot(w, w))
    if n < 1e-12:
        return [0.0, 0.0, -1.0]
    k = s.sign / n
    return [k * w[0], k * w[1], k * w[2]]
