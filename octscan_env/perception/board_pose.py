"""Board pose from ChArUco detection + ``solvePnP`` (paper §VI-C): surface normal, camera motion."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from octscan_env.config import SurfaceConfig
from octscan_env.sensors.board import BoardModel
from octscan_env.sim.kinematics import Kinematics
from octscan_env.sim.tissue import Plane, Surface, make_surface

# corner tracking (BoardEstimator.track): cornerSubPix half windows [px of the detection image]
# (4 converges from ~8 px full-resolution errors, 3 is closer to the detector's corners; a
# ChArUco marker's own corners lie ~5 px from the chessboard corner at the default scale),
# largest shifts from the prediction [px] and the clearance from the instrument [px]
TRACK_WIN_WIDE, TRACK_SHIFT_WIDE = 4, 10.0
TRACK_WIN, TRACK_SHIFT = 3, 1.0
TRACK_MARGIN = 16.0
# a tracked corner must be a chessboard saddle: grey levels SADDLE_PX [px of the detection image]
# along the diagonals (inside the white squares' margin around the markers) and their contrast
SADDLE_PX, SADDLE_CONTRAST = 2, 20.0


@dataclass
class BoardPose:
    """Board pose in the current camera frame: X_ck = R X_board + t."""

    R: np.ndarray  # (3, 3)
    t: np.ndarray  # (3,) [mm]
    n_corners: int
    reprojection_px: float


class BoardEstimator:
    """ChArUco detection (``cv2.aruco.CharucoDetector``) + ``solvePnP`` on the known board geometry."""

    def __init__(
        self, board: BoardModel, K: np.ndarray, window: int = 11, full_every: int = 1
    ) -> None:
        """``full_every``: the full detection on every ``full_every``-th call of :meth:`corners`
        (tracking on the others)."""
        self.geometry = board  # the known board (calibration), shared with the renderer
        self.window = window
        self.full_every = full_every
        self.reference_ids: np.ndarray | None = None  # corners of the last full detection
        self.tracked = 0  # calls of corners() since the last full detection
        self.detector = self._make_detector()
        self.obj = board.object_points().astype(np.float64)  # (N, 3) board frame (wrapped)
        self.planar = isinstance(board.surface, Plane)
        self.K = np.asarray(K, dtype=np.float64)  # (3, 3) camera intrinsics
        self.last_corners: np.ndarray | None = None

    def _make_detector(self) -> cv2.aruco.CharucoDetector:
        params = cv2.aruco.DetectorParameters()
        # one threshold scale instead of three: the rendered board has a known, moderate scale
        params.adaptiveThreshWinSizeMin = self.window
        params.adaptiveThreshWinSizeMax = self.window
        return cv2.aruco.CharucoDetector(self.geometry.board, cv2.aruco.CharucoParameters(), params)

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state.pop("detector")  # OpenCV objects do not pickle; rebuilt on load
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self.detector = self._make_detector()

    def detect(self, img: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """ChArUco corner ids (N,) and pixels (N, 2) in an RGB (H, W, 3) or grey (H, W) image,
        or None below 6 corners."""
        grey = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img
        corners, ids, _, _ = self.detector.detectBoard(grey)
        if ids is None or len(ids) < 6:
            self.last_corners = None
            return None
        img_pts = corners.reshape(-1, 2).astype(np.float64)
        self.last_corners = img_pts
        return ids.ravel(), img_pts

    def corners(
        self,
        grey: np.ndarray,
        scale: float,
        ref: BoardPose | None = None,
        c: np.ndarray | None = None,
        outline: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """Corner ids (N,) and full-resolution pixels (N, 2) in ``grey`` (the frame at ``scale``):
        tracked (:meth:`track`) when there is a reference pose ``ref`` and the full detection is
        not due, else (or when tracking fails) the full detection; None below 6 corners.
        ``c`` (3,) [mm]: predicted camera translation since ``ref``; ``outline``: the instrument's
        estimated centre line (M, 2) and half width (M,) [px] (it hides corners)."""
        due = self.reference_ids is None or self.tracked + 1 >= self.full_every
        if ref is not None and c is not None and not due:
            line, half = outline if outline is not None else (np.zeros((0, 2)), np.zeros(0))
            det = self.track(grey, scale, ref, c, line, half)
            if det is not None:
                self.tracked += 1
                return det
        self.tracked = 0
        det = self.detect(grey)
        self.reference_ids = None if det is None else det[0]
        if det is None or scale == 1.0:
            return det
        self.last_corners = (det[1] + 0.5) / scale - 0.5  # back to full-resolution pixels
        return det[0], self.last_corners

    def track(
        self,
        grey: np.ndarray,
        scale: float,
        ref: BoardPose,
        c: np.ndarray,
        line_px: np.ndarray,
        half_px: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """The last full detection's corners, refined by ``cv2.cornerSubPix`` from their pixels
        predicted with ``ref`` and the camera translation ``c`` (3,) [mm]: a wide window first
        (the camera estimate may be a few pixels off), then, from the corners re-predicted with
        the translation fitted to those, a narrow one. Corners hidden by the instrument or near
        the border are skipped; None (the prediction disagrees with the image) when fewer than
        max(6, half of them) end within ``TRACK_SHIFT`` of the re-prediction on a chessboard
        saddle (cornerSubPix does not move a point in a flat region: :func:`_saddle`)."""
        ids = self.reference_ids
        assert ids is not None
        X = self.obj[ids] @ ref.R.T + ref.t  # (N, 3) corners in the reference camera frame
        pred = self._project(X - c)  # (N, 2) [px]
        h, w = grey.shape
        lo = TRACK_WIN_WIDE + 1
        p = (pred + 0.5) * scale - 0.5  # (N, 2) detection-image pixels
        ok = (p[:, 0] >= lo) & (p[:, 1] >= lo) & (p[:, 0] < w - lo - 1) & (p[:, 1] < h - lo - 1)
        ok &= _clear_of(pred, line_px, half_px + TRACK_MARGIN)
        need = max(6, len(ids) // 2)
        if ok.sum() < need:
            return None
        ids, X, pred = ids[ok], X[ok], pred[ok]
        pts = self._subpix(grey, scale, pred, TRACK_WIN_WIDE)
        near = np.hypot(*(pts - pred).T) <= TRACK_SHIFT_WIDE
        if near.sum() < need:
            return None
        c = self.translation(ids[near], pts[near], ref, c)  # re-predicted from these corners
        pred = self._project(X - c)
        pts = self._subpix(grey, scale, pred, TRACK_WIN)
        near = (np.hypot(*(pts - pred).T) <= TRACK_SHIFT) & _saddle(grey, (pts + 0.5) * scale - 0.5)
        if near.sum() < need:
            return None
        self.last_corners = pts[near]
        return ids[near], pts[near]

    def _project(self, X: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) of camera-frame points X (N, 3)."""
        return X[:, :2] / X[:, 2:3] * np.diag(self.K)[:2] + self.K[:2, 2]

    @staticmethod
    def _subpix(grey: np.ndarray, scale: float, px: np.ndarray, win: int) -> np.ndarray:
        """``cv2.cornerSubPix`` in ``grey`` (the frame at ``scale``) from full-resolution pixels
        ``px`` (N, 2); the refined corners (N, 2) in full-resolution pixels."""
        p = ((px + 0.5) * scale - 0.5).astype(np.float32).reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 1e-3)
        q = cv2.cornerSubPix(grey, p, (win, win), (-1, -1), crit)
        return (q.reshape(-1, 2).astype(np.float64) + 0.5) / scale - 0.5

    def translation(
        self, ids: np.ndarray, img_pts: np.ndarray, ref: BoardPose, guess: np.ndarray
    ) -> np.ndarray:
        """Camera translation (3,) [mm] since the reference pose: ``X_ck = R X + t - c``.

        The camera only translates, so the rotation of the reference pose holds: a 3-unknown
        Gauss-Newton fit (no rotation/translation ambiguity of a full ``solvePnP`` on a small
        board; the surface estimated from ``ref`` and the camera track stay consistent).
        """
        X = self.obj[ids] @ ref.R.T + ref.t  # (N, 3) corners in the reference camera frame
        fx, fy = self.K[0, 0], self.K[1, 1]
        c = np.array(guess, dtype=float)
        for _ in range(4):
            P = X - c  # (N, 3)
            z = P[:, 2]
            r = np.column_stack([fx * P[:, 0] / z, fy * P[:, 1] / z]) + self.K[:2, 2] - img_pts
            J = np.zeros((2 * len(z), 3))  # d residual / d c = -d proj / d P
            J[0::2, 0] = -fx / z
            J[0::2, 2] = fx * P[:, 0] / z**2
            J[1::2, 1] = -fy / z
            J[1::2, 2] = fy * P[:, 1] / z**2
            dc = np.linalg.lstsq(J, -r.ravel(), rcond=None)[0]
            c = c + dc
            if np.max(np.abs(dc)) < 1e-4:
                break
        return c

    def estimate(self, img_rgb: np.ndarray, guess: BoardPose | None = None) -> BoardPose | None:
        det = self.detect(img_rgb)
        if det is None:
            return None
        ids, img_pts = det
        return self.fit_pose(ids, img_pts, guess)

    def fit_pose(
        self, ids: np.ndarray, img_pts: np.ndarray, guess: BoardPose | None = None
    ) -> BoardPose | None:
        """Full 6-DoF ``solvePnP`` of the detected corners (from ``guess`` when given)."""
        obj = self.obj[ids]
        if guess is not None:
            rvec0 = cv2.Rodrigues(guess.R)[0]
            ok, rvec, tvec = cv2.solvePnP(
                obj,
                img_pts,
                self.K,
                None,
                rvec0,
                guess.t.reshape(3, 1).copy(),
                True,
                cv2.SOLVEPNP_ITERATIVE,
            )
        else:
            flag = cv2.SOLVEPNP_IPPE if self.planar else cv2.SOLVEPNP_SQPNP
            ok, rvec, tvec = cv2.solvePnP(obj, img_pts, self.K, None, flags=flag)
            if ok:
                rvec, tvec = cv2.solvePnPRefineLM(obj, img_pts, self.K, None, rvec, tvec)
        if not ok:
            return None
        proj, _ = cv2.projectPoints(obj, rvec, tvec, self.K, None)
        err = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img_pts) ** 2, axis=1))))
        return BoardPose(cv2.Rodrigues(rvec)[0], tvec.ravel(), len(ids), err)

    def surface_c0(self, pose: BoardPose, camera_t: np.ndarray, offset: float = 0.0) -> Surface:
        """The tissue surface in F_c0 as estimated from the board pose and camera translation.

        ``offset`` [mm] > 0 gives the parallel surface that far outside the tissue (e.g. the probe
        axis when the sheath touches it); its normals equal the tissue's at the foot points.
        """
        r = self.geometry
        cfg = r.surface_cfg
        m0 = np.asarray(cfg.normal, dtype=float)
        point0 = np.asarray(cfg.point, dtype=float) + offset * m0
        radius = cfg.radius + offset if cfg.convex else cfg.radius - offset
        if radius <= 0:
            raise ValueError(f"offset {offset} mm exceeds the lumen radius {cfg.radius} mm")
        # true board frame -> F_c0 is (board2c0_R, board2c0_t); estimate: (R, t + camera_t)
        # (3, 3) rotation of the estimated board frame relative to the true one
        est2true_R = pose.R @ r.board2c0_R.T
        t_est = pose.t + camera_t

        def tf(p: np.ndarray) -> np.ndarray:
            return est2true_R @ (np.asarray(p) - r.board2c0_t) + t_est

        m = est2true_R @ np.asarray(cfg.normal)
        if m[2] >= 0:  # a wildly wrong pose: keep the surface facing the camera
            m = np.array([0.0, 0.0, -1.0])
        est = SurfaceConfig(
            kind=cfg.kind,
            point=tuple(float(v) for v in tf(point0)),
            normal=tuple(float(v) for v in m / np.linalg.norm(m)),
            radius=radius,
            axis=tuple(float(v) for v in est2true_R @ np.asarray(cfg.axis)),
            convex=cfg.convex,
        )
        return make_surface(est)


