"""The instrument as 2D drawing primitives, computed once per frame and drawn into any view.

:func:`instrument_primitives` turns the instrument centre line (F_ck) into projected pieces:
sheath segments (thick lines, painter's order far to near) and the two marker bands (anti-aliased
quads whose centroid is the marker). :func:`draw_instrument` draws them into an output image
related to the full-resolution image by ``x_out = s (u - o) + (s - 1) / 2`` per axis (``s = 1``: a
crop at offset ``o``; ``o = 0``: a resize to scale ``s``), skipping pieces outside the view.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from octscan_env.sim.kinematics import Kinematics

SHIFT = 4  # fractional bits for sub-pixel vertices
ONE = 1 << SHIFT


@dataclass(frozen=True)
class InstrumentPrimitives:
    """Projected pieces of the instrument in full-resolution pixels, in drawing order (sheath far
    to near, then the markers). Each piece is one flat tuple of plain Python numbers (a frame has
    ~20 pieces, where per-call NumPy overhead and attribute lookups would dominate):

    ``(box_u0, box_v0, box_u1, box_v1, u0, v0, u1, v1, w0, w1, colour, luma, marker)``: the
    bounding box incl. the width [px], the piece's start and end [px], its half widths there
    [px], its RGB colour, that colour's luma as a 1-tuple (``cv2.COLOR_RGB2GRAY``) and whether it
    is a marker band (else a sheath segment)."""

    pieces: list[tuple[Any, ...]]


def _arc_breaks(s: list[float], marks: list[float]) -> list[float]:
    """Sorted unique arc lengths: the centre-line points, 5 subdivisions of the straight part and
    the marker band ends, within [0, s[-1]]."""
    step = s[1] / 5
    lin = [k * step for k in range(5)] + [s[1]]
    return sorted({b for b in s + lin + marks if 0.0 <= b <= s[-1]})


def _interp_points(
    breaks: list[float], s: list[float], pts: list[list[float]]
) -> list[list[float]]:
    """Points (B, 3) at arc lengths ``breaks`` along the polyline ``pts`` (arc lengths ``s``)."""
    out, j, n = [], 0, len(s)
    for b in breaks:
        while j < n - 2 and s[j + 1] < b:
            j += 1
        L = s[j + 1] - s[j]
        t = 0.0 if L <= 0 else (b - s[j]) / L
        t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
        a, c = pts[j], pts[j + 1]
        out.append([a[0] + t * (c[0] - a[0]), a[1] + t * (c[1] - a[1]), a[2] + t * (c[2] - a[2])])
    return out


def _centre_line(
    axis_ck: np.ndarray, direction: np.ndarray, tip_cap: float, marker_length: float
) -> tuple[list[float], list[list[float]], list[float]]:
    """Arc lengths of the piece ends, the points (B, 3) there and the marker band ends [mm]."""
    pts = np.asarray(axis_ck, dtype=float).tolist()
    d = [float(v) for v in direction]
    e = pts[-1]
    pts.append([e[0] + tip_cap * d[0], e[1] + tip_cap * d[1], e[2] + tip_cap * d[2]])
    s = [0.0]
    for a, b in itertools.pairwise(pts):
        s.append(s[-1] + math.dist(a, b))  # arc length at each point
    half = marker_length / 2
    marks = [s[-3] - half, s[-3] + half, s[-2] - half, s[-2] + half]
    breaks = _arc_breaks(s, marks)
    return breaks, _interp_points(breaks, s, pts), marks


def instrument_primitives(
    kin: Kinematics,
    axis_ck: np.ndarray,
    direction: np.ndarray,
    *,
    radius: float,
    marker_radius: float,
    marker_length: float,
    tip_cap: float,
    near: float,
    light_ref: float,
    sheath_rgb: tuple[int, int, int],
    marker_rgb: tuple[tuple[int, int, int], tuple[int, int, int]],
) -> InstrumentPrimitives:
    """Pieces of the instrument of centre line ``axis_ck`` (M, 3) whose last two points are the
    bending end and the OCT tip; ``direction`` (3,) the probe direction; lengths in mm."""
    breaks, P, marks = _centre_line(axis_ck, direction, tip_cap, marker_length)
    cam = kin.camera
    fx, fy, cx, cy = cam.fx, cam.fy, cam.cx, cam.cy
    f = 0.5 * (fx + fy)
    body: list[tuple[float, int]] = []
    bands: list[int] = []
    pieces: list[tuple[Any, ...]] = []
    m0, m1, m2, m3 = marks  # plain comparisons below, not min / max calls (~20 pieces a frame)
    for i in range(len(P) - 1):
        A, B = P[i], P[i + 1]
        if A[2] < near or B[2] < near:  # clip at the near plane
            if A[2] < near and B[2] < near:
                continue
            t = (near - A[2]) / (B[2] - A[2])
            cut = [A[0] + t * (B[0] - A[0]), A[1] + t * (B[1] - A[1]), A[2] + t * (B[2] - A[2])]
            A, B = (cut, B) if A[2] < near else (A, cut)
        mid = 0.5 * (breaks[i] + breaks[i + 1])
        which = 1 if m2 <= mid <= m3 else (0 if m0 <= mid <= m1 else -1)
        r = marker_radius if which >= 0 else radius
        za, zb = A[2], B[2]
        w0, w1 = r * f / za, r * f / zb  # [px] half widths
        u0, v0 = fx * A[0] / za + cx, fy * A[1] / za + cy
        u1, v1 = fx * B[0] / zb + cx, fy * B[1] / zb + cy
        if abs(u0) >= 1e5 or abs(v0) >= 1e5 or abs(u1) >= 1e5 or abs(v1) >= 1e5:
            continue
        zmid = 0.5 * (za + zb)
        light = 0.8 * (light_ref / (zmid if zmid >= 1.0 else 1.0)) ** 2
        light = 0.35 if light < 0.35 else (1.0 if light > 1.0 else light)
        if which < 0:
            rgb, gain = sheath_rgb, light
        else:
            rgb, gain = marker_rgb[which], (light if light >= 0.85 else 0.85)
        r0, g0, b0 = int(rgb[0] * gain), int(rgb[1] * gain), int(rgb[2] * gain)
        luma = (round(0.299 * r0 + 0.587 * g0 + 0.114 * b0),)
        w = (w0 if w0 >= w1 else w1) + 1.0
        if which < 0:
            body.append((-zmid, len(pieces)))
        else:
            bands.append(len(pieces))
        pieces.append((
            (u0 if u0 <= u1 else u1) - w, (v0 if v0 <= v1 else v1) - w,
            (u0 if u0 >= u1 else u1) + w, (v0 if v0 >= v1 else v1) + w,
            u0, v0, u1, v1, w0, w1, (r0, g0, b0), luma, which >= 0,
        ))  # fmt: skip
    order = [i for _, i in sorted(body, key=lambda zi: zi[0])] + bands  # painter: far first
    return InstrumentPrimitives([pieces[i] for i in order])


def draw_instrument(
    img: np.ndarray,
    prim: InstrumentPrimitives,
    scale: tuple[float, float] = (1.0, 1.0),
    offset: tuple[float, float] = (0.0, 0.0),
    grey: bool = False,
) -> None:
    """Draw ``prim`` into ``img``: a view with ``x_out = s (u - o) + (s - 1) / 2`` per axis
    (``grey``: a one-channel image, the colours' luma as ``cv2.COLOR_RGB2GRAY``)."""
    sx, sy = scale
    H, W = img.shape[:2]
    # view rectangle back in full-resolution pixels
    lo_u, lo_v = offset[0] - 0.5 + 0.5 / sx, offset[1] - 0.5 + 0.5 / sy
    hi_u, hi_v = lo_u + W / sx, lo_v + H / sy
    bx, by = sx * (0.5 - offset[0]) - 0.5, sy * (0.5 - offset[1]) - 0.5
    # the same in fixed point (x ONE = 2^SHIFT is exact: the same vertices as rounding p * ONE)
    sxo, syo, bxo, byo = sx * ONE, sy * ONE, bx * ONE, by * ONE
    sw = 0.5 * (sx + sy)
    for b0, b1, b2, b3, u0, v0, u1, v1, w0, w1, col, luma, marker in prim.pieces:
        if b2 < lo_u or b0 > hi_u or b3 < lo_v or b1 > hi_v:
            continue
        if marker:
            _band(
                img, (sx * u0 + bx, sy * v0 + by), (sx * u1 + bx, sy * v1 + by), w0 * sw, w1 * sw,
                luma if grey else col,
            )  # fmt: skip
        else:
            # thick line = quad with round caps (the joints); width follows the depth
            cv2.line(
                img, (round(sxo * u0 + bxo), round(syo * v0 + byo)),
                (round(sxo * u1 + bxo), round(syo * v1 + byo)), luma if grey else col,
                max(1, round(w0 * sw + w1 * sw)), cv2.LINE_8, SHIFT,
            )  # fmt: skip


def _band(
    img: np.ndarray,
    p0: tuple[float, float],
    p1: tuple[float, float],
    w0: float,
    w1: float,
    col: tuple[int, ...],
) -> None:
    """Marker band: anti-aliased quad with sub-pixel vertices (its centroid is the marker)."""
    dx, dy = p1[0] - p0[0], p1[1] - p0[1]
    L = math.hypot(dx, dy)
    if L < 1e-6:
        return
    nx, ny = -dy / L * ONE, dx / L * ONE
    x0, y0, x1, y1 = p0[0] * ONE, p0[1] * ONE, p1[0] * ONE, p1[1] * ONE
    q = np.array(
        [
            (round(x0 + w0 * nx), round(y0 + w0 * ny)),
            (round(x1 + w1 * nx), round(y1 + w1 * ny)),
            (round(x1 - w1 * nx), round(y1 - w1 * ny)),
            (round(x0 - w0 * nx), round(y0 - w0 * ny)),
        ],
        dtype=np.int32,
    )
    cv2.fillConvexPoly(img, q, col, cv2.LINE_AA, SHIFT)
