"""Batched domain model for the vector env: tissue, OCT gap, contact, backlash, noise cones.

Array versions of :mod:`octscan_env.tissue`, :mod:`octscan_env.oct`,
:func:`octscan_env.backlash.play_operator` and :func:`octscan_env.perception.sample_cone`; the
operations follow the scalar code one for one so the results agree to rounding.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from octscan_env.sim.batch_kinematics import BatchKinematics, BatchPose
from octscan_env.sim.tissue import Cylinder, Plane

if TYPE_CHECKING:
    from octscan_env.sim.batch_scenes import RowSurfaces

_HELPER_X = np.array([1.0, 0.0, 0.0])
_HELPER_Y = np.array([0.0, 1.0, 0.0])


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (N, 3) arrays (explicit: np.cross is slow on small rows)."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=1)


def dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product (N,) of (N, 3) arrays, summed left to right like the scalar code."""
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def norm2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """sqrt(a^2 + b^2) (N,) of (N,) arrays: np.hypot's value to an ulp, ~3x faster."""
    t = a * a
    t += b * b
    return np.sqrt(t, out=t)


def orthonormal_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows of :func:`octscan_env.tissue.orthonormal_basis` for unit rows n (N, 3)."""
    helper = np.where((np.abs(n[:, 0]) < 0.9)[:, None], _HELPER_X, _HELPER_Y)  # (N, 3)
    e1 = cross(n, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, cross(n, e1)


class BatchSurface:
    """Signed distance, normals and OCT gaps of a :class:`Plane` or :class:`Cylinder` over rows."""

    def __init__(self, surface: Plane | Cylinder) -> None:
        self.surface = surface
        self.is_plane = isinstance(surface, Plane)

    def rows(self, k: Any) -> BatchSurface:
        """The surface of rows ``k`` (one surface for all rows: itself)."""
        return self

    def signed_distance(self, p: np.ndarray) -> np.ndarray:
        s = self.surface
        if isinstance(s, Plane):  # rows (..., 3)
            m = s.normal_xyz
            return m[0] * p[..., 0] + m[1] * p[..., 1] + m[2] * p[..., 2] - s.offset
        return s.sign * (np.linalg.norm(self._perp(p), axis=-1) - s.radius)

    def signed_distance_cols(self, p: np.ndarray) -> np.ndarray:
        """Signed distances (...) of points stored coordinate-first, p (3, ...)."""
        s = self.surface
        if isinstance(s, Plane):  # the same sums as signed_distance, on contiguous rows
            m = s.normal_xyz
            return m[0] * p[0] + m[1] * p[1] + m[2] * p[2] - s.offset
        return self.signed_distance(np.moveaxis(p, 0, -1))

    def _perp(self, p: np.ndarray) -> np.ndarray:
        s = self.surface
        assert isinstance(s, Cylinder)
        w = p - s.center
        return w - (w @ s.axis)[..., None] * s.axis

    def normal_at(self, p: np.ndarray) -> np.ndarray:
        s = self.surface
        if isinstance(s, Plane):
            return np.broadcast_to(s.normal, p.shape)
        w = self._perp(p)
        nrm = np.linalg.norm(w, axis=1, keepdims=True)
        out = s.sign * w / np.where(nrm < 1e-12, 1.0, nrm)
        return np.where(nrm < 1e-12, np.array([0.0, 0.0, -1.0]), out)

    def oct_gap(self, tip: np.ndarray, n: np.ndarray, r: float, n_alines: int) -> np.ndarray:
        """d_OCT (N,) [mm] as :func:`octscan_env.oct.oct_gap` (plane closed form, cylinder rays)."""
        sd = self.signed_distance(tip)
        s = self.surface
        if isinstance(s, Plane):
            m = s.normal_xyz
            nm = n[:, 0] * m[0] + n[:, 1] * m[1] + n[:, 2] * m[2]
            sin2 = 1.0 - nm * nm
            gap = sd / np.sqrt(np.maximum(sin2, 1e-12))
            gap -= r
            parallel = sin2 < 1e-12  # (N,) probe along the normal: no A-line meets the plane
            if not parallel.any():
                return gap
            return np.where(parallel, np.where(sd > 0, np.inf, sd - r), gap)
        return np.where(sd <= 0, sd - r, self._aline_min(tip, n, n_alines) - r)

    def _aline_min(self, tip: np.ndarray, n: np.ndarray, n_alines: int) -> np.ndarray:
        """Shortest A-line distance (N,) from the probe axis to the cylinder (inf: none)."""
        s = self.surface
        assert isinstance(s, Cylinder)
        e1, e2 = orthonormal_basis(n)
        theta = np.linspace(0.0, 2.0 * math.pi, n_alines, endpoint=False)
        c, si = np.cos(theta)[None, :, None], np.sin(theta)[None, :, None]
        dirs = c * e1[:, None, :] + si * e2[:, None, :]  # (N, A, 3)
        w = self._perp(tip)  # (N, 3)
        u = dirs - (dirs @ s.axis)[..., None] * s.axis  # (N, A, 3)
        A = np.einsum("naj,naj->na", u, u)
        B = 2.0 * np.einsum("nj,naj->na", w, u)
        C = np.einsum("nj,nj->n", w, w)[:, None] - s.radius**2  # (N, 1)
        disc = B * B - 4.0 * A * C
        sq = np.sqrt(np.maximum(disc, 0.0))
        with np.errstate(divide="ignore", invalid="ignore"):
            if s.convex:
                lam = (-B - sq) / (2.0 * A)
                ok = (disc >= 0) & (A > 1e-15) & (lam >= 0)
                inside = C < 0
            else:
                lam = (-B + sq) / (2.0 * A)
                ok = (A > 1e-15) & (lam >= 0)
                inside = C > 0
        lam = np.where(ok, lam, np.inf)
        return np.where(inside, 0.0, lam).min(axis=1)


def instrument_contact(
    surface: BatchSurface | RowSurfaces,
    xyz: np.ndarray,
    tip_kin: np.ndarray,
    r: float,
    kappa: float,
    whole_probe: bool,
) -> dict[str, np.ndarray]:
    """Springs-in-series contact of :meth:`octscan_env.sim.simulator.STRASSimulator._evaluate`.

    ``xyz`` (3, M, N) centre-line samples in F_c0 (coordinate, sample, env; tip last),
    ``tip_kin`` (N, 3) the kinematic tip. The deepest point of the whole instrument
    (``whole_probe``) or the tip meets the tissue; returns ``indentation`` (N,), ``shift`` (N, 3),
    ``shaft`` and ``commanded`` penetrations (N,).
    """
    N = len(tip_kin)
    pen = r - surface.signed_distance(tip_kin)  # (N,) tip
    body = r - surface.signed_distance_cols(xyz[:, :-1])  # (M - 1, N) bending section, probe
    bj = body.max(axis=0)  # (N,) the deepest sample's value (np.argmax picks the first of it)
    whole = bj > pen if whole_probe else np.zeros(N, dtype=bool)
    deep = np.where(whole, bj, pen)
    at = tip_kin  # (N, 3) where the normal is taken (a plane's is the same everywhere)
    if not surface.is_plane and whole.any():
        j = np.argmax(body, axis=0)  # (N,) first deepest sample, as np.argmax
        at = np.where(whole[:, None], xyz[:, j, np.arange(N)].T, tip_kin)
    commanded = np.maximum(np.maximum(0.0, pen), bj)
    touch = deep > 0.0
    delta = np.where(touch, kappa * deep, 0.0)
    shift = np.where(touch[:, None], (deep - delta)[:, None] * surface.normal_at(at), 0.0)
    shaft = np.maximum(0.0, bj)
    k = np.flatnonzero(touch)
    if len(k) == N:  # the deflected instrument's deepest point (all envs touch: no gathers)
        moved = xyz + shift.T[:, None, :]  # (3, M, N)
        deflected = (r - surface.signed_distance_cols(moved)).max(axis=0)
        shaft = np.maximum(0.0, deflected)
    elif len(k):
        moved = xyz[:, :, k] + shift[k].T[:, None, :]  # (3, M, n_touch)
        deflected = (r - surface.rows(k).signed_distance_cols(moved)).max(axis=0)
        shaft[k] = np.maximum(0.0, deflected)
    return {"indentation": delta, "shift": shift, "shaft": shaft, "commanded": commanded}


def plane_contact(
    surface: BatchSurface,
    bkin: BatchKinematics,
    q_ins: np.ndarray,
    pose: BatchPose,
    camera: np.ndarray,
    tip_kin: np.ndarray,
    bend_length: np.ndarray | None,
    r: float,
    kappa: float,
    whole_probe: bool,
) -> dict[str, np.ndarray]:
    """:func:`instrument_contact` on a plane without building the centre lines: a plane's
    distance is affine, so it is taken of the arc offsets (:meth:`BatchKinematics.arc_profile`),
    and a deflection adds ``m . shift`` to every sample (equal to :func:`instrument_contact` to
    rounding, ~1e-15 mm). The rigid probe's inner samples lie between the bending end's and
    the tip's distances, so they never decide a minimum here and are not formed."""
    s = surface.surface
    assert isinstance(s, Plane)
    m = s.normal  # (3,)
    mx, my, mz = s.normal_xyz
    mr = bkin.ch2cam_R.T @ m  # (3,) the normal in F_ch
    sd_tip = surface.signed_distance(tip_kin)  # (N,) tip
    m_cam = mx * camera[:, 0] + my * camera[:, 1]  # (N,) m . camera shift
    m_cam += mz * camera[:, 2]
    base = m_cam + (float(m @ bkin.ch2cam_t) - s.offset)  # (N,) the channel exit
    start = mr[2] * q_ins[:, 2]  # (N,) start of the bending section
    start += base
    if pose.cos_alpha is not None and pose.sin_alpha is not None:
        tilt = mr[0] * pose.cos_alpha + mr[1] * pose.sin_alpha  # (N,)
    else:
        tilt = mr[0] * np.cos(q_ins[:, 0]) + mr[1] * np.sin(q_ins[:, 0])
    lat, ax = bkin.arc_profile(q_ins[:, 1], bend_length)  # (n_arc, N) arc samples in F_ch
    arc = np.multiply(lat, tilt, out=lat)
    ax *= mr[2]
    arc += ax
    arc += start
    low = arc.min(axis=0)  # (N,) the deepest sample: r - low is the max penetration
    np.minimum(low, base, out=low)
    np.minimum(low, start, out=low)
    sd_pb = surface.signed_distance(pose.bend_end)  # (N,) end of the bending section
    sd_pb += m_cam
    np.minimum(low, sd_pb, out=low)
    bj = r - low
    pen = r - sd_tip
    # commanded penetration max(0, pen, bj); the tip-only contact takes the tip's
    commanded = np.maximum(bj, pen)
    np.maximum(commanded, 0.0, out=commanded)
    deep = commanded if whole_probe else np.maximum(pen, 0.0)  # (N,) >= 0, 0: no contact
    delta = kappa * deep  # (N,) [mm] indentation
    amount = deep - delta  # (N,) [mm] the instrument's deflection along the normal
    shift = np.empty((len(amount), 3))  # (N, 3) column by column (a (3,) broadcast is slow)
    for i in range(3):
        np.multiply(amount, m[i], out=shift[:, i])
    np.minimum(low, sd_tip, out=low)  # all samples, the tip too
    low += amount * float(m @ m)  # all samples moved
    shaft = np.subtract(r, low, out=low)
    np.maximum(shaft, 0.0, out=shaft)
    return {"indentation": delta, "shift": shift, "shaft": shaft, "commanded": commanded}


