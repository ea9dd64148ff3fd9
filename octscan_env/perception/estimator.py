"""State estimation under backlash: the commanded motion through a play operator fused with vision.

Two estimators, both fed only with sensor-derived quantities and the commanded joints:

- :class:`PlayGridFilter`: exact Bayes filter of one joint behind a play operator whose width is
  unknown inside the nominal range (``BacklashConfig`` widths: prior knowledge, not the draw) and
  whose initial position inside the band is unknown. The hypotheses (width, initial position) form
  a grid; each is pushed through the play operator with the commands and weighted by the relative
  displacements that vision measures. Used on the camera tendons, whose absolute position the
  ChArUco board cannot give (it sees the motion since the first frame only).
- :class:`InstrumentEKF`: ``filterpy`` extended Kalman filter over the instrument joints
  ``(alpha, beta, d)``. Prediction: the commanded increments through the play operator (at the
  middle of the width range; the rest of the range is process noise). Updates: the two marker
  pixels through the nominal kinematics (``J_bend``, ``J_ins`` and ``interaction_matrix``), the
  bounded play (true joint within half the largest width of the command), and in contact the
  tip on the estimated axis surface (depth that two markers cannot give with a wrong model).
"""

from __future__ import annotations

import numpy as np

from octscan_env.sim.actuation import play_operator
from octscan_env.sim.kinematics import Kinematics
from octscan_env.sim.tissue import Surface


class PlayGridFilter:
    """Grid Bayes filter of one joint ``y`` behind a play operator of unknown width and start."""

    def __init__(
        self, width_range: tuple[float, float], meas_std: float, n_width: int = 9, n_pos: int = 17
    ) -> None:
        lo, hi = float(width_range[0]), float(width_range[1])
        w = np.linspace(lo, hi, n_width) if hi > lo else np.array([lo])
        f = np.linspace(-1.0, 1.0, n_pos) if hi > 0 else np.array([0.0])
        self.width = np.repeat(w, len(f))  # (H,) hypotheses' full band widths
        self._frac = np.tile(f, len(w))  # (H,) initial position / half width
        self.meas_std = float(meas_std)
        self.reset(0.0)

    def reset(self, u0: float) -> None:
        """Start: command ``u0``, the true joint anywhere in the band."""
        self.y0 = u0 + 0.5 * self.width * self._frac  # (H,) initial true joint
        self.y = self.y0.copy()  # (H,) current true joint per hypothesis
        self.sse = np.zeros_like(self.y)  # (H,) accumulated normalized squared residuals

    def predict(self, u: float) -> None:
        """One command ``u`` through every hypothesis' play operator."""
        self.y = play_operator(np.full_like(self.y, u), self.y, self.width)

    def update(self, displacement: float, std: float | None = None) -> None:
        """Measured ``y - y(0)`` (vision sees the motion since the first frame)."""
        s = self.meas_std if std is None else std
        self.sse += ((self.y - self.y0 - displacement) / s) ** 2

    def weights(self) -> np.ndarray:
        w = np.exp(-0.5 * (self.sse - self.sse.min()))  # (H,)
        return w / w.sum()

    @property
    def estimate(self) -> float:
        """Posterior mean of the current true joint."""
        return float(self.weights() @ self.y)

    @property
    def initial(self) -> float:
        """Posterior mean of the initial true joint."""
        return float(self.weights() @ self.y0)


