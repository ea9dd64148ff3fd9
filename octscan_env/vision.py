"""Vision-mode perception (paper §VI): features computed only from rendered images.

Pipeline per frame: render the endoscopic view and the B-scan from the true state; segment the
two probe markers by colour (HSV ``inRange`` + moments); one constant-velocity Kalman filter per
marker (filterpy), whose prediction is driven by the commanded motion through the nominal model
and carries the estimate through missed detections; register the instrument model to the filtered
markers with the QP of eqs 21-22 (daqp, box-bounded, a few Gauss-Newton steps) accumulated into
the estimated ``q_ins``; ChArUco detection + ``solvePnP`` every ``charuco_every`` frames for the
board pose -> surface normal ``m`` and camera translation (propagated by the commanded camera
motion in between); contact state from the B-scan (§VI-B).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
import qpsolvers
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from octscan_env.bscan import BScanConfig, BScanSimulator, ContactDetection, detect_contact
from octscan_env.camera import CameraRenderer, Occluder, RenderConfig, instrument_axis_ck
from octscan_env.config import EnvConfig, SurfaceConfig, _check
from octscan_env.kinematics import Kinematics
from octscan_env.oct import ContactState
from octscan_env.perception import Features
from octscan_env.simulator import SimState, STRASSimulator
from octscan_env.task import PathTask
from octscan_env.tissue import Cylinder, Plane, make_surface

MARKER_NAMES = ("bend_end", "tip")


@dataclass(frozen=True)
class VisionConfig:
    """Parameters of the vision pipeline."""

    render: RenderConfig = field(default_factory=RenderConfig)
    bscan: BScanConfig = field(default_factory=BScanConfig)
    # HSV (OpenCV: H in [0, 180)) ranges of the two markers: bend end (green), tip (blue)
    hsv_low: tuple[tuple[int, int, int], tuple[int, int, int]] = ((45, 120, 60), (105, 120, 60))
    hsv_high: tuple[tuple[int, int, int], tuple[int, int, int]] = ((80, 255, 255), (130, 255, 255))
    min_marker_area: int = 6  # [px] smaller blobs are not a detection
    roi_half: int = 30  # [px] half side of the search window around the Kalman prediction
    gate_px: float = 25.0  # [px] detections farther than this from the prediction are rejected
    reinit_after: int = (
        15  # [frames] without an accepted detection before searching the whole frame
    )
    kf_meas_std: float = 0.5  # [px] Kalman measurement noise
    kf_accel_var: float = 0.05  # [px^2] Kalman process noise (residual motion beyond the model)
    reg_iterations: int = 3  # Gauss-Newton steps of the registration QP per frame
    reg_box: tuple[float, float, float] = (0.3, 0.3, 3.0)  # [rad, rad, mm] |dq_ins| bound per step
    reg_prior: tuple[float, float, float] = (
        0.0,
        0.0,
        0.0,
    )  # [px^2/unit^2] pull toward the prediction
    # [px^2/unit^2] weak pull toward the encoder (commanded) joints. Eq 21 alone leaves near-null
    # directions (d, and beta when the probe is seen end-on): with model errors and backlash the
    # estimate drifted there by up to 1 rad / 38 mm and dragged the Kalman prediction with it.
    # Measured with the QP servo, 4 episodes of OCTScanBacklashVision-v0: (0, 0, 2) 29.7 px mean
    # image error, (100, 100, 2) 13.7, (300, 300, 5) 12.2; OCTScanVision-v0: (0, 0, 0) 0.48 / 2.50 px
    # mean / max, (300, 300, 5) 0.38 / 0.85. Set (0, 0, 0) for the paper's pure registration.
    reg_encoder: tuple[float, float, float] = (300.0, 300.0, 5.0)
    reg_solver: str = "daqp"
    charuco_every: int = 20  # [frames] ChArUco pose estimation period (1: every frame)
    charuco_window: int = 11  # [px] single adaptive-threshold window of the ArUco detector (speed)
    camera_source: str = "charuco"  # camera translation for probe_px: "charuco" | "command"
    occluders: tuple[Occluder, ...] = ()

    def __post_init__(self) -> None:
        _check(self.min_marker_area >= 1, "min_marker_area must be >= 1 px")
        _check(self.roi_half >= 8, "roi_half must be >= 8 px")
        _check(self.gate_px > 0, "gate_px must be > 0 px")
        _check(self.reinit_after >= 1, "reinit_after must be >= 1 frame")
        _check(
            self.kf_meas_std > 0 and self.kf_accel_var > 0, "Kalman noise parameters must be > 0"
        )
        _check(self.reg_iterations >= 1, "reg_iterations must be >= 1")
        _check(all(b > 0 for b in self.reg_box), "reg_box must be > 0")
        _check(all(w >= 0 for w in self.reg_prior), "reg_prior must be >= 0")
        _check(all(w >= 0 for w in self.reg_encoder), "reg_encoder must be >= 0")
        _check(
            self.reg_solver in qpsolvers.available_solvers,
            f"QP solver {self.reg_solver!r} is not available",
        )
        _check(self.charuco_every >= 1, "charuco_every must be >= 1 frame")
        _check(
            self.charuco_window >= 3 and self.charuco_window % 2 == 1,
            "charuco_window must be odd and >= 3",
        )
        _check(
            self.camera_source in ("charuco", "command"),
            "camera_source must be 'charuco' or 'command'",
        )


# --------------------------------------------------------------------------- markers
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


# --------------------------------------------------------------------------- registration
def marker_points(kin: Kinematics, q_ins: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Marker positions (2, 3) in F_ck and their Jacobians (2, 3, 3) w.r.t. q_ins."""
    pose = kin.instrument_pose(q_ins)
    return np.vstack([pose.bend_end, pose.tip]), np.stack([pose.J_bend, pose.J_ins])