def _saddle(grey: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(N,) bool: the image around each point q (N, 2) [px of ``grey``] is a chessboard corner:
    the pixels ``SADDLE_PX`` away along one diagonal agree, along the other they agree, and the
    two diagonals differ by more than ``SADDLE_CONTRAST`` and twice the disagreement (a flat
    region, an edge or a marker's own L-shaped corner fail)."""
    h, w = grey.shape
    u = np.clip(np.rint(q[:, 0]).astype(int), SADDLE_PX, w - 1 - SADDLE_PX)
    v = np.clip(np.rint(q[:, 1]).astype(int), SADDLE_PX, h - 1 - SADDLE_PX)
    k = SADDLE_PX
    g = grey.astype(np.int16)
    a, b = g[v + k, u + k], g[v - k, u - k]  # one diagonal
    c, d = g[v + k, u - k], g[v - k, u + k]  # the other
    contrast = np.abs((a + b) - (c + d)) / 2
    spread = np.maximum(np.abs(a - b), np.abs(c - d))
    return (contrast > SADDLE_CONTRAST) & (spread < 0.5 * contrast)


def _clear_of(pts: np.ndarray, line: np.ndarray, half: np.ndarray) -> np.ndarray:
    """(N,) bool: the points (N, 2) lie outside the band of half width ``half`` (M,) [px] around
    the polyline ``line`` (M, 2), the width linear along each segment (as 1 / depth is)."""
    if len(line) < 2:
        return np.ones(len(pts), dtype=bool)
    ax, ay = line[:-1, 0], line[:-1, 1]  # (S,) segment starts
    bx, by = line[1:, 0] - ax, line[1:, 1] - ay  # (S,) segment vectors
    rx, ry = pts[:, 0:1] - ax, pts[:, 1:2] - ay  # (N, S)
    t = np.clip((rx * bx + ry * by) / np.maximum(bx * bx + by * by, 1e-12), 0.0, 1.0)
    d2 = (rx - t * bx) ** 2 + (ry - t * by) ** 2  # (N, S) [px^2]
    w = half[:-1] + t * (half[1:] - half[:-1])  # (N, S) [px] half width at the foot point
    return np.all(d2 > w * w, axis=1)


def instrument_outline(
    kin: Kinematics, q_ins: np.ndarray, radius: float, tip_cap: float, near: float
) -> tuple[np.ndarray, np.ndarray]:
    """The instrument's centre line (M, 2) [px] at ``q_ins`` (in front of the near plane
    ``near`` [mm], up to the tip cap) and its half width (M,) [px] of ``radius`` [mm] in the image:
    where it hides board corners."""
    pts = kin.probe_axis_points(q_ins)  # (M, 3) F_ck
    pts = np.vstack([pts, pts[-1] + tip_cap * kin.direction(float(q_ins[0]), float(q_ins[1]))])
    j = int(np.argmax(pts[:, 2] >= near))  # first point in front of the near plane
    if j > 0:  # clip the segment crossing it
        a, b = pts[j - 1], pts[j]
        pts = np.vstack([a + (near - a[2]) / (b[2] - a[2]) * (b - a), pts[j:]])
    return kin.project(pts), radius * kin.camera.fx / pts[:, 2]
