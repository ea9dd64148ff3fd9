"""Camera translation under the tendons' play and an uncertain tendon-to-camera Jacobian ``J_c``.

The ChArUco board measures the camera motion since its first detection precisely (~0.01 mm), but
not where the camera was then: the tendons start anywhere inside their dead bands (0.8-2 mm of
camera travel), and the targets live in F_c0 (the camera at commanded zero). That initial offset
is observable only through the play: when the camera starts moving after the command took up the
slack, and after reversals. Two things hid it in the former filter (measured on
``OCTScanBacklashVision-v0`` random scenes: anchor errors 0.1-0.66 mm, i.e. 0.5-3.6 px, while the
board's motion was right to 0.01 mm):

- ``J_c`` is off by up to 3 % in gain and 0.02 rad in rotation (``BacklashConfig``): over the
  10-30 mm the camera travels in a random scene that is 0.3-0.9 mm, the same size as the play,
  and the same bias in every board fit (the former filter counted it as independent noise, so
  its posterior settled on a wrong play hypothesis).
- a 9 x 17 (width, start) grid is coarser than the board's accuracy: the one or two hypotheses
  nearest the measured slack survived, with an arbitrary width.

:class:`RegressedPlayFilter` therefore regresses each tendon's displacement on the measured camera
motion (the row ``a_i`` of ``J_c^-1``, Gaussian prior from the ``BacklashConfig`` ranges) inside
every play hypothesis of a finer grid, with ``a_i`` integrated out in closed form (linear-Gaussian:
three running sums per hypothesis). :class:`CameraPlayTracker` combines the two tendons.
"""

from __future__ import annotations

import numpy as np

from octscan_env.perception.estimator import PlayGridFilter
from octscan_env.sim.kinematics import Kinematics

# (width, start) grid of the camera tendons: the start spacing w_max / (N_POS - 1) = 0.002 mm of
# tendon (0.03 mm of camera) is below the board's accuracy in tendon space (camera_meas_std /
# 15.4 = 0.003 mm), so every width keeps a hypothesis on the measured slack
N_WIDTH, N_POS = 17, 65


def _inv2(M: np.ndarray) -> np.ndarray:
    """Inverse of a (2, 2) matrix."""
    (a, b), (c, d) = M.tolist()
    return np.array([[d, -b], [-c, a]]) / (a * d - b * c)


class RegressedPlayFilter(PlayGridFilter):
    """Grid filter of one tendon whose displacement is ``a . rel`` (``rel`` (2,) the measured
    camera motion [mm], ``a`` (2,) the tendon's row of ``J_c^-1``, prior ``N(a_mean, a_cov)``).

    Per hypothesis ``h`` (displacement ``D_h`` since the anchor), the least-squares cost
    ``sum_k (D_h,k - a . rel_k)^2 / s^2 + (a - a_mean)' a_cov^-1 (a - a_mean)`` minimised over ``a``
    is the negative log marginal likelihood (up to a constant shared by all ``h``): the weights."""

    def __init__(
        self,
        width_range: tuple[float, float],
        meas_std: float,
        a_mean: np.ndarray,
        a_cov: np.ndarray | None,
        n_width: int = N_WIDTH,
        n_pos: int = N_POS,
    ) -> None:
        """``a_cov`` None: ``a = a_mean`` exactly (a known ``J_c``: the plain grid filter)."""
        self.a_mean = np.asarray(a_mean, dtype=float)  # (2,) [mm tendon / mm camera]
        # (2, 2) prior precision of a; None: a known
        self.prior_prec = None if a_cov is None else _inv2(np.asarray(a_cov, dtype=float))
        super().__init__(width_range, meas_std, n_width, n_pos)

    def reset(self, u0: float) -> None:
        super().reset(u0)
        self.s1 = np.zeros((len(self.y), 2))  # (H, 2) sum of r (D - a_mean . rel) rel
        self.s2 = np.zeros((2, 2))  # sum of r rel rel' (r = 1 / s^2)

    def update_rel(self, rel: np.ndarray) -> None:
        """Measured camera motion ``rel`` (2,) [mm] since the anchor."""
        rel = np.asarray(rel, dtype=float)
        r = 1.0 / self.meas_std**2
        resid = self.y - self.y0 - float(self.a_mean @ rel)  # (H,) [mm tendon]
        self.sse += r * resid**2
        self.s1 += (r * resid)[:, None] * rel
        self.s2 += r * np.outer(rel, rel)
        self._w = None

    def _posterior_cov(self) -> np.ndarray:
        assert self.prior_prec is not None
        return _inv2(self.s2 + self.prior_prec)  # (2, 2) posterior covariance of a (times s^2)

    def weights(self) -> np.ndarray:
        if self._w is None:
            cost = self.sse  # (H,)
            if self.prior_prec is not None:  # minus what the best a explains
                M_inv = self._posterior_cov()
                cost = cost - np.einsum("hi,ij,hj->h", self.s1, M_inv, self.s1)
            w = np.exp(-0.5 * (cost - cost.min()))
            self._w = w / w.sum()
        return self._w

    @property
    def row(self) -> np.ndarray:
        """Posterior mean (2,) of the tendon's row of ``J_c^-1``."""
        if self.prior_prec is None:
            return self.a_mean
        return self.a_mean + self._posterior_cov() @ (self.weights() @ self.s1)