def gap_estimates(
    gap: np.ndarray, rngs: list[Any], idx: Any, live: np.ndarray | None, sigma: float
) -> np.ndarray:
    """Estimated gaps (n,) of the envs ``idx``: true plus ``sigma`` normals, as the model
    perception: one draw per finite gap of a ``live`` env (mask over all envs) from its own RNG,
    after its noise block."""
    if sigma <= 0:
        return gap
    out = gap.copy()
    rows = np.arange(len(rngs))[idx]
    draw = np.isfinite(gap) if live is None else np.isfinite(gap) & live[idx]
    for i in np.flatnonzero(draw):
        out[i] += sigma * float(rngs[rows[i]].standard_normal())
    return out


def contact_state(gap: np.ndarray, range_mm: float, contact_tol: float) -> np.ndarray:
    """Contact states (N,) int64: 2 (III) if gap <= tol, 1 (II) within range, else 0 (I)."""
    if contact_tol > range_mm:
        return np.where(gap <= contact_tol, 2, np.where(gap <= range_mm, 1, 0))
    state = (gap <= range_mm).astype(np.int64)  # a gap within tol is within range: 1 + 1
    state += gap <= contact_tol
    return state


def play_operator(x: np.ndarray, y: np.ndarray, half_width: np.ndarray) -> np.ndarray:
    """Backlash play operator on rows: y clipped to [x - h, x + h], h = w / 2 ``half_width``."""
    out = np.subtract(x, half_width)
    np.maximum(y, out, out=out)
    return np.minimum(out, x + half_width, out=out)


def sample_cone(
    axis: np.ndarray, half_angle: float, u1: np.ndarray, u2: np.ndarray, sampling: str
) -> np.ndarray:
    """Rows of :func:`octscan_env.perception.sample_cone` for axes (N, 3) and uniforms (N,)."""
    if half_angle <= 0.0:
        return axis
    if sampling == "cap":
        cos_t = 1.0 - u1 * (1.0 - math.cos(half_angle))
    else:
        cos_t = np.cos(u1 * half_angle)
    sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t * cos_t))
    phi = 2.0 * math.pi * u2
    e1, e2 = orthonormal_basis(axis)
    return cos_t[:, None] * axis + sin_t[:, None] * (
        np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2
    )


__all__ = [
    "BatchSurface",
    "contact_state",
    "cross",
    "dot",
    "gap_estimates",
    "instrument_contact",
    "norm2",
    "orthonormal_basis",
    "plane_contact",
    "play_operator",
    "sample_cone",
]
