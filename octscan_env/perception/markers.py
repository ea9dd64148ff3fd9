"""Marker tracking (paper §VI-A): colour segmentation and a Kalman filter per marker (filterpy)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

if TYPE_CHECKING:
    from octscan_env.sensors.camera_frame import CameraFrame

MARKER_NAMES = ("bend_end", "tip")


def segment_marker(
    img: np.ndarray,
    low: tuple[int, int, int],
    high: tuple[int, int, int],
    min_area: int,
    roi: tuple[int, int, int, int] | None = None,
) -> tuple[np.ndarray | None, float]:
    """Centroid (2,) [px] of the largest blob of the HSV colour range in ``img`` (RGB), and its area.

    ``roi = (u0, v0, u1, v1)`` restricts the search. Returns ``(None, 0)`` when nothing is found.
    """
    z, area, _ = segment_marker_inside(img, low, high, min_area, roi)
    return (None if z is None else np.array(z)), area


def segment_marker_inside(
    img: np.ndarray,
    low: tuple[int, int, int],
    high: tuple[int, int, int],
    min_area: int,
    roi: tuple[int, int, int, int] | None = None,
) -> tuple[tuple[float, float] | None, float, bool]:
    """:func:`segment_marker` (the centroid as two floats), and whether the blob lies inside the
    searched image (it touches none of its borders, so a larger search window would see the same
    blob)."""
    H, W = img.shape[:2]
    u0, v0, u1, v1 = roi if roi is not None else (0, 0, W, H)
    u0, v0, u1, v1 = max(0, u0), max(0, v0), min(W, u1), min(H, v1)
    if u1 - u0 < 2 or v1 - v0 < 2:
        return None, 0.0, False
    hsv = cv2.cvtColor(img[v0:v1, u0:u1], cv2.COLOR_RGB2HSV)
    mask = cv2.inRange(hsv, low, high)
    bx, by, bw, bh = cv2.boundingRect(mask)  # label only the part holding colour (much cheaper)
    if bw == 0:
        return None, 0.0, False
    n, _, stats, cents = cv2.connectedComponentsWithStats(
        mask[by : by + bh, bx : bx + bw], connectivity=8
    )
    if n <= 1:
        return None, 0.0, False
    k = 1 if n == 2 else 1 + int(stats[1:, cv2.CC_STAT_AREA].argmax())
    # one row as Python ints (columns LEFT, TOP, WIDTH, HEIGHT, AREA)
    left, top, width, height, n_px = stats[k].tolist()
    area = float(n_px)
    x0, y0 = bx + left, by + top
    inside = x0 > 0 and y0 > 0 and x0 + width < u1 - u0 and y0 + height < v1 - v0
    if area < min_area:
        return None, area, inside
    # centroid = first-order moments of the blob (m10/m00, m01/m00), pixel centres at integers
    cx, cy = cents[k].tolist()
    return (cx + u0 + bx, cy + v0 + by), area, inside


class MarkerTracker:
    """Constant-velocity Kalman filter on one marker's pixel position.

    State ``[u, du, v, dv]``; the prediction adds the model-predicted displacement of the marker
    (control input) so a missed detection is bridged by the analytical model (§VI-A). The state
    lives in a ``filterpy`` :class:`~filterpy.kalman.KalmanFilter` (``x``, ``P``, ``F``, ``Q``,
    ``R``); predict and update are its equations written out for the constant matrices (the
    generic ones cost several times more per call).
    """

    def __init__(self, meas_std: float, accel_var: float) -> None:
        from filterpy.common import Q_discrete_white_noise  # lazy: filterpy imports scipy.stats
        from filterpy.kalman import KalmanFilter

        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.F = np.array(
            [[1.0, 1.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0], [0.0, 0.0, 0.0, 1.0]]
        )
        kf.H = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
        kf.R = np.eye(2) * meas_std**2
        kf.Q = Q_discrete_white_noise(dim=2, dt=1.0, var=accel_var, block_size=2)
        self.kf = kf
        self._Q = kf.Q.tolist()  # constant matrices as Python floats (scalar updates)
        self._R = kf.R.tolist()
        self.initialized = False
        self.misses = 0  # consecutive frames without an accepted detection

    def reset(self) -> None:
        self.initialized = False
        self.misses = 0

    def init(self, z: np.ndarray) -> None:
        self.kf.x = np.array([z[0], 0.0, z[1], 0.0])
        self.kf.P = np.diag([self.kf.R[0, 0], 4.0, self.kf.R[1, 1], 4.0])
        self.initialized = True

    def predict(self, model_shift: np.ndarray) -> np.ndarray:
        """x = F x + B u (B adds the model displacement to the positions), P = F P F' + Q.

        Scalar math on the 4-state filter (``F`` = a unit step per (position, velocity) pair): at
        this size NumPy's per-call overhead costs several times the arithmetic."""
        kf = self.kf
        x0, x1, x2, x3 = kf.x.tolist()
        u, v = x0 + x1 + float(model_shift[0]), x2 + x3 + float(model_shift[1])
        kf.x = np.array([u, x1, v, x3])
        # rows of F P: (P0 + P1, P1, P2 + P3, P3); then the same on the columns
        P0, P1, P2, P3 = kf.P.tolist()
        FP = [
            [a + b for a, b in zip(P0, P1, strict=True)],
            P1,
            [a + b for a, b in zip(P2, P3, strict=True)],
            P3,
        ]
        Q = self._Q
        kf.P = np.array(
            [[r[0] + r[1] + q[0], r[1] + q[1], r[2] + r[3] + q[2], r[3] + q[3]]
             for r, q in zip(FP, Q, strict=True)]
        )  # fmt: skip
        return np.array([u, v])

    def update(self, z: np.ndarray) -> None:
        """Measured position (2,) [px]: the Kalman update with H selecting (u, v).

        ``P - K S K'`` (symmetric; the Joseph form's value for the optimal gain), scalar math."""
        kf = self.kf
        x = kf.x.tolist()
        P = kf.P.tolist()
        (r00, r01), (r10, r11) = self._R
        PHt = [(row[0], row[2]) for row in P]  # (4, 2) = P H'
        s00, s01 = PHt[0][0] + r00, PHt[0][1] + r01  # S = H P H' + R
        s10, s11 = PHt[2][0] + r10, PHt[2][1] + r11
        det = s00 * s11 - s01 * s10
        i00, i01, i10, i11 = s11 / det, -s01 / det, -s10 / det, s00 / det  # S^-1
        K = [(a * i00 + b * i10, a * i01 + b * i11) for a, b in PHt]  # (4, 2)
        e0, e1 = float(z[0]) - x[0], float(z[1]) - x[2]
        kf.x = np.array([xi + k0 * e0 + k1 * e1 for xi, (k0, k1) in zip(x, K, strict=True)])
        kf.P = np.array(
            [[P[i][j] - (K[i][0] * PHt[j][0] + K[i][1] * PHt[j][1]) for j in range(4)]
             for i in range(4)]
        )  # fmt: skip

    @property
    def position(self) -> np.ndarray:
        return np.array([self.kf.x[0], self.kf.x[2]])