def inverse_rows_prior(
    A: np.ndarray, gain_range: tuple[float, float], rotation_range: tuple[float, float]
) -> list[np.ndarray | None]:
    """Covariances (2, 2) of the rows of ``J_c^-1`` (nominal ``A`` (2, 2)) when the true
    ``J_c = R(theta) J diag(g)`` with ``g``, ``theta`` uniform in the ranges
    (``BacklashConfig.jc_gain_scale``, ``jc_rotation``), linearised at ``g = 1``, ``theta = 0``;
    None for both when the ranges are empty (``J_c`` known)."""
    sg = (gain_range[1] - gain_range[0]) / np.sqrt(12.0)  # uniform std
    sr = (rotation_range[1] - rotation_range[0]) / np.sqrt(12.0)  # [rad]
    if sg == 0.0 and sr == 0.0:
        return [None, None]
    dR_T = np.array([[0.0, 1.0], [-1.0, 0.0]])  # d R(theta)' / d theta at 0
    covs: list[np.ndarray | None] = []
    for i in range(2):
        dg, dr = -A[i], A[i] @ dR_T  # d a_i / d g_i, d a_i / d theta
        floor = (1e-6 * np.linalg.norm(A[i])) ** 2 * np.eye(2)  # one range empty: invertible
        covs.append(sg**2 * np.outer(dg, dg) + sr**2 * np.outer(dr, dr) + floor)
    return covs


