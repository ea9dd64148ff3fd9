"""Marker tracking (paper §VI-A): colour segmentation and a Kalman filter per marker (filterpy)."""

from __future__ import annotations

import cv2
import numpy as np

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
    H, W = img.shape[:2]
    u0, v0, u1, v1 = roi if roi is not None else (0, 0, W, H)
    u0, v0, u1, v1 = max(0, u0), max(0, v0), min(W, u1), min(H, v1)
    if u1 - u0 < 2 or v1 - v0 < 2:
        return None, 0.0
    hsv = cv2.cvtColor(img[v0:v1, u0:u1], cv2.COLOR_RGB2HSV)
    mask = cv2.inRange(hsv, low, high)
    nz = cv2.findNonZero(mask)
    if nz is None:
        return None, 0.0
    bx, by, bw, bh = cv2.boundingRect(nz)  # label only the part holding colour (much cheaper)
    n, _, stats, cents = cv2.connectedComponentsWithStats(
        mask[by : by + bh, bx : bx + bw], connectivity=8
    )
    if n <= 1:
        return None, 0.0
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    area = float(stats[k, cv2.CC_STAT_AREA])
    if area < min_area:
        return None, area
    # centroid = first-order moments of the blob (m10/m00, m01/m00), pixel centres at integers
    return np.array([cents[k, 0] + u0 + bx, cents[k, 1] + v0 + by]), area


class MarkerTracker:
    """Constant-velocity Kalman filter (filterpy) on one marker's pixel position.

    State ``[u, du, v, dv]``; the prediction adds the model-predicted displacement of the marker
    (control input) so a missed detection is bridged by the analytical model (§VI-A).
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
        self.B = np.array(
            [[1.0, 0.0], [0.0, 0.0], [0.0, 1.0], [0.0, 0.0]]
        )  # (4, 2) model displacement
        self.kf = kf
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
        self.kf.predict(u=np.asarray(model_shift, dtype=float), B=self.B)
        return self.position

    def update(self, z: np.ndarray) -> None:
        self.kf.update(np.asarray(z, dtype=float))

    @property
    def position(self) -> np.ndarray:
        return np.array([self.kf.x[0], self.kf.x[2]])
