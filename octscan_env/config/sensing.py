"""Sensing configuration: model-mode noise, camera rendering, B-scan synthesis, vision pipeline."""

from __future__ import annotations

import importlib.util
import math
from dataclasses import dataclass, field
from typing import ClassVar

import cv2

from octscan_env.config.base import check_types, require

# qpsolvers name -> the module that provides it (checked without importing qpsolvers, which
# imports every backend it finds, jax included: seconds at start-up)
QP_SOLVER_MODULES: dict[str, str] = {
    "daqp": "daqp",
    "proxqp": "proxsuite",
    "quadprog": "quadprog",
    "osqp": "osqp",
    "clarabel": "clarabel",
    "cvxopt": "cvxopt",
    "ecos": "ecos",
    "highs": "highspy",
    "piqp": "piqp",
    "scs": "scs",
}


def solver_available(name: str) -> bool:
    """Whether QP solver ``name`` (a qpsolvers name) is known and its module installed."""
    module = QP_SOLVER_MODULES.get(name)
    return module is not None and importlib.util.find_spec(module) is not None


@dataclass(frozen=True)
class PerceptionConfig:
    """Model-mode perception: true state plus calibrated noise."""

    # [px] std of the probe image position; None: the robot default (0 ideal, 1 backlash)
    pixel_noise: float | None = None
    dropout_prob: float = 0.0  # [-] probability that a marker detection is missed (estimate held)
    # [rad, rad, mm, mm, mm] std on the q estimate; None: the robot default (0 ideal,
    # (0.005, 0.005, 0.05, 0.12, 0.12) backlash: marker-based instrument joints, board camera)
    q_noise: tuple[float, float, float, float, float] | None = None
    # camera translation in the estimate: "true"; "board" (true plus the q_noise of q[3:5], also in
    # probe_px: the vision pipeline's ChArUco estimate fused with the camera play); "commanded"
    # (encoders through the nominal J_c, blind to the camera tendons' play); None: the robot
    # default ("true" ideal, "board" backlash)
    camera_estimate: str | None = None
    psi_deg: float = 0.0  # [deg] cone of the random disturbance on the normal m
    psi_convention: str = "full"  # "full": psi is the full aperture; "half": psi is the half-angle
    psi_sampling: str = (
        "cap"  # "cap": uniform over the cone's solid angle; "angle": tilt angle uniform
    )
    contact_flip_prob: float = 0.0  # [-] probability of a wrong contact state
    gap_noise: float = 0.0  # [mm] std of the OCT gap estimate (observation ``oct_gap``)

    # documented interval of every number (element-wise for tuples), checked by check_types
    RANGES: ClassVar[dict[str, str]] = {
        "pixel_noise": "[0, 100] px",
        "dropout_prob": "[0, 1)",
        "q_noise": "[0, 10] rad or mm",
        "psi_deg": "[0, 360) deg",
        "contact_flip_prob": "[0, 1)",
        "gap_noise": "[0, 100] mm",
    }

    def __post_init__(self) -> None:
        check_types(self)
        require(
            self.camera_estimate in ("true", "board", "commanded", None),
            "PerceptionConfig.camera_estimate must be 'true', 'board' or 'commanded', got "
            f"{self.camera_estimate!r}",
        )
        require(
            self.q_noise is None or all(v >= 0 for v in self.q_noise),
            "q_noise must be 5 values >= 0",
        )
        require(
            self.psi_convention in ("full", "half"),
            f"PerceptionConfig.psi_convention must be 'full' or 'half', got {self.psi_convention!r}",
        )
        require(
            self.psi_sampling in ("cap", "angle"),
            f"PerceptionConfig.psi_sampling must be 'cap' or 'angle', got {self.psi_sampling!r}",
        )
        limit = 360.0 if self.psi_convention == "full" else 180.0
        require(
            0 <= self.psi_deg < limit,
            f"PerceptionConfig.psi_deg must be in [0, {limit}) for the {self.psi_convention} "
            f"convention, got {self.psi_deg}",
        )

    @property
    def half_angle(self) -> float:
        """Half-angle of the disturbance cone [rad]."""
        h = self.psi_deg / 2 if self.psi_convention == "full" else self.psi_deg
        return math.radians(h)