def register_markers(
    kin: Kinematics,
    q_prior: np.ndarray,
    markers_px: np.ndarray,
    box: np.ndarray,
    prior_weight: np.ndarray,
    iterations: int = 3,
    solver: str = "daqp",
    q_encoder: np.ndarray | None = None,
    encoder_weight: np.ndarray | None = None,
) -> tuple[np.ndarray, float]:
    """Eqs 21-22: Gauss-Newton on ``min ||H(t + J dq) - p||^2`` (a box-bounded QP per step).

    ``markers_px`` (2, 2): filtered pixels of the bend-end and tip markers. The box is on the
    total change from ``q_prior`` (keeps the estimate on its own (alpha, beta) branch).
    ``encoder_weight`` adds a soft pull toward the encoder joints ``q_encoder``.
    Returns the estimate (3,) and the final RMS pixel residual.
    """
    q = np.array(q_prior, dtype=float)
    W = np.diag(prior_weight)
    We = np.diag(encoder_weight) if encoder_weight is not None and q_encoder is not None else None
    rms = np.inf
    for _ in range(iterations):
        pts, jacs = marker_points(kin, q)
        A = np.vstack(
            [kin.interaction_matrix(p) @ J for p, J in zip(pts, jacs, strict=True)]
        )  # (4, 3) H_reg J_reg
        r = (kin.project(pts) - markers_px).ravel()  # (4,) H_reg t_reg - p_reg
        M = A.T @ A + W + 1e-9 * np.eye(3)  # M_reg (+ optional prior)
        c = A.T @ r + W @ (q - q_prior)  # c_reg
        if We is not None:
            M = M + We
            c = c + We @ (q - q_encoder)
        lb = (q_prior - box) - q
        ub = (q_prior + box) - q
        dq = qpsolvers.solve_qp(M, c, lb=lb, ub=ub, solver=solver)
        if dq is None:
            break
        q = q + dq
        if np.max(np.abs(dq)) < 1e-3:  # converged: the next Gauss-Newton step would be O(dq^2)
            break
    pts, _ = marker_points(kin, q)
    rms = float(np.sqrt(np.mean((kin.project(pts) - markers_px) ** 2)))
    return q, rms


# --------------------------------------------------------------------------- ChArUco
@dataclass
class BoardPose:
    """Board pose in the current camera frame: X_ck = R X_board + t."""

    R: np.ndarray  # (3, 3)
    t: np.ndarray  # (3,) [mm]
    n_corners: int
    reprojection_px: float