class CameraPlayTracker:
    """Camera translation x-y in F_c0 from the relative ChArUco fits + the tendons' play.

    ChArUco gives the motion since the first detection (accurate, on ChArUco frames); the tendon
    filters (:class:`RegressedPlayFilter`) give the initial offset the board cannot see, ``J_c``
    (from the board's motion against the tendons') and the motion between board frames.
    """

    def __init__(
        self,
        kin: Kinematics,
        width_range: tuple[np.ndarray, np.ndarray],
        meas_std_mm: float,
        jc_ranges: tuple[tuple[float, float], tuple[float, float]] | None = None,
    ) -> None:
        """``width_range``: (low, high) tendon widths (2,) [mm]; ``jc_ranges``: the ranges of the
        true ``J_c``'s gains [-] and rotation [rad] around the nominal one (prior knowledge,
        ``BacklashConfig``); None: ``J_c`` is exact."""
        A = np.asarray(kin.J_c_inv, dtype=float)  # (2, 2) camera x-y -> tendons (nominal)
        gains, rotation = ((1.0, 1.0), (0.0, 0.0)) if jc_ranges is None else jc_ranges
        covs = inverse_rows_prior(A, gains, rotation)
        self.J_nom = np.asarray(kin.J_c[:2], dtype=float)  # (2, 2)
        self._fixed = covs[0] is None  # J_c known: the nominal one throughout
        lo, hi = (np.asarray(w, dtype=float) for w in width_range)  # (2,) tendon widths
        self.filters = [
            RegressedPlayFilter(
                (lo[i], hi[i]), meas_std_mm * float(np.linalg.norm(A[i])), A[i], covs[i]
            )
            for i in range(2)
        ]
        self.J_inv_nom = A
        self.reset(np.zeros(2))

    def reset(self, cam_cmd: np.ndarray) -> None:
        u = self.J_inv_nom @ np.asarray(cam_cmd, dtype=float)
        for f, ui in zip(self.filters, u, strict=True):
            f.reset(float(ui))
        self.anchored = False
        self._rel = np.zeros(2)  # [mm] last measured motion since the anchor
        self._y_at_rel = self._tendons()  # (2,) tendon estimate at that measurement
        self._J = self.J_nom.copy()  # (2, 2) estimated tendons -> camera x-y
        self._at_rel: np.ndarray | None = None  # anchor + _rel, until the next update

    def _tendons(self) -> np.ndarray:
        return np.array([f.estimate for f in self.filters])

    def predict(self, cam_cmd: np.ndarray) -> None:
        u = self.J_inv_nom @ np.asarray(cam_cmd, dtype=float)
        for f, ui in zip(self.filters, u, strict=True):
            f.predict(float(ui))

    def update(self, rel_mm: np.ndarray) -> None:
        """Measured camera motion (2,) [mm] since the first board detection (the anchor)."""
        if not self.anchored:
            for f in self.filters:
                f.y0 = f.y.copy()  # hypotheses' tendon position at the anchor
            self.anchored = True
        for f in self.filters:
            f.update_rel(rel_mm)
        self._rel = np.array(rel_mm, dtype=float)
        self._y_at_rel = self._tendons()
        if not self._fixed:
            self._J = _inv2(np.array([f.row for f in self.filters]))
        self._at_rel = None

    @property
    def jacobian(self) -> np.ndarray:
        """Estimated x-y block (2, 2) of ``J_c`` (tendons -> camera)."""
        return self._J.copy()

    @property
    def anchor(self) -> np.ndarray:
        """Estimated camera x-y (2,) [mm] in F_c0 at the first board detection."""
        return self._J @ np.array([f.initial for f in self.filters])

    @property
    def camera(self) -> np.ndarray:
        """Estimated camera x-y (2,) [mm] in F_c0 (commanded zero)."""
        between = self._J @ (self._tendons() - self._y_at_rel)  # motion since the last board fit
        if self._at_rel is None:  # it changes with update only (the camera is read every frame)
            self._at_rel = self.anchor + self._rel
        return self._at_rel + between


class BoardSchedule:
    """Which frames get a board fit: ``every`` frames after the last one, every frame until the
    first pose, and when the commanded camera moved ``motion`` [mm] (either axis; 0 or None:
    never) since the last fit: a moving camera is fitted on its motion, a still one on the
    period."""

    def __init__(self, every: int, motion: float | None) -> None:
        self.every = every
        self.motion = motion or 0.0  # None (no robot default applied): the period only
        self.last_frame = 0
        self.last_cmd: np.ndarray | None = None  # commanded camera (2,) [mm] at the last fit

    def due(self, frame: int, cam_cmd: np.ndarray, has_pose: bool) -> bool:
        """A fit on ``frame`` (recorded as the last one when due)."""
        go = frame - self.last_frame >= self.every or not has_pose
        if not go and self.motion > 0 and self.last_cmd is not None:
            d = cam_cmd - self.last_cmd
            go = abs(float(d[0])) >= self.motion or abs(float(d[1])) >= self.motion
        if go:
            self.last_frame, self.last_cmd = frame, np.array(cam_cmd, dtype=float)
        return go
