"""State estimation under backlash: the commanded motion through a play operator fused with vision.

Two estimators, both fed only with sensor-derived quantities and the commanded joints:

- :class:`PlayGridFilter`: exact Bayes filter of one joint behind a play operator whose width is
  unknown inside the nominal range (``BacklashConfig`` widths: prior knowledge, not the draw) and
  whose initial position inside the band is unknown. The hypotheses (width, initial position) form
  a grid; each is pushed through the play operator with the commands and weighted by the relative
  displacements that vision measures. The camera tendons, whose absolute position the ChArUco
  board cannot give (it sees the motion since the first frame only), use its subclass
  :class:`~octscan_env.perception.camera_play.RegressedPlayFilter` (uncertain ``J_c`` too).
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
from octscan_env.sim.kinematics import Kinematics, Pose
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
        self._no_play = hi <= 0.0  # every width 0: the output follows the command exactly
        self._single = len(self.width) == 1  # one hypothesis: its weight is 1 (no dot products)
        self._half = 0.5 * self.width  # (H,) half widths
        self.reset(0.0)

    def reset(self, u0: float) -> None:
        """Start: command ``u0``, the true joint anywhere in the band."""
        self.y0 = u0 + 0.5 * self.width * self._frac  # (H,) initial true joint
        self.y = self.y0.copy()  # (H,) current true joint per hypothesis
        self.sse = np.zeros_like(self.y)  # (H,) accumulated normalized squared residuals
        self._w: np.ndarray | None = None  # posterior weights, until the next update

    def predict(self, u: float) -> None:
        """One command ``u`` through every hypothesis' play operator."""
        if self._no_play:  # play_operator with zero widths: y = u
            self.y = np.full_like(self.y, u)
        else:
            # play_operator(u, y, width) with the half widths computed once
            self.y = np.minimum(np.maximum(self.y, u - self._half), u + self._half)

    def update(self, displacement: float, std: float | None = None) -> None:
        """Measured ``y - y(0)`` (vision sees the motion since the first frame)."""
        s = self.meas_std if std is None else std
        self.sse += ((self.y - self.y0 - displacement) / s) ** 2
        self._w = None

    def weights(self) -> np.ndarray:
        """Posterior weights (H,) of the hypotheses (they change only with :meth:`update`)."""
        if self._w is None:
            w = np.exp(-0.5 * (self.sse - self.sse.min()))  # (H,)
            self._w = w / w.sum()
        return self._w

    @property
    def estimate(self) -> float:
        """Posterior mean of the current true joint."""
        if self._single:
            return float(self.y[0])
        return float(self.weights() @ self.y)

    @property
    def initial(self) -> float:
        """Posterior mean of the initial true joint."""
        if self._single:
            return float(self.y0[0])
        return float(self.weights() @ self.y0)


def inv3(A: np.ndarray) -> np.ndarray:
    """Inverse of a (3, 3) matrix by its adjugate (scalar math: ``np.linalg.inv``'s call overhead
    dominates at this size)."""
    (a, b, c), (d, e, f), (g, h, i) = A.tolist()
    adj = [
        [e * i - f * h, c * h - b * i, b * f - c * e],
        [f * g - d * i, a * i - c * g, c * d - a * f],
        [d * h - e * g, b * g - a * h, a * e - b * d],
    ]
    return np.array(adj) / (a * adj[0][0] + b * adj[1][0] + c * adj[2][0])


class MarkerModel:
    """The two marker pixels (bend end, tip) and their image Jacobian at ``q_ins``, through the
    nominal kinematics, memoised on the last few ``q_ins`` (the pipeline asks for the same
    configuration several times per frame: prediction, EKF, residual, features)."""

    def __init__(self, kin: Kinematics, size: int = 6) -> None:
        self.kin = kin
        self.size = size
        self._cache: dict[tuple[float, float, float], tuple[Pose, np.ndarray, np.ndarray]] = {}

    def __call__(self, q_ins: np.ndarray) -> tuple[Pose, np.ndarray, np.ndarray]:
        """Pose, marker pixels (2, 2) and d(pixels)/d(q_ins) (4, 3) (do not modify them)."""
        key = (float(q_ins[0]), float(q_ins[1]), float(q_ins[2]))
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        pose = self.kin.instrument_pose(key)
        cam = self.kin.camera
        fx, fy, cx, cy = cam.fx, cam.fy, cam.cx, cam.cy
        px, rows = [], []
        tip, bend_end, _, J_ins, J_bend, _ = pose.lists()
        for p, J in ((bend_end, J_bend), (tip, J_ins)):
            iz = 1.0 / p[2]
            x, y = p[0] * iz, p[1] * iz
            px.append((fx * x + cx, fy * y + cy))
            # interaction matrix rows: fx/z (J_x - x J_z), fy/z (J_y - y J_z)
            gx, gy = fx * iz, fy * iz
            rows.append([gx * (J[0][k] - x * J[2][k]) for k in range(3)])
            rows.append([gy * (J[1][k] - y * J[2][k]) for k in range(3)])
        out = (pose, np.array(px), np.array(rows))  # (2, 2), (4, 3)
        if len(self._cache) >= self.size:
            del self._cache[next(iter(self._cache))]  # oldest first
        self._cache[key] = out
        return out