@dataclass(frozen=True)
class RenderConfig:
    """Appearance of the rendered endoscopic view."""

    board_squares: tuple[int, int] = (16, 12)  # ChArUco squares (x, y)
    square_mm: float = 10.0  # [mm] chessboard square side
    marker_mm: float = 7.0  # [mm] ArUco marker side
    dictionary: str = "DICT_4X4_250"  # cv2.aruco predefined dictionary
    texture_px_per_mm: float = 6.0  # [px/mm] texture resolution (image scale is ~4-9 px/mm)
    margin_mm: float = 80.0  # [mm] tissue-coloured margin around the board in the texture
    tissue_grey: int = 150  # grey level of the bare tissue around the board
    # [-] RGB gain of the light; white by default (the paper's board), a warm tint such as
    # (1.0, 0.86, 0.8) costs ~0.8 ms per frame (three-channel merge)
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    light_exponent: float = 2.0  # [-] k of the cos^k vignetting of the tip light
    light_ref_mm: float = 70.0  # [mm] distance at which a frontal surface is fully lit
    ambient: float = 0.06  # [-] floor of the lighting factor
    grid: tuple[int, int] = (60, 48)  # coarse grid (w, h) for lighting and cylinder ray casting
    instrument_radius: float | None = None  # [mm] drawn radius of the instrument; None = sheath
    sheath_rgb: tuple[int, int, int] = (200, 200, 210)
    marker_rgb: tuple[tuple[int, int, int], tuple[int, int, int]] = ((20, 210, 40), (30, 60, 235))
    marker_length: float = 1.5  # [mm] axial length of each marker band
    marker_radius: float = 0.75  # [mm] radius of the marker bands (slightly above the sheath)
    tip_cap: float = 1.0  # [mm] sheath length beyond the imaging window (tip marker centred on it)
    near_mm: float = 3.0  # [mm] near clipping distance
    # specular spots on the tissue (fixed in the image: the light moves with the camera)
    n_specular: int = 0
    specular_radius: float = 6.0  # [px]
    noise_std: float = 0.0  # [grey levels] additive sensor noise

    # documented interval of every number (element-wise for tuples), checked by check_types
    RANGES: ClassVar[dict[str, str]] = {
        "board_squares": "[3, 100]",
        "square_mm": "(0, 100] mm",
        "marker_mm": "(0, 100] mm",
        "texture_px_per_mm": "(0, 50] px/mm",
        "margin_mm": "[0, 500] mm",
        "tissue_grey": "[0, 255]",
        "tint": "[0, 2]",
        "light_exponent": "[0, 20]",
        "light_ref_mm": "(0, 1000] mm",
        "ambient": "[0, 1)",
        "grid": "[4, 512]",
        "instrument_radius": "(0, 10] mm",
        "sheath_rgb": "[0, 255]",
        "marker_rgb": "[0, 255]",
        "marker_length": "(0, 20] mm",
        "marker_radius": "(0, 10] mm",
        "tip_cap": "(0, 50] mm",
        "near_mm": "(0, 100] mm",
        "n_specular": "[0, 100]",
        "specular_radius": "(0, 100] px",
        "noise_std": "[0, 100] grey levels",
    }

    def __post_init__(self) -> None:
        check_types(self)
        sx, sy = self.board_squares
        require(sx >= 3 and sy >= 3, f"board_squares must be >= 3 each, got {self.board_squares}")
        require(
            0 < self.marker_mm < self.square_mm,
            f"RenderConfig: need 0 < marker_mm < square_mm, got {self.marker_mm}, {self.square_mm}",
        )
        require(
            hasattr(cv2.aruco, self.dictionary),
            f"RenderConfig.dictionary: unknown ArUco dictionary {self.dictionary!r}",
        )
        n_ids = len(
            cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary)).bytesList
        )
        need = (sx * sy) // 2  # a ChArUco board has a marker in every other square
        require(
            need <= n_ids,
            f"RenderConfig: board_squares {self.board_squares} need {need} ArUco ids, and "
            f"{self.dictionary} has {n_ids}: use fewer squares or a larger dictionary (e.g. "
            "DICT_4X4_1000)",
        )
        require(self.tip_cap >= self.marker_length / 2, "tip_cap must cover half the tip marker")
        require(
            all(0 <= g <= 2 for g in self.tint), f"tint gains must be in [0, 2], got {self.tint}"
        )