class InstrumentEKF:
    """EKF over ``(alpha, beta, d)``: play-operator prediction, marker / play / contact updates."""

    def __init__(
        self,
        kin: Kinematics,
        width_range: tuple[np.ndarray, np.ndarray],
        meas_std_px: float,
        process_std: np.ndarray,
        contact_std_mm: float,
    ) -> None:
        self.kin = kin
        lo, hi = (np.asarray(w, dtype=float) for w in width_range)  # (3,) full widths
        self.width = 0.5 * (lo + hi)  # (3,) prediction's play width
        self.half_max = 0.5 * hi  # (3,) bound of |q_true - q_cmd|
        self.q_proc = np.diag(np.asarray(process_std, dtype=float) ** 2 + (0.25 * (hi - lo)) ** 2)
        self.r_px = float(meas_std_px) ** 2
        self.r_contact = float(contact_std_mm) ** 2
        from filterpy.kalman import ExtendedKalmanFilter  # lazy: filterpy imports scipy.stats

        self.ekf = ExtendedKalmanFilter(dim_x=3, dim_z=4)
        self.initialized = False

    def reset(self, q_cmd: np.ndarray) -> None:
        """Start at the command; prior spread = the play band (uniform: std w / sqrt(12))."""
        self.ekf.x = np.array(q_cmd[:3], dtype=float)
        self.ekf.P = np.diag((2 * self.half_max) ** 2 / 12.0 + 1e-6)
        self.initialized = True

    @property
    def q(self) -> np.ndarray:
        return np.array(self.ekf.x, dtype=float)

    def predict(self, q_cmd: np.ndarray) -> None:
        """Commanded joints through the play operator at the middle width."""
        e = self.ekf
        e.x = play_operator(np.asarray(q_cmd[:3], dtype=float), e.x, self.width)
        e.P = e.P + self.q_proc

    def _markers(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pose = self.kin.instrument_pose(q)
        pts = (pose.bend_end, pose.tip)
        jac = (pose.J_bend, pose.J_ins)
        H = np.vstack([self.kin.interaction_matrix(p) @ J for p, J in zip(pts, jac, strict=True)])
        return self.kin.project(np.vstack(pts)).ravel(), H  # (4,), (4, 3)

    def update_markers(self, px: np.ndarray, iterations: int = 2) -> None:
        """Marker pixels (2, 2) [px] (bend end, tip): iterated EKF update (relinearized)."""
        e = self.ekf
        x0, P0 = e.x.copy(), e.P.copy()
        R = np.eye(4) * self.r_px
        z = np.asarray(px, dtype=float).ravel()
        x = x0
        for _ in range(iterations):  # IEKF: linearize at the current iterate, update from the prior
            hx, H = self._markers(x)
            S = H @ P0 @ H.T + R
            K = P0 @ H.T @ np.linalg.inv(S)  # (3, 4)
            x = x0 + K @ (z - hx - H @ (x0 - x))
        I_KH = np.eye(3) - K @ H
        e.x = x
        e.P = I_KH @ P0 @ I_KH.T + K @ R @ K.T

    def update_play(self, q_cmd: np.ndarray) -> None:
        """The true joint lies within the largest half width of the command (a soft bound)."""
        e = self.ekf
        R = np.diag((2 * self.half_max) ** 2 / 12.0 + 1e-6)
        e.update(np.asarray(q_cmd[:3], dtype=float), lambda x: np.eye(3), lambda x: x, R=R)

    def update_contact(self, axis_surface: Surface, camera: np.ndarray) -> None:
        """In contact: the tip (probe axis end) lies on the axis surface (signed distance 0)."""
        cam3 = np.array([camera[0], camera[1], 0.0])

        def hx(x: np.ndarray) -> np.ndarray:
            tip = self.kin.instrument_pose(x).tip + cam3
            return np.array([axis_surface.signed_distance(tip)])

        def jac(x: np.ndarray) -> np.ndarray:
            pose = self.kin.instrument_pose(x)
            m = np.asarray(axis_surface.normal_at(pose.tip + cam3), dtype=float)
            return (m @ pose.J_ins)[None, :]  # (1, 3)

        self.ekf.update(np.zeros(1), jac, hx, R=np.eye(1) * self.r_contact)


class CameraPlayTracker:
    """Camera translation x-y in F_c0 from the relative ChArUco fits + the tendons' play.

    ChArUco gives the motion since the first detection (accurate, every ``charuco_every``
    frames); the tendon filters (:class:`PlayGridFilter`, tendon space through the nominal
    ``J_c``) give the initial offset the board cannot see and the motion between board frames.
    """

    def __init__(
        self, kin: Kinematics, width_range: tuple[np.ndarray, np.ndarray], meas_std_mm: float
    ) -> None:
        self.J = np.asarray(kin.J_c[:2], dtype=float)  # (2, 2) tendons -> camera x-y
        self.J_inv = np.asarray(kin.J_c_inv, dtype=float)  # (2, 2)
        lo, hi = (np.asarray(w, dtype=float) for w in width_range)  # (2,) tendon widths
        gain = np.linalg.norm(self.J, axis=0)  # (2,) [mm camera / mm tendon]
        self.filters = [PlayGridFilter((lo[i], hi[i]), meas_std_mm / gain[i]) for i in range(2)]
        self.rel_gain_std = 0.03  # [-] relative error of the nominal J_c (BacklashConfig range)
        self.reset(np.zeros(2))

    def reset(self, cam_cmd: np.ndarray) -> None:
        u = self.J_inv @ np.asarray(cam_cmd, dtype=float)
        for f, ui in zip(self.filters, u, strict=True):
            f.reset(float(ui))
        self.anchored = False
        self._rel = np.zeros(2)  # [mm] last measured motion since the anchor
        self._y_at_rel = self._tendons()  # (2,) tendon estimate at that measurement

    def _tendons(self) -> np.ndarray:
        return np.array([f.estimate for f in self.filters])

    def predict(self, cam_cmd: np.ndarray) -> None:
        u = self.J_inv @ np.asarray(cam_cmd, dtype=float)
        for f, ui in zip(self.filters, u, strict=True):
            f.predict(float(ui))

    def update(self, rel_mm: np.ndarray) -> None:
        """Measured camera motion (2,) [mm] since the first board detection (the anchor)."""
        if not self.anchored:
            for f in self.filters:
                f.y0 = f.y.copy()  # hypotheses' tendon position at the anchor
            self.anchored = True
        d = self.J_inv @ np.asarray(rel_mm, dtype=float)  # (2,) tendon displacement
        for f, di in zip(self.filters, d, strict=True):
            f.update(float(di), f.meas_std + self.rel_gain_std * abs(float(di)))
        self._rel = np.array(rel_mm, dtype=float)
        self._y_at_rel = self._tendons()

    @property
    def anchor(self) -> np.ndarray:
        """Estimated camera x-y (2,) [mm] in F_c0 at the first board detection."""
        return self.J @ np.array([f.initial for f in self.filters])

    @property
    def camera(self) -> np.ndarray:
        """Estimated camera x-y (2,) [mm] in F_c0 (commanded zero)."""
        y0 = np.array([f.initial for f in self.filters])  # (2,) tendons at the anchor
        between = self.J @ (self._tendons() - self._y_at_rel)  # motion since the last board fit
        return self.J @ y0 + self._rel + between