class InstrumentEKF:
    """EKF over ``(alpha, beta, d)``: play-operator prediction, marker / play / contact updates.

    The state lives in a ``filterpy`` :class:`~filterpy.kalman.ExtendedKalmanFilter` (``x``,
    ``P``); the updates are its equations written out for the 3-state filter, with the constant
    matrices built once and the covariance in the closed form the Joseph form takes for the
    optimal gain (the generic ``update`` cost about 4x more per call).
    """

    def __init__(
        self,
        kin: Kinematics,
        width_range: tuple[np.ndarray, np.ndarray],
        meas_std_px: float,
        process_std: np.ndarray,
        contact_std_mm: float,
        model: MarkerModel | None = None,
    ) -> None:
        self.kin = kin
        self.model = model or MarkerModel(kin)
        lo, hi = (np.asarray(w, dtype=float) for w in width_range)  # (3,) full widths
        self.width = 0.5 * (lo + hi)  # (3,) prediction's play width
        self.half_max = 0.5 * hi  # (3,) bound of |q_true - q_cmd|
        self.q_proc = np.diag(np.asarray(process_std, dtype=float) ** 2 + (0.25 * (hi - lo)) ** 2)
        self.r_px = float(meas_std_px) ** 2
        self.r_contact = float(contact_std_mm) ** 2
        self._R_play = np.diag((2 * self.half_max) ** 2 / 12.0 + 1e-6)  # (3, 3)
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
        _, px, H = self.model(q)
        return px.ravel(), H  # (4,), (4, 3)

    def update_markers(self, px: np.ndarray, iterations: int = 2) -> None:
        """Marker pixels (2, 2) [px] (bend end, tip): iterated EKF update (relinearized; stops
        early when the iterate no longer moves)."""
        e = self.ekf
        x0 = e.x.copy()
        rP0_inv = self.r_px * inv3(e.P)  # (3, 3)
        z = np.asarray(px, dtype=float).ravel()
        x = x0
        for _ in range(iterations):  # IEKF: linearize at the current iterate, update from the prior
            hx, H = self._markers(x)
            # K = P0 H' (H P0 H' + r I)^-1 = (H' H + r P0^-1)^-1 H' (R = r I)
            M_inv = inv3(H.T @ H + rP0_inv)  # (3, 3)
            K = M_inv @ H.T  # (3, 4)
            x_new = x0 + K @ (z - hx - H @ (x0 - x))
            done = float(np.max(np.abs(x_new - x))) < 1e-6  # [rad, mm]: < 1e-3 px
            x = x_new
            if done:
                break
        e.x = x
        # the covariance for this gain: (P0^-1 + H' H / r)^-1 = r M^-1 (the Joseph form's value
        # for the optimal gain, without its six products), symmetrised
        P = self.r_px * M_inv
        e.P = 0.5 * (P + P.T)

    def update_play(self, q_cmd: np.ndarray) -> None:
        """The true joint lies within the largest half width of the command (a soft bound)."""
        e = self.ekf
        P0 = e.P
        K = P0 @ inv3(P0 + self._R_play)  # (3, 3) = P (P + R)^-1, H = I
        e.x = e.x + K @ (np.asarray(q_cmd[:3], dtype=float) - e.x)
        # the Joseph form's value for this optimal gain: (I - K) P = K R, symmetrised
        KR = K @ self._R_play
        e.P = 0.5 * (KR + KR.T)

    def update_contact(self, axis_surface: Surface, camera: np.ndarray, gap: float = 0.0) -> None:
        """The tip (probe axis end) lies ``gap`` [mm] outside the axis surface (0: in contact; the
        B-scan's gap in state II)."""
        e = self.ekf
        pose = self.model(e.x)[0]
        tip = pose.tip + np.array([camera[0], camera[1], 0.0])
        m = np.asarray(axis_surface.normal_at(tip), dtype=float)
        H = (m @ pose.J_ins)[None, :]  # (1, 3)
        PHt = e.P @ H[0]  # (3,)
        S = float(H[0] @ PHt) + self.r_contact
        e.x = e.x - PHt * ((float(axis_surface.signed_distance(tip)) - gap) / S)
        # the Joseph form's value for the optimal gain K = P H' / S: P - P H' H P / S
        e.P = e.P - np.outer(PHt, PHt) / S
