"""Board pose from ChArUco detection + ``solvePnP`` (paper §VI-C): surface normal, camera motion."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from octscan_env.config import SurfaceConfig
from octscan_env.sensors.board import BoardModel
from octscan_env.sim.tissue import Plane, Surface, make_surface


@dataclass
class BoardPose:
    """Board pose in the current camera frame: X_ck = R X_board + t."""

    R: np.ndarray  # (3, 3)
    t: np.ndarray  # (3,) [mm]
    n_corners: int
    reprojection_px: float


class BoardEstimator:
    """ChArUco detection (``cv2.aruco.CharucoDetector``) + ``solvePnP`` on the known board geometry."""

    def __init__(self, board: BoardModel, K: np.ndarray, window: int = 11) -> None:
        self.geometry = board  # the known board (calibration), shared with the renderer
        self.window = window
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
