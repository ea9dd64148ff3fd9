"""Vision-mode perception (paper §VI): features computed only from the camera frame and B-scan.

Pipeline per frame, one function per stage: the model prediction from the commanded motion;
marker tracking (:mod:`~octscan_env.perception.markers`: colour segmentation + a Kalman filter per
marker carrying the estimate through missed detections); the board pose
(:mod:`~octscan_env.perception.board_pose`, ChArUco every ``charuco_every`` frames: a full
``solvePnP`` once, then translation-only fits; the full marker detection every
``charuco_full_every``-th time, the corners tracked in between) -> surface normal ``m`` and
camera translation,
fused with the tendons' play (:class:`~octscan_env.perception.camera_play.CameraPlayTracker`);
``q_ins`` by the EKF of :mod:`~octscan_env.perception.estimator` (commanded motion through the
play, markers, contact) or by the registration of eqs 21-22
(:mod:`~octscan_env.perception.registration`; ``VisionConfig.estimator``); contact from the
B-scan (:mod:`~octscan_env.perception.contact`, §VI-B).

It receives sensor data (:class:`~octscan_env.sensors.readings.ImageReading`), the commanded
joints and the current target index; never the simulator or the task. The camera frame is lazy
(:class:`~octscan_env.sensors.camera_frame.CameraFrame`): the pipeline asks for the marker search
windows only (a small inner window first), for the grey frame at ``CHARUCO_SCALE`` on ChArUco
frames and for the full frame on whole-frame marker searches.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from octscan_env.config import BacklashConfig, VisionConfig
from octscan_env.perception.base import Features
from octscan_env.perception.board_pose import BoardEstimator, BoardPose, instrument_outline
from octscan_env.perception.camera_play import BoardSchedule, CameraPlayTracker
from octscan_env.perception.contact import ContactDetection, detect_contact
from octscan_env.perception.estimator import InstrumentEKF, MarkerModel
from octscan_env.perception.markers import (
    INNER_HALF,
    MARKER_NAMES,
    MarkerTracker,
    search_marker,
    search_window,
)
from octscan_env.perception.rays import ray_depth
from octscan_env.perception.registration import register_markers
from octscan_env.sensors.board import BoardModel
from octscan_env.sensors.camera_frame import CameraFrame
from octscan_env.sensors.readings import ImageReading
from octscan_env.sim.kinematics import Kinematics
from octscan_env.sim.oct import ContactState
from octscan_env.sim.tissue import Plane, Surface

# the ChArUco frames are rendered and detected at this scale of the full resolution. Measured
# (QP servo, OCTScanVision-v0, 3 episodes): 1.0 -> 0.277 px mean image error, camera translation
# 0.011 mm; 0.5 -> 0.301 px, 0.015 mm, at about half the board-pose cost
CHARUCO_SCALE = 0.5


class VisionPerception:
    """Features from images only (same :class:`~octscan_env.perception.base.Perception` protocol
    as :class:`~octscan_env.perception.model.ModelPerception`).

    ``q[3:5]`` (camera) is the commanded one (tendon commands); ``q_ins`` comes from the
    estimator (``VisionConfig.estimator``); ``probe_px`` uses the ChArUco camera estimate
    (``camera_source``).
    """

    def __init__(
        self,
        kin: Kinematics,
        board: BoardModel,
        target_px: np.ndarray,
        config: VisionConfig,
        oct_range_mm: float,
        backlash: BacklashConfig | None = None,
    ) -> None:
        """``backlash``: the ranges of the joints' play widths and of ``J_c``'s errors (prior
        knowledge of the robot, not the episode's draw); None: the ideal robot."""
        self.cfg = config
        self.kin = kin  # nominal model (what the pipeline knows)
        self.target_px = np.asarray(target_px, dtype=float)  # (N, 2) [px] path drawn on frame 0
        self.board = BoardEstimator(board, kin.K, config.charuco_window, config.charuco_full_every)
        self._range_mm = oct_range_mm  # [mm]
        self._r_sheath = kin.robot.sheath_radius  # [mm]
        self.trackers = [
            MarkerTracker(config.kf_meas_std, config.kf_accel_var) for _ in MARKER_NAMES
        ]
        self._box = np.asarray(config.reg_box, dtype=float)
        self._prior = np.asarray(config.reg_prior, dtype=float)
        self._encoder = np.asarray(config.reg_encoder, dtype=float)
        b = backlash or BacklashConfig.ideal()  # no play, J_c exact
        lo, hi = np.array(b.width_low), np.array(b.width_high)  # (5,) play width ranges
        jc = (b.jc_gain_scale, b.jc_rotation)
        self.model = MarkerModel(kin)  # marker pixels / Jacobian / pose, memoised per q_ins
        self.ekf = InstrumentEKF(
            kin,
            (lo[:3], hi[:3]),
            config.ekf_meas_std,
            np.array(config.ekf_process_std),
            config.ekf_contact_std,
            self.model,
        )
        self.camera_play = CameraPlayTracker(kin, (lo[3:], hi[3:]), config.camera_meas_std, jc)
        self.timings: dict[str, float] = {}
        self.reset()

    def reset(self) -> None:
        self.frame = 0
        self.board.reference_ids, self.board.tracked = None, 0
        for t in self.trackers:
            t.reset()
        self.ekf.initialized = False
        self.q_ins: np.ndarray | None = None
        self._q_cmd_prev: np.ndarray | None = None
        self.board_pose: BoardPose | None = None
        self._board_t0: np.ndarray | None = None
        self._cam_ref = np.zeros(2)  # commanded camera at the first board detection
        self._cam_est = np.zeros(2)  # [mm] estimated camera translation x-y
        self._cam_cmd_at_est = np.zeros(2)
        self._cam_now = np.zeros(2)
        self.board_schedule = BoardSchedule(self.cfg.charuco_every, self.cfg.charuco_motion)
        self.surface_est: Surface | None = None
        # the surface r_sheath outside the tissue: where the drawn targets t_d = P + r m lie
        self.axis_surface_est: Surface | None = None
        self.normal_est = np.array([0.0, 0.0, -1.0])
        self._normals: dict[int, np.ndarray] = {}  # normal at target i on axis_surface_est
        self._targets: np.ndarray | None = None  # (N, 3) target_points_c0() on that surface
        self.last_contact: ContactDetection | None = None
        self.detections: dict[str, Any] = {}

    # ------------------------------------------------------------------ pipeline
    def observe(
        self,
        reading: ImageReading,
        q_cmd: np.ndarray,
        target_index: int,
        rng: np.random.Generator,
    ) -> Features:
        """Run the pipeline on one frame (``rng`` unused: the images already carry the noise)."""
        t0 = time.perf_counter()
        frame = reading.frame
        contact = detect_contact(reading.bscan, self.cfg.bscan, self._range_mm)
        t1 = time.perf_counter()
        q_prior, shifts = self._predict(q_cmd)
        raw, filtered = self._track_markers(frame, q_prior, shifts)
        t2 = time.perf_counter()
        ran_charuco = self._board_pose(frame, q_cmd[3:5])
        t3 = time.perf_counter()
        q_ins, rms = self._estimate_q_ins(q_prior, q_cmd, filtered, contact)
        self.q_ins = q_ins
        self._q_cmd_prev = np.array(q_cmd, dtype=float)
        t4 = time.perf_counter()
        feats = self._features(q_ins, q_cmd, target_index, raw, filtered, contact)
        self.last_contact = contact
        self.detections = {
            "raw_px": raw,
            "filtered_px": filtered.copy(),
            "registration_rms_px": rms,
            "charuco_ran": ran_charuco,
            "charuco_corners": None
            if self.board.last_corners is None
            else self.board.last_corners.copy(),
            "camera_est": self._cam_now.copy(),
            "h_i": contact.h_i,
        }
        self.timings.update(contact=t1 - t0, tracking=t2 - t1, registration=t4 - t3)
        if ran_charuco:
            self.timings["charuco"] = t3 - t2
        self.frame += 1
        return feats

    def _predict(self, q_cmd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Prior ``q_ins`` (3,) from the commanded motion, and the model shift (2, 2) of the markers."""
        if self.q_ins is None or self._q_cmd_prev is None:
            q_prior = np.array(q_cmd[:3], dtype=float)  # starts from the commanded configuration
            self.ekf.reset(q_prior)
            self.camera_play.reset(q_cmd[3:5])
            return q_prior, np.zeros((2, 2))
        self.camera_play.predict(q_cmd[3:5])
        if self.cfg.estimator == "ekf":
            self.ekf.predict(q_cmd)  # the commanded increments through the play operator
            q_prior = self.ekf.q
        else:
            q_prior = self.q_ins + (q_cmd[:3] - self._q_cmd_prev[:3])
        shifts = self.model(q_prior)[1] - self.model(self.q_ins)[1]  # (2, 2) [px]
        return q_prior, shifts

    def _estimate_q_ins(
        self,
        q_prior: np.ndarray,
        q_cmd: np.ndarray,
        filtered: np.ndarray,
        contact: ContactDetection,
    ) -> tuple[np.ndarray, float]:
        """``q_ins`` (3,) by the EKF or by the registration of eq 21; RMS marker residual [px]."""
        if self.cfg.estimator == "registration":
            return register_markers(
                self.kin,
                q_prior,
                filtered,
                self._box,
                self._prior,
                self.cfg.reg_iterations,
                self.cfg.reg_solver,
                q_encoder=q_cmd[:3],
                encoder_weight=self._encoder,
            )
        self.ekf.update_markers(filtered, self.cfg.reg_iterations)
        if self.cfg.ekf_play_update:
            self.ekf.update_play(q_cmd)
        gap = self._axis_gap(contact)
        if gap is not None and self.axis_surface_est is not None:
            self.ekf.update_contact(self.axis_surface_est, self._cam_now, gap)
        q = self.ekf.q
        (a, b), (c, d) = self.model(q)[1].tolist()  # (2, 2) [px] model marker pixels
        (fa, fb), (fc, fd) = filtered.tolist()
        sq = (a - fa) ** 2 + (b - fb) ** 2 + (c - fc) ** 2 + (d - fd) ** 2
        return q, math.sqrt(sq / 4.0)  # RMS over the four coordinates

    def _track_markers(
        self, frame: CameraFrame, q_prior: np.ndarray, shifts: np.ndarray
    ) -> tuple[list[np.ndarray | None], np.ndarray]:
        """Raw detections (None when missed) and Kalman-filtered marker pixels (2, 2)."""
        raw: list[np.ndarray | None] = []
        filtered = np.zeros((2, 2))
        preds = [
            trk.predict(shifts[k]) if trk.initialized else None
            for k, trk in enumerate(self.trackers)
        ]
        # one render covers both (inner) windows when they are close
        half = min(self.cfg.roi_half, INNER_HALF)
        frame.prepare_regions([search_window(p, half) for p in preds if p is not None])
        for k, trk in enumerate(self.trackers):
            z = self._track_one(frame, k, trk, preds[k])
            raw.append(z)
            filtered[k] = trk.position if trk.initialized else self.model(q_prior)[1][k]
        return raw, filtered

    def _track_one(
        self, frame: CameraFrame, k: int, trk: MarkerTracker, pred: np.ndarray | None
    ) -> np.ndarray | None:
        """Window search around the prediction, then a wider one, then the whole frame."""
        c = self.cfg
        hsv = (c.hsv_low[k], c.hsv_high[k], c.min_marker_area)
        z = search_marker(frame, pred, c.roi_half, *hsv) if pred is not None else None
        long_lost = trk.misses >= c.reinit_after
        if z is None and pred is not None and not long_lost:
            z = search_marker(frame, pred, 3 * c.roi_half, *hsv)  # missed: a wider window
        elif z is None:  # no track yet, or lost for long: the whole frame
            z = search_marker(frame, None, 0, *hsv)
        far = (
            z is not None
            and pred is not None
            and math.hypot(float(z[0]) - float(pred[0]), float(z[1]) - float(pred[1])) > c.gate_px
        )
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
        return z

    def _board_pose(self, frame: CameraFrame, cam_cmd: np.ndarray) -> bool:
        """On board frames (``BoardSchedule``): board pose -> surface and camera translation."""
        if not self.board_schedule.due(self.frame, cam_cmd, self.board_pose is not None):
            self._cam_now = self._camera_now(cam_cmd)
            return False
        track = self.board_pose is not None and self.cfg.camera_fit == "translation"
        c_pred = np.array([*(self._camera_now(cam_cmd) - self._cam_ref), 0.0])  # since the ref
        outline = None
        if track and self.q_ins is not None:  # where the instrument may hide corners
            r = self.cfg.render
            radius = max(self._r_sheath, r.marker_radius)
            outline = instrument_outline(self.kin, self.q_ins, radius, r.tip_cap, r.near_mm)
        ref = self.board_pose if track else None
        det = self.board.corners(frame.grey(CHARUCO_SCALE), CHARUCO_SCALE, ref, c_pred, outline)
        if det is not None and track:
            guess = np.array([*(self._cam_now - self._cam_ref), 0.0])
            c = self.board.translation(*det, self.board_pose, guess)  # since the reference pose
            self._cam_est = self._cam_ref + c[:2]
            self._cam_cmd_at_est = np.array(cam_cmd, dtype=float)
            self.camera_play.update(c[:2])
            if self.cfg.camera_play:
                self._update_surface(self.board_pose, self.camera_play.anchor)
        elif det is not None:
            pose = self.board.fit_pose(*det, self.board_pose)
            if pose is not None:
                self._set_pose(pose, cam_cmd)
        self._cam_now = self._camera_now(cam_cmd)
        return True

    def _camera_now(self, cam_cmd: np.ndarray) -> np.ndarray:
        """Camera x-y (2,) [mm]: the last board estimate propagated by the command, or through the
        tendons' play."""
        if self.cfg.camera_play and self.camera_play.anchored:
            return self.camera_play.camera
        return self._cam_est + (cam_cmd - self._cam_cmd_at_est)

    def _set_pose(self, pose: BoardPose, cam_cmd: np.ndarray) -> None:
        """A full board pose: camera translation since the first one, and the surface in F_c0."""
        if self._board_t0 is None:
            self._board_t0 = pose.t.copy()
            self._cam_ref = np.array(cam_cmd, dtype=float)
        self.board_pose = pose
        # camera only translates: t_board,k = t_board,0 - (t_ck - t_c0)
        self._cam_est = self._cam_ref + (self._board_t0 - pose.t)[:2]
        self._cam_cmd_at_est = np.array(cam_cmd, dtype=float)
        if self.cfg.camera_fit == "translation" or not self.camera_play.anchored:
            self.camera_play.update(self._cam_est - self._cam_ref)
        self._update_surface(
            pose, self.camera_play.anchor if self.cfg.camera_play else self._cam_est
        )

    def _update_surface(self, pose: BoardPose, cam: np.ndarray) -> None:
        """Tissue and axis surfaces in F_c0 from a board pose seen with the camera at ``cam``."""
        cam3 = np.array([cam[0], cam[1], 0.0])
        self.surface_est = self.board.surface_c0(pose, cam3)
        self.axis_surface_est = self.board.surface_c0(pose, cam3, self._r_sheath)
        self._normals, self._targets = {}, None

    def _features(
        self,
        q_ins: np.ndarray,
        q_cmd: np.ndarray,
        target_index: int,
        raw: list[np.ndarray | None],
        filtered: np.ndarray,
        contact: ContactDetection,
    ) -> Features:
        cam_cmd = q_cmd[3:5]
        cam = self._cam_now if self.cfg.camera_source == "charuco" else cam_cmd
        # normal at the current target (back-projected from the image path onto the estimated surface)
        if self.axis_surface_est is not None:
            idx = min(max(int(target_index), 0), len(self.target_px) - 1)
            if idx not in self._normals:  # per target, until the next surface estimate
                s = self.axis_surface_est  # a plane's normal needs no target point
                if isinstance(s, Plane):
                    t_d = s.point
                else:  # every target at once, once per surface estimate
                    if self._targets is None:
                        self._targets = self.target_points_c0()
                    t_d = self._targets[idx]
                self._normals[idx] = np.asarray(s.normal_at(t_d), dtype=float)
            self.normal_est = self._normals[idx]
        pose_est = self.model(q_ins)[0]
        tip_ck = pose_est.tip
        if self.cfg.probe_from_marker and self.trackers[1].initialized:
            # the tip marker's pixel (direct) at the model's depth (what two markers cannot give)
            cam_k = self.kin.camera
            x = (float(filtered[1, 0]) - cam_k.cx) / cam_k.fx
            y = (float(filtered[1, 1]) - cam_k.cy) / cam_k.fy
            ray = np.array([x, y, 1.0]) / math.sqrt(x * x + y * y + 1.0)  # (3,) unit ray
            tip_ck = ray * (pose_est.tip[2] / ray[2])
            gap = self._axis_gap(contact)
            if gap is not None and self.axis_surface_est is not None:
                # the probe axis lies `gap` outside the axis surface: depth from the board
                lam = self._ray_depth(ray, cam, gap)
                if np.isfinite(lam) and abs(lam * ray[2] - tip_ck[2]) < self.cfg.contact_depth_gate:
                    tip_ck = lam * ray
        tip_c0 = tip_ck + np.array([cam[0], cam[1], 0.0])
        return Features(
            np.concatenate([q_ins, cam_cmd]),
            np.array(self.kin.project_point(tip_c0)),
            filtered[1].copy(),
            pose_est.direction.copy(),  # the pose is memoised: not shared
            self.normal_est.copy(),
            ContactState(contact.state),
            raw[0] is not None and raw[1] is not None,
        )

    def _axis_gap(self, contact: ContactDetection) -> float | None:
        """[mm] how far outside the axis surface the probe axis is, as the B-scan measures it: 0
        in contact, the gap in state II (``gap_depth``), None when unknown."""
        if contact.state == ContactState.CONTACT:
            return 0.0
        if contact.state == ContactState.NEAR and self.cfg.gap_depth and contact.gap_mm is not None:
            return float(contact.gap_mm)
        return None

    def _ray_depth(self, ray: np.ndarray, cam: np.ndarray, gap: float) -> float:
        """Length along the unit ray (3,) from the camera at ``cam`` (2,) [mm] to the surface
        ``gap`` [mm] outside the estimated axis surface (:func:`~octscan_env.perception.rays.ray_depth`)."""
        assert self.axis_surface_est is not None
        return ray_depth(self.axis_surface_est, ray, cam, gap)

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
