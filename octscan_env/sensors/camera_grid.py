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

    def __call__(self, camera_t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Light (G,) in [0, 1] and texture pixel coordinates x, y (gh, gw) float32."""
        r, s = self.r, self.r.surface
        assert isinstance(s, Cylinder)
        c = r.cfg
        w_full = np.asarray(camera_t, dtype=float) - s.center
        w0a = float(w_full @ self.a)
        w0 = w_full - w0a * self.a  # (3,) camera offset perpendicular to the axis
        half_B = self.D @ w0  # (G,) B / 2
        C = float(w0 @ w0) - s.radius**2
        A = self.A
        disc = half_B * half_B - A * C  # (G,) discriminant / 4
        sq = np.sqrt(np.maximum(disc, 0.0))
        inside = C < 0 if s.convex else C > 0
        if inside:  # the camera in the tissue: nothing lit
            hit = np.zeros(A.shape, dtype=bool)
            lam_s = np.ones_like(A)
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                # convex: camera outside the cylinder, first entry; else (lumen) the exit
                lam = (-half_B - sq) / A if s.convex else (-half_B + sq) / A
            hit = self.A_ok & (lam > 0)  # a finite lam > 0 (A > 0 keeps it finite)
            if s.convex:
                hit &= disc >= 0
            lam_s = np.where(hit, lam, 1.0)  # [mm]
        # incidence: |n . d| with n = +-perp(X - centre) / R and perp(X - c) . d = B/2 + lam A
        cos_inc = np.abs(half_B + lam_s * A) * (1.0 / s.radius)
        light = r.vignette * cos_inc * (c.light_ref_mm / lam_s) ** 2
        light = np.where(hit, c.ambient + (1 - c.ambient) * np.minimum(light, 1.0), 0.0)
        # board coordinates: along the axis (sa) and around it (sb, arc length)
        sa = w0a + lam_s * self.da
        sb = s.radius * np.arctan2(
            w0 @ self.b + lam_s * self.db, s.sign * (w0 @ self.m + lam_s * self.dm)
        )
        gw, gh = c.grid
        (a0, a1, a2), (b0, b1, b2) = self._kx, self._ky
        tx = (sa * a0 + sb * a1 + a2).astype(np.float32).reshape(gh, gw)
        ty = (sa * b0 + sb * b1 + b2).astype(np.float32).reshape(gh, gw)
        return light, tx, ty