class BoardEstimator:
    """ChArUco detection (``cv2.aruco.CharucoDetector``) + ``solvePnP`` on the known board geometry."""

    def __init__(self, renderer: CameraRenderer, window: int = 11) -> None:
        self.renderer = renderer
        self.window = window
        self.detector = self._make_detector()
        self.obj = renderer.object_points().astype(
            np.float64
        )  # (N, 3) board frame (wrapped on the surface)
        self.planar = isinstance(renderer.surface, Plane)
        self.K = renderer.K.astype(np.float64)
        self.last_corners: np.ndarray | None = None

    def _make_detector(self) -> cv2.aruco.CharucoDetector:
        params = cv2.aruco.DetectorParameters()
        # one threshold scale instead of three: the rendered board has a known, moderate scale
        params.adaptiveThreshWinSizeMin = self.window
        params.adaptiveThreshWinSizeMax = self.window
        return cv2.aruco.CharucoDetector(self.renderer.board, cv2.aruco.CharucoParameters(), params)

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state.pop("detector")  # OpenCV objects do not pickle; rebuilt on load
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self.detector = self._make_detector()

    def estimate(self, img_rgb: np.ndarray, guess: BoardPose | None = None) -> BoardPose | None:
        grey = cv2.cvtColor(img_rgb, cv2.COLOR_RGB2GRAY)
        corners, ids, _, _ = self.detector.detectBoard(grey)
        if ids is None or len(ids) < 6:
            self.last_corners = None
            return None
        ids = ids.ravel()
        img_pts = corners.reshape(-1, 2).astype(np.float64)
        obj = self.obj[ids]
        self.last_corners = img_pts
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

    def surface_c0(
        self, pose: BoardPose, camera_t: np.ndarray, offset: float = 0.0
    ) -> Plane | Cylinder:
        """The tissue surface in F_c0 as estimated from the board pose and camera translation.

        ``offset`` [mm] > 0 gives the parallel surface that far outside the tissue (e.g. the probe
        axis when the sheath touches it); its normals equal the tissue's at the foot points.
        """
        r = self.renderer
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


