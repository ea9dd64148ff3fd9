"""Coarse-grid ray casting of a cylinder for a camera that only translates.

The grid rays have fixed directions, so every quantity of the ray-cylinder intersection that
depends on the direction alone (projections on the axis and on the tangent-plane basis, the
quadratic's leading coefficient) is computed once; per frame only the camera translation enters,
through a few dot products. Same results as ``Cylinder.intersect_rays`` + the board unwrapping of
``BoardModel.cylinder_board_xy`` (to rounding), at a fraction of the cost.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from octscan_env.sim.tissue import Cylinder

if TYPE_CHECKING:
    from octscan_env.sensors.camera import CameraRenderer


class CylinderRayGrid:
    """Light factor and texture coordinates of the renderer's coarse grid on its cylinder."""

    def __init__(self, renderer: CameraRenderer) -> None:
        s = renderer.surface
        if not isinstance(s, Cylinder):
            raise TypeError("CylinderRayGrid needs a cylinder surface")
        self.r = renderer
        a, m = s.axis, renderer.geometry.m
        b = np.cross(m, a)
        if b @ renderer.e1 < 0 and abs(b @ renderer.e1) > abs(b @ renderer.e2):
            b = -b
        self.a, self.b, self.m = a, b, m  # (3,) axis, around-axis and normal directions
        D = renderer.grid_dirs  # (G, 3) unit rays
        self.D = D
        self.da, self.db, self.dm = D @ a, D @ b, D @ m  # (G,) projections
        self.A = 1.0 - self.da**2  # (G,) |perp(d)|^2
        self.A_ok = self.A > 1e-15  # (G,) rays not parallel to the axis
        e1, e2 = renderer.e1, renderer.e2
        self.tangent = np.array([[a @ e1, b @ e1], [a @ e2, b @ e2]])  # (2, 2) (sa, sb) -> (tx, ty)
        c, g = renderer.cfg, renderer.geometry
        ppm, pad = c.texture_px_per_mm, c.margin_mm * c.texture_px_per_mm
        # (sa, sb) [mm] -> texture pixels: tx = sa kx0 + sb kx1 + kx2 (and ty), constants folded
        T = self.tangent
        self._kx = (T[0, 0] * ppm, T[0, 1] * ppm, pad - g.origin_xy[0] * ppm)
        self._ky = (T[1, 0] * ppm, T[1, 1] * ppm, pad - g.origin_xy[1] * ppm)
        # per-frame work on the grid, folded into direction-only arrays:
        # lam = (B/2 + sq) (-1/A) (convex) or (sq - B/2) (1/A) (lumen); 1/A is 0 where A ~ 0
        # (parallel to the axis), so that lam > 0 fails there without a masked division
        self._inv_A = np.where(self.A_ok, 1.0 / np.where(self.A_ok, self.A, 1.0), 0.0)  # (G,)
        self._neg_inv_A = -self._inv_A  # (G,)
        self._b_xyz = tuple(float(v) for v in b)  # scalar dot products with the camera offset
        self._m_xyz = tuple(float(v) for v in m)
        self._vig = renderer.vignette * c.light_ref_mm**2  # (G,) light = vig |n . d| / lam^2
        self._da_kx = self.da * self._kx[0]  # (G,) lam -> tx
        self._da_ky = self.da * self._ky[0]  # (G,) lam -> ty
        G = len(D)
        self._t = np.empty(G)  # (G,) scratch buffers, reused every frame
        self._u = np.empty(G)
        self._v = np.empty(G)

    def __call__(self, camera_t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Light (G,) in [0, 1] and texture pixel coordinates x, y (gh, gw) float32."""
        r, s = self.r, self.r.surface
        assert isinstance(s, Cylinder)
        c = r.cfg
        R, sign = s.radius, s.sign
        t, u, v = self._t, self._u, self._v
        # camera offset from the axis point, its axial part w0a and the perpendicular rest w0 (3,)
        x, y, z = np.asarray(camera_t, dtype=float).reshape(3).tolist()
        c0, c1, c2 = s.center_xyz
        w = (x - c0, y - c1, z - c2)
        a0, a1, a2 = s.axis_xyz
        w0a = w[0] * a0 + w[1] * a1 + w[2] * a2
        w0 = (w[0] - w0a * a0, w[1] - w0a * a1, w[2] - w0a * a2)
        half_B = self.D @ np.array(w0)  # (G,) B / 2
        C = w0[0] * w0[0] + w0[1] * w0[1] + w0[2] * w0[2] - R * R
        A = self.A
        if (C < 0) if s.convex else (C > 0):  # the camera in the tissue: nothing lit
            hit = np.zeros(A.shape, dtype=bool)
            lam_s = np.ones_like(A)
        else:
            np.multiply(half_B, half_B, out=t)
            t -= A * C  # (G,) discriminant / 4
            if s.convex:  # camera outside the cylinder, first entry (nan where it misses)
                with np.errstate(invalid="ignore"):
                    np.sqrt(t, out=t)
                t += half_B
                t *= self._neg_inv_A
            else:  # lumen (C <= 0: disc >= 0 exactly), the exit
                np.sqrt(t, out=t)
                t -= half_B
                t *= self._inv_A
            hit = t > 0  # a finite lam > 0 (nan: a miss; 0: parallel to the axis)
            lam_s = np.where(hit, t, 1.0)  # [mm]
        # incidence: |n . d| with n = +-perp(X - centre) / R and perp(X - c) . d = B/2 + lam A;
        # light = ambient + (1 - ambient) min(vignette |n . d| (ref / lam)^2, 1), 0 off the tissue
        amb = c.ambient
        np.multiply(lam_s, A, out=t)
        t += half_B
        np.abs(t, out=t)
        t *= self._vig
        np.multiply(lam_s, lam_s, out=u)
        t /= u
        t *= (1 - amb) / R
        np.minimum(t, 1 - amb, out=t)
        t += amb
        light = t * hit
        # board coordinates: along the axis (sa) and around it (sb = R angle, arc length); the
        # angle atan2(pb, pm) is asin(pb / |(pb, pm)|) when every pm > 0 (2x cheaper than atan2)
        (b0, b1, b2), (m0, m1, m2) = self._b_xyz, self._m_xyz
        np.multiply(lam_s, self.db, out=u)
        u += w0[0] * b0 + w0[1] * b1 + w0[2] * b2  # pb
        np.multiply(lam_s, self.dm, out=v)
        v += w0[0] * m0 + w0[1] * m1 + w0[2] * m2
        if sign < 0:
            np.negative(v, out=v)  # pm
        if v.min() > 0:
            np.multiply(v, v, out=v)
            np.multiply(u, u, out=t)
            v += t
            np.sqrt(v, out=v)
            u /= v
            ang = np.arcsin(u, out=u)
        else:
            ang = np.arctan2(u, v, out=u)
        # texture pixels: tx = sa kx0 + sb kx1 + kx2 = lam (da kx0) + angle (R kx1) + (w0a kx0 + kx2)
        # with sa = w0a + lam da, sb = R angle (and ty with ky)
        gw, gh = c.grid
        txy = np.empty((2, gh, gw), dtype=np.float32)  # new every frame: callers keep the maps
        for k, da_k, out in ((self._kx, self._da_kx, txy[0]), (self._ky, self._da_ky, txy[1])):
            np.multiply(lam_s, da_k, out=t)
            np.multiply(ang, R * k[1], out=v)
            t += v
            t += w0a * k[0] + k[2]
            out.reshape(-1)[:] = t  # float64 -> float32
        return light, txy[0], txy[1]
