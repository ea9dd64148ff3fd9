"""Tissue surfaces in F_c0: signed distance (positive on the camera side), normal, ray casting."""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import Protocol

import numpy as np

from octscan_env.config import SurfaceConfig


class Surface(Protocol):
    """What a tissue surface offers the simulator, the sensors and the perception (F_c0, mm)."""

    kind: str

    def signed_distance(self, p: np.ndarray) -> float:
        """Distance of point ``p`` (3,) to the surface, positive on the camera side."""
        ...

    def normal_at(self, p: np.ndarray) -> np.ndarray:
        """Unit normal (3,) toward the camera at the surface point nearest ``p``."""
        ...

    def intersect_rays(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """Distance along each unit ray (N, 3) to the surface; inf where it is never hit."""
        ...


class Plane:
    """Plane through ``point`` with unit ``normal`` pointing out of the tissue (toward the camera)."""

    kind = "plane"

    def __init__(self, point: np.ndarray, normal: np.ndarray) -> None:
        self.point = np.asarray(point, dtype=float)  # (3,) [mm]
        n = np.asarray(normal, dtype=float)
        self.normal = n / np.linalg.norm(n)  # (3,)
        self.offset = float(self.normal @ self.point)
        self.normal_xyz = tuple(float(c) for c in self.normal)  # scalar math beats (3,) arrays

    def signed_distance(self, p: np.ndarray) -> float:
        m = self.normal_xyz
        return m[0] * p[0] + m[1] * p[1] + m[2] * p[2] - self.offset

    def signed_distances(self, pts: np.ndarray) -> np.ndarray:
        """Signed distances (N,) of points (N, 3), vectorised."""
        return pts @ self.normal - self.offset

    def normal_at(self, p: np.ndarray) -> np.ndarray:
        return self.normal

    def shape_at(self, p: np.ndarray) -> np.ndarray:
        """Shape operator (3, 3): zero (see :func:`shape_operator`)."""
        return np.zeros((3, 3))

    def intersect_rays(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """Distance along each unit ray (N, 3) to the surface; inf where it is never hit."""
        origins = np.atleast_2d(origins)
        dirs = np.atleast_2d(dirs)
        sd = origins @ self.normal - self.offset  # (N,)
        dn = dirs @ self.normal  # (N,)
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = -sd / dn
        lam = np.where((dn < -1e-12) & (sd >= 0), lam, np.inf)
        return np.where(sd < 0, 0.0, lam)


class Cylinder:
    """Cylinder tangent to the plane (point, normal) at ``point``.

    ``convex=True``: the tissue fills the cylinder and bulges toward the camera (a fold).
    ``convex=False``: the camera side is inside the cylinder (a lumen wall, concave).
    """

    kind = "cylinder"

    def __init__(
        self, point: np.ndarray, normal: np.ndarray, axis: np.ndarray, radius: float, convex: bool
    ) -> None:
        m = np.asarray(normal, dtype=float)
        m = m / np.linalg.norm(m)
        a = np.asarray(axis, dtype=float)
        a = a - (a @ m) * m  # orthogonalise to the normal at the tangent point
        self.axis = a / np.linalg.norm(a)  # (3,)
        self.radius = float(radius)
        self.convex = bool(convex)
        self.sign = 1.0 if convex else -1.0
        self.center = (
            np.asarray(point, dtype=float) - self.sign * self.radius * m
        )  # (3,) a point on the axis
        # scalar copies: per-point math on 3 floats beats (3,) arrays (NumPy call overhead)
        self.axis_xyz = tuple(float(c) for c in self.axis)
        self.center_xyz = tuple(float(c) for c in self.center)

    def perp_xyz(self, p: Sequence[float] | np.ndarray) -> tuple[float, float, float]:
        """:meth:`perp` of one point (3,) in scalar math."""
        x, y, z = p if type(p) is tuple else np.asarray(p, dtype=float).reshape(3).tolist()
        c0, c1, c2 = self.center_xyz
        a0, a1, a2 = self.axis_xyz
        w0, w1, w2 = x - c0, y - c1, z - c2
        t = w0 * a0 + w1 * a1 + w2 * a2
        return w0 - t * a0, w1 - t * a1, w2 - t * a2

    def perp(self, p: np.ndarray) -> np.ndarray:
        w = np.asarray(p, dtype=float) - self.center
        return (
            w - np.multiply.outer(w @ self.axis, self.axis)
            if w.ndim > 1
            else w - (w @ self.axis) * self.axis
        )

    def signed_distance(self, p: np.ndarray) -> float:
        w0, w1, w2 = self.perp_xyz(p)
        return self.sign * (math.sqrt(w0 * w0 + w1 * w1 + w2 * w2) - self.radius)

    def signed_distances(self, pts: np.ndarray) -> np.ndarray:
        """Signed distances (N,) of points (N, 3), vectorised."""
        return self.sign * (np.linalg.norm(self.perp(pts), axis=1) - self.radius)

    def normal_at(self, p: np.ndarray) -> np.ndarray:
        w0, w1, w2 = self.perp_xyz(p)
        nrm = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        if nrm < 1e-12:
            return np.array([0.0, 0.0, -1.0])
        sg = self.sign
        return np.array([sg * w0 / nrm, sg * w1 / nrm, sg * w2 / nrm])

    def shape_at(self, p: np.ndarray) -> np.ndarray:
        """Shape operator (3, 3) at the surface point nearest ``p`` (:func:`shape_operator`):
        ``-sign e e' / R`` with ``e`` the circumferential direction (the wall rises toward the
        camera away from the tangent point of a concave cylinder, falls for a convex one)."""
        m = self.normal_at(p)
        e = cross3(self.axis, m)
        e /= np.linalg.norm(e)
        return (-self.sign / self.radius) * np.outer(e, e)

    def intersect_rays(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        origins = np.atleast_2d(np.asarray(origins, dtype=float))
        dirs = np.atleast_2d(np.asarray(dirs, dtype=float))
        if len(origins) == len(dirs) and (origins.strides[0] == 0 or len(origins) == 1):
            return self.intersect_from(origins[0], dirs)  # one origin (a broadcast row)
        w = origins - self.center
        w = w - np.outer(w @ self.axis, self.axis)  # (N, 3)
        u = dirs - np.outer(dirs @ self.axis, self.axis)  # (N, 3)
        A = np.einsum("ij,ij->i", u, u)
        B = 2.0 * np.einsum("ij,ij->i", w, u)
        C = np.einsum("ij,ij->i", w, w) - self.radius**2
        disc = B * B - 4.0 * A * C
        sq = np.sqrt(np.maximum(disc, 0.0))
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.convex:  # origin outside the cylinder: first entry
                lam = (-B - sq) / (2.0 * A)
                ok = (disc >= 0) & (A > 1e-15) & (lam >= 0)
                inside = C < 0
            else:  # origin inside the cylinder: exit through the wall
                lam = (-B + sq) / (2.0 * A)
                ok = (A > 1e-15) & (lam >= 0)
                inside = C > 0
        lam = np.where(ok, lam, np.inf)
        return np.where(inside, 0.0, lam)

    def intersect_from(self, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """:meth:`intersect_rays` of unit rays (N, 3) that all start at ``origin`` (3,)."""
        a = self.axis
        return self._hits_from(origin, dirs - np.multiply.outer(dirs @ a, a))

    def intersect_fan(
        self,
        origin: Sequence[float] | np.ndarray,
        e1: Sequence[float],
        e2: Sequence[float],
        cos_sin: np.ndarray,
    ) -> np.ndarray:
        """:meth:`intersect_from` of the rays ``cos e1 + sin e2`` (rows of ``cos_sin`` (N, 2)) for
        orthonormal e1, e2 (3,): the A-lines around a probe."""
        a0, a1, a2 = self.axis_xyz
        t1 = e1[0] * a0 + e1[1] * a1 + e1[2] * a2
        t2 = e2[0] * a0 + e2[1] * a1 + e2[2] * a2
        f = np.array(
            [
                [e1[0] - t1 * a0, e1[1] - t1 * a1, e1[2] - t1 * a2],
                [e2[0] - t2 * a0, e2[1] - t2 * a1, e2[2] - t2 * a2],
            ]
        )  # (2, 3) e1, e2 without their components along the axis: perp is linear
        return self._hits_from(origin, cos_sin @ f)

    def _hits_from(self, origin: Sequence[float] | np.ndarray, u: np.ndarray) -> np.ndarray:
        """Ray distances (N,) from ``origin`` (3,) for rays whose components perpendicular to
        the axis are ``u`` (N, 3): the quadratic of :meth:`intersect_rays` halved (B = 2 hb, the
        same roots), the origin terms as scalars."""
        w0, w1, w2 = self.perp_xyz(origin)
        C = w0 * w0 + w1 * w1 + w2 * w2 - self.radius**2
        if (C < 0) if self.convex else (C > 0):  # the origin in the tissue: 0 for every ray
            return np.zeros(len(u))
        A = np.einsum("ij,ij->i", u, u)  # (N,)
        hb = u @ np.array((w0, w1, w2))  # (N,) B / 2
        disc = hb * hb - A * C  # (N,) discriminant / 4
        ok = A > 1e-15
        if self.convex:  # origin outside the cylinder: first entry
            ok &= disc >= 0
            num = -hb - np.sqrt(np.maximum(disc, 0.0))
        else:  # origin inside (C <= 0, so disc >= 0 exactly): exit through the wall
            num = np.sqrt(disc) - hb
        lam = np.full(len(u), np.inf)
        np.divide(num, A, out=lam, where=ok)  # no division where A ~ 0 (parallel to the axis)
        lam[lam < 0] = np.inf
        return lam


def signed_distances(surface: Surface, pts: np.ndarray) -> np.ndarray:
    """Signed distances (N,) of points (N, 3): the surface's vectorised method when it has one."""
    fn = getattr(surface, "signed_distances", None)
    if fn is not None:
        return np.asarray(fn(pts), dtype=float)
    return np.array([surface.signed_distance(p) for p in pts])


def shape_operator(surface: Surface, p: np.ndarray) -> np.ndarray:
    """Second fundamental form (3, 3) of the surface at its point nearest ``p``, in F_c0: a
    tangent offset ``u`` from that point meets the surface ``u' S u / 2`` above the tangent plane
    (along the normal, toward the camera; a concave wall > 0). Zero for a surface without
    ``shape_at`` (treated as locally planar)."""
    fn = getattr(surface, "shape_at", None)
    return np.zeros((3, 3)) if fn is None else np.asarray(fn(p), dtype=float)


def make_surface(cfg: SurfaceConfig) -> Surface:
    if cfg.kind == "plane":
        return Plane(np.asarray(cfg.point), np.asarray(cfg.normal))
    return Cylinder(
        np.asarray(cfg.point), np.asarray(cfg.normal), np.asarray(cfg.axis), cfg.radius, cfg.convex
    )


def project_along_optical_axis(surface: Surface, xy: np.ndarray) -> np.ndarray:
    """Points (N, 3) on the surface with the given x-y (N, 2), found along +z from z = 0."""
    xy = np.atleast_2d(np.asarray(xy, dtype=float))
    origins = np.column_stack([xy, np.zeros(len(xy))])
    dirs = np.tile([0.0, 0.0, 1.0], (len(xy), 1))
    lam = surface.intersect_rays(origins, dirs)
    with np.errstate(invalid="ignore"):  # a miss (inf) times a zero component: NaN, no warning
        return origins + lam[:, None] * dirs


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross`` of two 3-vectors (the same products and differences, without its ~20 us of
    argument handling)."""
    a0, a1, a2 = (float(v) for v in a)
    b0, b1, b2 = (float(v) for v in b)
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def orthonormal_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane orthogonal to unit ``n`` (the OCT imaging plane)."""
    n = np.asarray(n, dtype=float)
    helper = (1.0, 0.0, 0.0) if abs(n[0]) < 0.9 else (0.0, 1.0, 0.0)
    e1 = cross3(n, helper)
    e1 /= np.linalg.norm(e1)
    e2 = cross3(n, e1)
    return e1, e2


def aline_basis(
    n: Sequence[float] | np.ndarray,
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """:func:`orthonormal_basis` of one unit ``n`` (3,) in scalar math (the same helper vector and
    formulas, to rounding): NumPy call overhead dominates at 3 floats. The scene draws keep
    ``orthonormal_basis`` itself."""
    n0, n1, n2 = n if type(n) is tuple else np.asarray(n, dtype=float).reshape(3).tolist()
    if abs(n0) < 0.9:  # helper (1, 0, 0)
        a0, a1, a2 = 0.0, n2, -n1
    else:  # helper (0, 1, 0)
        a0, a1, a2 = -n2, 0.0, n0
    na = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    e1 = (a0 / na, a1 / na, a2 / na)
    e2 = (n1 * e1[2] - n2 * e1[1], n2 * e1[0] - n0 * e1[2], n0 * e1[1] - n1 * e1[0])
    return e1, e2


def aline_directions(n: np.ndarray, n_alines: int) -> tuple[np.ndarray, np.ndarray]:
    """Angles (n_alines,) and unit A-line directions (n_alines, 3) around the probe axis ``n``."""
    e1, e2 = aline_basis(n)
    theta = aline_angles(n_alines)[0]
    return theta, aline_cos_sin(n_alines) @ np.array((e1, e2))


def aline_hits(surface: Surface, tip: np.ndarray, n: np.ndarray, n_alines: int) -> np.ndarray:
    """Distance (n_alines,) [mm] from the probe axis point ``tip`` (3,) to the tissue along each
    A-line around ``n`` (inf: none). On a cylinder the fan is cast from its one origin with the
    scalar basis (:meth:`Cylinder.intersect_fan`: NumPy overhead rules at ~100 rays)."""
    if type(surface) is Cylinder:
        e1, e2 = aline_basis(n)
        return surface.intersect_fan(tip, e1, e2, aline_cos_sin(n_alines))
    dirs = aline_directions(n, n_alines)[1]  # (n_alines, 3)
    origins = np.broadcast_to(np.asarray(tip, dtype=float), dirs.shape)
    return surface.intersect_rays(origins, dirs)


@functools.lru_cache(maxsize=8)
def aline_cos_sin(n_alines: int) -> np.ndarray:
    """Cosines and sines (n_alines, 2) of the A-line angles (read-only)."""
    _, cos, sin = aline_angles(n_alines)
    out = np.column_stack([cos, sin])
    out.setflags(write=False)
    return out


@functools.lru_cache(maxsize=8)
def aline_angles(n_alines: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A-line angles (n_alines,) [rad] over 360 deg, their cosines and sines (read-only)."""
    theta = np.linspace(0.0, 2.0 * math.pi, n_alines, endpoint=False)
    out = (theta, np.cos(theta), np.sin(theta))
    for a in out:
        a.setflags(write=False)
    return out