# --------------------------------------------------------------------------- perception
class VisionPerception:
    """Same interface as :class:`~octscan_env.perception.ModelPerception`, features from images only.

    ``observe(state, true_normal, rng)`` renders the camera frame and the B-scan from the true
    state (noise from ``rng`` only), runs the pipeline and returns :class:`Features`. The true
    normal is ignored. ``q[3:5]`` (camera) is the commanded one (tendon commands); ``q_ins`` comes
    from the marker registration.
    """

    def __init__(
        self,
        env_cfg: EnvConfig,
        sim: STRASSimulator,
        task: PathTask,
        config: VisionConfig | None = None,
        board_center: np.ndarray | None = None,
    ) -> None:
        self.cfg = config or VisionConfig()
        self.env_cfg = env_cfg
        self.sim = sim
        self.kin = sim.kin  # nominal model (what the pipeline knows)
        self.task = task  # the desired path as drawn on the first image (target_px) and its index
        self.target_px = np.asarray(task.target_px, dtype=float)  # (N, 2) [px]
        if board_center is None:
            board_center = task.path.mean(axis=0)  # the board lies centred on the path region
        self.renderer = CameraRenderer(
            env_cfg.camera, env_cfg.surface, env_cfg.robot, self.cfg.render, board_center
        )
        self.bscan = BScanSimulator(self.cfg.bscan, env_cfg.robot.sheath_radius)
        self._r_sheath = env_cfg.robot.sheath_radius  # [mm]
        self.board = BoardEstimator(self.renderer, self.cfg.charuco_window)
        self.trackers = [
            MarkerTracker(self.cfg.kf_meas_std, self.cfg.kf_accel_var) for _ in MARKER_NAMES
        ]
        self._box = np.asarray(self.cfg.reg_box, dtype=float)
        self._prior = np.asarray(self.cfg.reg_prior, dtype=float)
        self._encoder = np.asarray(self.cfg.reg_encoder, dtype=float)
        # may be extended at run time (tests, reports)
        self.occluders: list[Occluder] = list(self.cfg.occluders)
        self.timings: dict[str, float] = {}
        self.reset()

    def reset(self) -> None:
        self.frame = 0
        self.renderer.reset_random_features()
        for t in self.trackers:
            t.reset()
        self.q_ins: np.ndarray | None = None
        self._q_cmd_prev: np.ndarray | None = None
        self.board_pose: BoardPose | None = None
        self._board_t0: np.ndarray | None = None
        self._cam_ref = np.zeros(2)  # commanded camera at the first board detection
        self._cam_est = np.zeros(2)  # [mm] estimated camera translation x-y
        self._cam_cmd_at_est = np.zeros(2)
        self._cam_now = np.zeros(2)
        self.surface_est: Plane | Cylinder | None = None
        # the surface r_sheath outside the tissue: where the drawn targets t_d = P + r m lie
        self.axis_surface_est: Plane | Cylinder | None = None
        self.normal_est = np.array([0.0, 0.0, -1.0])
        self.last_camera: np.ndarray | None = None
        self.last_bscan: np.ndarray | None = None
        self.last_processed: np.ndarray | None = None
        self.last_contact: ContactDetection | None = None
        self.detections: dict[str, Any] = {}

    # ------------------------------------------------------------------ pipeline
    def observe(
        self,
        state: SimState,
        true_normal: np.ndarray,
        rng: np.random.Generator,
        target_index: int | None = None,
    ) -> Features:
        tm = self.timings
        c = self.cfg
        t0 = time.perf_counter()
        # 1. images from the true state
        img = self.renderer.render(
            state.camera,
            instrument_axis_ck(self.sim.true_kin, state),
            state.direction,
            self.occluders,
            self.frame,
            rng,
        )
        t1 = time.perf_counter()
        bscan = self.bscan.render(self.sim.surface, state.tip, state.direction, rng)
        t2 = time.perf_counter()
        contact = detect_contact(bscan, c.bscan, self.env_cfg.oct.range_mm)
        t3 = time.perf_counter()
        # 2. model prediction from the commanded motion
        q_cmd = state.q_cmd
        if self.q_ins is None or self._q_cmd_prev is None:
            q_prior = q_cmd[:3].copy()  # the pipeline starts from the commanded configuration
        else:
            q_prior = self.q_ins + (q_cmd[:3] - self._q_cmd_prev[:3])
        if self.q_ins is None:
            shifts = np.zeros((2, 2))
        else:
            shifts = self.kin.project(marker_points(self.kin, q_prior)[0]) - self.kin.project(
                marker_points(self.kin, self.q_ins)[0]
            )
        # 3. marker tracking
        raw: list[np.ndarray | None] = []
        filtered = np.zeros((2, 2))
        for k, trk in enumerate(self.trackers):
            roi = None
            pred = None
            if trk.initialized:
                pred = trk.predict(shifts[k])
                h = c.roi_half
                roi = (
                    int(pred[0]) - h,
                    int(pred[1]) - h,
                    int(pred[0]) + h + 1,
                    int(pred[1]) + h + 1,
                )
            z, _ = segment_marker(img, c.hsv_low[k], c.hsv_high[k], c.min_marker_area, roi)
            long_lost = trk.misses >= c.reinit_after
            if z is None and pred is not None and not long_lost:
                # missed in the window: search a wider one around the prediction
                h = 3 * c.roi_half
                wide = (
                    int(pred[0]) - h,
                    int(pred[1]) - h,
                    int(pred[0]) + h + 1,
                    int(pred[1]) + h + 1,
                )
                z, _ = segment_marker(img, c.hsv_low[k], c.hsv_high[k], c.min_marker_area, wide)
            elif z is None:  # no track yet, or lost for long: the whole frame
                z, _ = segment_marker(img, c.hsv_low[k], c.hsv_high[k], c.min_marker_area)
            far = z is not None and pred is not None and float(np.hypot(*(z - pred))) > c.gate_px
            if far and not long_lost:
                z = None  # an outlier (another blob): trust the prediction
            if z is None:
                trk.misses += 1
            else:
                if not trk.initialized or far:
                    trk.init(z)  # first sighting, or re-acquisition after the prediction drifted
                else:
                    trk.update(z)
                trk.misses = 0
            raw.append(z)
            filtered[k] = (
                trk.position
                if trk.initialized
                else (self.kin.project(marker_points(self.kin, q_prior)[0])[k])
            )
        t4 = time.perf_counter()
        # 4. registration (eqs 21-22), accumulated into q_ins
        q_ins, rms = register_markers(
            self.kin,
            q_prior,
            filtered,
            self._box,
            self._prior,
            c.reg_iterations,
            c.reg_solver,
            q_encoder=q_cmd[:3],
            encoder_weight=self._encoder,
        )
        self.q_ins = q_ins
        self._q_cmd_prev = q_cmd.copy()
        t5 = time.perf_counter()
        # 5. board pose (every charuco_every frames): normal and camera translation
        cam_cmd = q_cmd[3:5]
        ran_charuco = False
        if self.frame % c.charuco_every == 0 or self.board_pose is None:
            pose = self.board.estimate(img, self.board_pose)
            ran_charuco = True
            if pose is not None:
                if self._board_t0 is None:
                    self._board_t0 = pose.t.copy()
                    self._cam_ref = cam_cmd.copy()
                self.board_pose = pose
                # camera only translates: t_board,k = t_board,0 - (t_ck - t_c0)
                self._cam_est = self._cam_ref + (self._board_t0 - pose.t)[:2]
                self._cam_cmd_at_est = cam_cmd.copy()
                cam3 = np.array([*self._cam_est, 0.0])
                self.surface_est = self.board.surface_c0(pose, cam3)
                self.axis_surface_est = self.board.surface_c0(pose, cam3, self._r_sheath)
        t6 = time.perf_counter()
        cam_est = self._cam_est + (cam_cmd - self._cam_cmd_at_est)  # propagated by the command
        cam = cam_est if c.camera_source == "charuco" else cam_cmd
        self._cam_now = cam_est
        # normal at the current target (back-projected from the image path onto the estimated surface)
        if self.axis_surface_est is not None:
            idx = self.task.index if target_index is None else int(target_index)
            idx = min(max(idx, 0), len(self.target_px) - 1)
            t_d = self.target_points_c0(np.array([idx]))[0]
            self.normal_est = np.asarray(self.axis_surface_est.normal_at(t_d), dtype=float)
        # 6. features
        pose_est = self.kin.instrument_pose(q_ins)
        tip_c0 = pose_est.tip + np.array([cam[0], cam[1], 0.0])
        probe_px = np.array(self.kin.project_point(tip_c0))
        tip_px = filtered[1].copy()
        detected = raw[0] is not None and raw[1] is not None
        q = np.concatenate([q_ins, cam_cmd])
        feats = Features(
            q,
            probe_px,
            tip_px,
            pose_est.direction,
            self.normal_est.copy(),
            ContactState(contact.state),
            detected,
        )
        self.last_camera = img
        self.last_bscan = bscan
        self.last_processed = contact.processed
        self.last_contact = contact
        self.detections = {
            "raw_px": raw,
            "filtered_px": filtered.copy(),
            "registration_rms_px": rms,
            "charuco_ran": ran_charuco,
            "charuco_corners": None
            if self.board.last_corners is None
            else self.board.last_corners.copy(),
            "camera_est": cam_est.copy(),
            "h_i": contact.h_i,
        }
        tm.update(
            render=t1 - t0, bscan=t2 - t1, contact=t3 - t2, tracking=t4 - t3, registration=t5 - t4
        )
        if ran_charuco:
            tm["charuco"] = t6 - t5
        self.frame += 1
        return feats

    def target_points_c0(self, indices: np.ndarray | None = None) -> np.ndarray:
        """Targets t_d (N, 3) [mm] in F_c0: the drawn path pixels back-projected onto the surface
        r_sheath outside the estimated tissue (the probe axis when the sheath touches it)."""
        px = self.target_px if indices is None else self.target_px[indices]
        rays = self.kin.back_project(px)  # (N, 3) from the camera centre at the first frame
        if self.axis_surface_est is None:
            return rays * 70.0
        lam = self.axis_surface_est.intersect_rays(np.zeros_like(rays), rays)
        return rays * np.where(np.isfinite(lam), lam, 70.0)[:, None]

    def reprojected_path(self) -> np.ndarray:
        """Desired path (N, 2) [px] in the current image, re-projected with the estimated camera motion."""
        if self.axis_surface_est is None:
            return self.target_px.copy()
        cam = self._cam_now
        return self.kin.project(self.target_points_c0() - np.array([cam[0], cam[1], 0.0]))