INNER_HALF = 12  # [px] half side of the first, inner part of a marker search window


def search_window(center: np.ndarray, half: int) -> tuple[int, int, int, int]:
    """Search window (u0, v0, u1, v1) [px] of half size ``half`` around ``center`` (2,)."""
    u, v = int(center[0]), int(center[1])
    return (u - half, v - half, u + half + 1, v + half + 1)


def search_marker(
    frame: CameraFrame,
    center: np.ndarray | None,
    half: int,
    low: Any,
    high: Any,
    area: int,
) -> np.ndarray | None:
    """A marker's centroid [px] in the window around ``center`` (only that region is rendered),
    or in the whole frame when ``center`` is None. A window larger than ``INNER_HALF`` is searched
    from its centre part first: a blob found whole there is the one the window would find (unless
    a larger blob of the colour lies in the rest)."""
    if center is None:
        return segment_marker(frame.full(), low, high, area)[0]
    for h in (INNER_HALF, half) if half > INNER_HALF else (half,):
        u0, v0, u1, v1 = search_window(center, h)
        u0, v0, u1, v1 = max(0, u0), max(0, v0), min(frame.width, u1), min(frame.height, v1)
        if u1 - u0 < 2 or v1 - v0 < 2:
            return None
        z, _, inside = segment_marker_inside(frame.region(u0, v0, u1, v1), low, high, area)
        if z is not None and (inside or h == half):
            return np.array([z[0] + u0, z[1] + v0])
    return None