@dataclass(frozen=True)
class Occluder:
    """A dark blob (blood, smoke, a fold) covering a disc of the image during some frames."""

    center: tuple[float, float]  # [px]
    radius: float  # [px]
    start: int  # first frame index covered
    frames: int  # number of frames covered

    # documented interval of every number (element-wise for tuples), checked by check_types
    RANGES: ClassVar[dict[str, str]] = {
        "center": "[-1e4, 1e4] px",
        "radius": "(0, 1e4] px",
        "start": "[0, 1e9] frames",
        "frames": "[0, 1e9] frames",
    }

    def __post_init__(self) -> None:
        check_types(self)
        check_types(self)
        require(
            self.radius > 0 and self.frames >= 0 and self.start >= 0,
            "occluder radius must be > 0 px, start and frames >= 0",
        )

    def active(self, frame: int) -> bool:
        return self.start <= frame < self.start + self.frames


@dataclass(frozen=True)
class BScanConfig:
    """Size, optics, noise and processing thresholds of the synthetic B-scan."""

    rows: int = 80  # [px] depth samples: h_s + h_m + 70 -> 3.5 mm outside the sheath (paper §VI)
    n_alines: int = 96  # [px] A-lines (columns) over 360 deg
    pixel_size: float = 0.05  # [mm/px] axial sampling
    h_s: int = 6  # [px] sheath band
    h_m: int = 4  # [px] marker band
    mu_t: float = 3.0  # [1/mm] attenuation (Beer-Lambert, applied on the round trip)
    dynamic_range_db: float = 40.0  # [dB] mapped to 0..255
    signal_db: float = 0.0  # [dB] tissue surface reflectivity (0 dB = full scale)
    noise_floor_db: float = -32.0  # [dB] mean background (speckle-like, exponential)
    additive_std: float = 6.0  # [grey levels] Gaussian noise after compression
    salt_prob: float = 5e-4  # [-] probability of an isolated saturated pixel
    cluster_rate: float = 1.0  # [-] mean number of small bright clusters per image (Poisson)
    cluster_size: int = 2  # [px] side of a cluster (its area, 4 px, is below min_area)
    threshold: int = 110  # [grey] binarisation threshold
    min_neighbours: int = 2  # [-] a white pixel with fewer white 8-neighbours is noise
    min_area: int = 12  # [px] connected groups smaller than this are noise
    contact_px: int = 0  # [px] h_i <= h_s + h_m + contact_px counts as contact

    # documented interval of every number (element-wise for tuples), checked by check_types
    RANGES: ClassVar[dict[str, str]] = {
        "rows": "[36, 1024] px",
        "n_alines": "[36, 4096] px",
        "pixel_size": "(0, 1] mm/px",
        "h_s": "[1, 1000] px",
        "h_m": "[0, 1000] px",
        "mu_t": "[0, 100] 1/mm",
        "dynamic_range_db": "(0, 200] dB",
        "signal_db": "[-200, 200] dB",
        "noise_floor_db": "[-200, 200] dB",
        "additive_std": "[0, 255] grey levels",
        "salt_prob": "[0, 0.05)",
        "cluster_rate": "[0, 100]",
        "cluster_size": "[1, 100] px",
        "threshold": "(0, 255) grey",
        "min_neighbours": "[0, 8]",
        "min_area": "[1, 1e6] px",
        "contact_px": "[0, 1000] px",
    }

    def __post_init__(self) -> None:
        check_types(self)
        require(
            self.h_s + self.h_m < self.rows - 2,
            f"BScanConfig: the sheath and marker bands (h_s={self.h_s}, h_m={self.h_m}) must leave "
            f"rows for tissue (rows={self.rows})",
        )
        require(
            self.noise_floor_db < self.signal_db,
            f"BScanConfig.noise_floor_db ({self.noise_floor_db}) must be below signal_db "
            f"({self.signal_db})",
        )

    @property
    def band(self) -> int:
        """h_s + h_m: first row outside the sheath and marker bands."""
        return self.h_s + self.h_m

    def range_rows(self, range_mm: float) -> int:
        """Last row (inclusive) imaging a gap within ``range_mm`` of the sheath."""
        return self.band + math.floor(range_mm / self.pixel_size + 1e-9)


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
    # [mm] a ChArUco frame also when the commanded camera moved this far (either axis) since the
    # last one (0: the period only; None: the robot default, 4 mm with backlash, 0 ideal): the
    # camera's play and J_c error are measured while it moves (camera_play.CameraPlayTracker).
    # Measured on OCTScanBacklashVision-v0 random scenes (QP servo, gated, benchmarks/
    # scene_sweep.py, 2026-12-15): held-out 10000-10099 median coverage 0.967 -> 0.986 with the
    # regressed-J_c tracker (selection on 9000-9099 / 30000-30099 in robots.BacklashRobot); on
    # the default scene about 25 board fits per 300 steps instead of 15, closed loop 671 -> 657
    # steps/s (median of 3 alternated runs, one core)
    charuco_motion: float | None = None
    charuco_window: int = 11  # [px] single adaptive-threshold window of the ArUco detector (speed)
    # [ChArUco frames] period of the full marker detection (camera_fit="translation"); on the
    # other ChArUco frames the corners of the last full detection are tracked: predicted from the
    # board pose and the camera estimate, refined by cornerSubPix, a full detection again when
    # they disagree with the prediction (1: the full detection on every ChArUco frame)
    charuco_full_every: int = 5
    camera_source: str = "charuco"  # camera translation for probe_px: "charuco" | "command"
    # "pnp": a full solvePnP at every ChArUco frame (paper §VI-C); "translation": the first pose's
    # rotation is kept (the camera only translates) and only the 3 translation unknowns are fitted
    camera_fit: str = "translation"
    # camera translation through the tendons' play (perception.camera_play.CameraPlayTracker): the
    # board sees the motion since the first frame; the play filter gives the initial offset
    camera_play: bool = True
    camera_meas_std: float = 0.05  # [mm] accuracy of the board's camera translation
    # q_ins estimator: "ekf" (perception.estimator.InstrumentEKF: commanded motion through the
    # play + markers + contact) or "registration" (the paper's eq 21, reg_* fields). Measured with
    # the QP servo, OCTScanBacklashVision-v0 gated, 20 seeds from 10000 (python -m
    # baselines.experiment), probe_from_marker=False: ekf 2.65 px mean image error / coverage
    # 0.969; registration 4.45 / 0.889; ekf with camera_play=False 5.81 / 0.667, with
    # camera_fit="pnp" 3.53 / 0.896, ekf_play_update=False 2.55 / 0.963 (median episode max 17.7
    # vs 14.6 px); before (registration, pnp, no play) 8.87 / 0.609. probe_from_marker=True
    # (default): 2.22 / 0.970
    estimator: str = "ekf"
    ekf_meas_std: float = 1.0  # [px] marker pixel noise of the EKF
    ekf_process_std: tuple[float, float, float] = (0.005, 0.005, 0.05)  # [rad, rad, mm] per step
    ekf_contact_std: float = 0.5  # [mm] tip-on-axis-surface pseudo-measurement in contact
    ekf_play_update: bool = True  # soft bound |q_true - q_cmd| <= w_max / 2 every frame
    # probe_px from the tracked tip marker's pixel at the estimated depth (True) or from the
    # estimated joints through the nominal model (False: off by the model errors)
    probe_from_marker: bool = True
    # [mm] in contact, the depth is the tip ray's intersection with the estimated axis surface
    # when within this of the model depth (0: always the model depth)
    contact_depth_gate: float = 3.0
    # with tissue in OCT range but no contact (state II), the measured B-scan gap places the probe
    # axis gap + r_sheath outside the estimated tissue: the same depth (and EKF pseudo-
    # measurement) as in contact, offset by the gap (False: the model depth, as before)
    gap_depth: bool = True
    image_size: tuple[int, int] = (144, 180)  # [px] (height, width) of the camera observation
    # the camera image in the observation (key "camera"); False: the features and the B-scan only,
    # for policies that read the pipeline's features (the QP servo): the frame's observation-size
    # render is skipped (the pipeline renders its own windows and ChArUco frames either way, so
    # features, trajectories and render() are unchanged); measured 1.17x (plane) and 1.14x
    # (cylinder) closed-loop steps per CPU-second, alternated in one process
    image_observation: bool = True
    occluders: tuple[Occluder, ...] = ()

    # documented interval of every number (element-wise for tuples), checked by check_types
    RANGES: ClassVar[dict[str, str]] = {
        "hsv_low": "[0, 255]",
        "hsv_high": "[0, 255]",
        "min_marker_area": "[1, 1e6] px",
        "roi_half": "[8, 1024] px",
        "gate_px": "(0, 1e4] px",
        "reinit_after": "[1, 1e6] frames",
        "kf_meas_std": "(0, 1000] px",
        "kf_accel_var": "(0, 1e4] px^2",
        "reg_iterations": "[1, 100]",
        "reg_box": "(0, 100] rad or mm",
        "reg_prior": "[0, 1e6] px^2/unit^2",
        "reg_encoder": "[0, 1e6] px^2/unit^2",
        "charuco_every": "[1, 1e6] frames",
        "charuco_motion": "[0, 1e3] mm",
        "charuco_window": "[3, 255] px",
        "charuco_full_every": "[1, 1e6] ChArUco frames",
        "camera_meas_std": "(0, 100] mm",
        "ekf_meas_std": "(0, 1000] px",
        "ekf_process_std": "(0, 10] rad or mm",
        "ekf_contact_std": "(0, 100] mm",
        "contact_depth_gate": "[0, 100] mm",
        "image_size": "[36, 2048] px",
    }

    def __post_init__(self) -> None:
        check_types(self)
        require(self.reinit_after >= 1, "reinit_after must be >= 1 frame")
        for k, (lo, hi) in enumerate(zip(self.hsv_low, self.hsv_high, strict=True)):
            require(
                all(a <= b for a, b in zip(lo, hi, strict=True)),
                f"VisionConfig: marker {k}'s hsv_low {lo} must be <= hsv_high {hi} in every "
                "channel (cv2.inRange would find nothing)",
            )
        require(
            self.kf_meas_std > 0 and self.kf_accel_var > 0, "Kalman noise parameters must be > 0"
        )
        require(self.reg_iterations >= 1, "reg_iterations must be >= 1")
        require(all(b > 0 for b in self.reg_box), "reg_box must be > 0")
        require(all(w >= 0 for w in self.reg_prior), "reg_prior must be >= 0")
        require(all(w >= 0 for w in self.reg_encoder), "reg_encoder must be >= 0")
        require(
            solver_available(self.reg_solver),
            f"VisionConfig.reg_solver: QP solver {self.reg_solver!r} is not installed (one of "
            f"{sorted(s for s in QP_SOLVER_MODULES if solver_available(s))})",
        )
        require(self.charuco_every >= 1, "charuco_every must be >= 1 frame")
        require(self.charuco_full_every >= 1, "charuco_full_every must be >= 1 ChArUco frame")
        require(
            self.charuco_window >= 3 and self.charuco_window % 2 == 1,
            "charuco_window must be odd and >= 3",
        )
        require(
            self.camera_source in ("charuco", "command"),
            "camera_source must be 'charuco' or 'command'",
        )
        require(
            self.estimator in ("ekf", "registration"), "estimator must be 'ekf' or 'registration'"
        )
        require(
            self.ekf_meas_std > 0 and self.ekf_contact_std > 0 and self.camera_meas_std > 0,
            "EKF and camera noise parameters must be > 0",
        )
        require(
            self.camera_fit in ("pnp", "translation"),
            "camera_fit must be 'pnp' or 'translation'",
        )
        require(
            36 <= self.image_size[0] <= 2048 and 36 <= self.image_size[1] <= 2048,
            f"image_size must be within (36..2048, 36..2048) (height, width), got {self.image_size}",
        )
