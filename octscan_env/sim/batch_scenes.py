"""Per-env tissue surfaces for batches of random scenes: planes and cylinders row by row.

:class:`SceneSurfaces` keeps the parameters of every env's :class:`Plane` or :class:`Cylinder`
in (N, .) arrays; :class:`RowSurfaces` (its rows ``idx``) offers what
:func:`~octscan_env.sim.batch_sim.instrument_contact` and the env's OCT gap read from a
:class:`~octscan_env.sim.batch_sim.BatchSurface`, with each row's own surface. The operations
follow the scalar code (:mod:`octscan_env.sim.tissue`, :func:`octscan_env.sim.oct.oct_gap`) one
for one, so the results agree to rounding.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from octscan_env.sim.batch_sim import orthonormal_basis
from octscan_env.sim.tissue import Cylinder, Plane, Surface


class RowSurfaces:
    """Surfaces of n rows: a plane (``plane`` True) or a cylinder each; parameters (n,) / (n, 3)."""

    is_plane = False  # (the contact takes the general, centre-line path)

    def __init__(self, p: dict[str, np.ndarray]) -> None:
        self.p = p
        self.plane = p["plane"]  # (n,) bool
        self.any_cylinder = not bool(self.plane.all())

    def rows(self, k: Any) -> RowSurfaces:
        """The surfaces of rows ``k`` of these."""
        return RowSurfaces({name: v[k] for name, v in self.p.items()})

    def _sd(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Signed distances of points given by coordinates (..., n), the env on the last axis."""
        p = self.p
        m = p["normal"]
        flat = m[:, 0] * x + m[:, 1] * y + m[:, 2] * z - p["offset"]  # as Plane.signed_distance
        if not self.any_cylinder:
            return flat
        wx, wy, wz = self._perp(x, y, z)
        nrm = np.sqrt(wx * wx + wy * wy + wz * wz)
        return np.where(self.plane, flat, p["sign"] * (nrm - p["radius"]))

    def _perp(
        self, x: np.ndarray, y: np.ndarray, z: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Components of p - centre orthogonal to the cylinder axes (Cylinder.perp)."""
        c, a = self.p["center"], self.p["axis"]
        wx, wy, wz = x - c[:, 0], y - c[:, 1], z - c[:, 2]
        t = wx * a[:, 0] + wy * a[:, 1] + wz * a[:, 2]
        return wx - t * a[:, 0], wy - t * a[:, 1], wz - t * a[:, 2]

    def signed_distance(self, p: np.ndarray) -> np.ndarray:
        """Signed distances (n,) of points p (n, 3), one per row."""
        return self._sd(p[:, 0], p[:, 1], p[:, 2])

    def signed_distance_cols(self, p: np.ndarray) -> np.ndarray:
        """Signed distances (..., n) of points stored coordinate-first, p (3, ..., n)."""
        return self._sd(p[0], p[1], p[2])

    def normal_at(self, p: np.ndarray) -> np.ndarray:
        """Unit normals (n, 3) toward the camera at the points p (n, 3)."""
        m = self.p["normal"]
        if not self.any_cylinder:
            return m
        w = np.stack(self._perp(p[:, 0], p[:, 1], p[:, 2]), axis=1)  # (n, 3)
        nrm = np.linalg.norm(w, axis=1, keepdims=True)
        out = self.p["sign"][:, None] * w / np.where(nrm < 1e-12, 1.0, nrm)
        out = np.where(nrm < 1e-12, np.array([0.0, 0.0, -1.0]), out)
        return np.where(self.plane[:, None], m, out)

    def oct_gap(self, tip: np.ndarray, n: np.ndarray, r: float, n_alines: int) -> np.ndarray:
        """d_OCT (n,) [mm] as :func:`octscan_env.sim.oct.oct_gap` with each row's surface."""
        sd = self.signed_distance(tip)
        m = self.p["normal"]
        nm = n[:, 0] * m[:, 0] + n[:, 1] * m[:, 1] + n[:, 2] * m[:, 2]
        sin2 = 1.0 - nm * nm
        with np.errstate(divide="ignore", invalid="ignore"):
            gap = sd / np.sqrt(np.maximum(sin2, 1e-12)) - r
        gap = np.where(sin2 < 1e-12, np.where(sd > 0, np.inf, sd - r), gap)
        if not self.any_cylinder:
            return gap
        gap = np.where(self.plane, gap, sd - r)  # cylinder rows inside the tissue
        rays = np.flatnonzero(~self.plane & (sd > 0))  # (k,) cylinder rows cast A-lines
        if len(rays):
            gap[rays] = self.rows(rays)._aline_min(tip[rays], n[rays], n_alines) - r
        return gap

    def _aline_min(self, tip: np.ndarray, n: np.ndarray, n_alines: int) -> np.ndarray:
        """Shortest A-line distance (n,) from the probe axes to the cylinders (inf: none), as
        :meth:`Cylinder.intersect_rays` on :func:`~octscan_env.sim.tissue.aline_directions`."""
        p = self.p
        e1, e2 = orthonormal_basis(n)
        theta = np.linspace(0.0, 2.0 * math.pi, n_alines, endpoint=False)
        c, si = np.cos(theta)[None, :, None], np.sin(theta)[None, :, None]
        dirs = c * e1[:, None, :] + si * e2[:, None, :]  # (n, A, 3)
        w = np.stack(self._perp(tip[:, 0], tip[:, 1], tip[:, 2]), axis=1)  # (n, 3)
        axis = p["axis"][:, None, :]  # (n, 1, 3)
        u = dirs - np.einsum("naj,nbj->na", dirs, axis)[..., None] * axis  # (n, A, 3)
        A = np.einsum("naj,naj->na", u, u)
        B = 2.0 * np.einsum("nj,naj->na", w, u)
        C = np.einsum("nj,nj->n", w, w)[:, None] - (p["radius"] ** 2)[:, None]  # (n, 1)
        disc = B * B - 4.0 * A * C
        sq = np.sqrt(np.maximum(disc, 0.0))
        convex = p["convex"][:, None]  # (n, 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = np.where(convex, -B - sq, -B + sq) / (2.0 * A)
            ok = (A > 1e-15) & (lam >= 0) & ((disc >= 0) | ~convex)
        inside = np.where(convex, C < 0, C > 0)
        lam = np.where(ok, lam, np.inf)
        return np.where(inside, 0.0, lam).min(axis=1)


class SceneSurfaces:
    """The surfaces of N envs, one row each (set per env at its scene draw)."""

    def __init__(self, num_envs: int, surface: Surface) -> None:
        N = num_envs
        self.p: dict[str, np.ndarray] = {
            "plane": np.ones(N, dtype=bool),
            "normal": np.tile([0.0, 0.0, -1.0], (N, 1)),  # (N, 3) plane (or tangent) normal
            "offset": np.zeros(N),  # (N,) [mm] plane offset m . point
            "center": np.zeros((N, 3)),  # (N, 3) [mm] a point on the cylinder axis
            "axis": np.tile([1.0, 0.0, 0.0], (N, 1)),  # (N, 3) unit cylinder axis
            "radius": np.ones(N),  # (N,) [mm]
            "sign": np.ones(N),  # (N,) +1 convex, -1 concave
            "convex": np.ones(N, dtype=bool),
        }
        for k in range(N):
            self.set(k, surface)

    def set(self, k: int, surface: Surface) -> None:
        """Env ``k``'s surface (a :class:`Plane` or a :class:`Cylinder`)."""
        p = self.p
        if isinstance(surface, Plane):
            p["plane"][k] = True
            p["normal"][k], p["offset"][k] = surface.normal, surface.offset
            return
        if not isinstance(surface, Cylinder):
            raise TypeError(f"batched scenes are planes or cylinders, got {type(surface)}")
        p["plane"][k] = False
        p["center"][k], p["axis"][k] = surface.center, surface.axis
        p["radius"][k], p["sign"][k], p["convex"][k] = surface.radius, surface.sign, surface.convex

    def rows(self, idx: Any) -> RowSurfaces:
        """The surfaces of the envs ``idx`` (indices or a slice)."""
        return RowSurfaces({name: v[idx] for name, v in self.p.items()})


__all__ = ["RowSurfaces", "SceneSurfaces"]
