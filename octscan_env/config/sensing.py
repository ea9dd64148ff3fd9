"""Sensing configuration: model-mode noise, camera rendering, B-scan synthesis, vision pipeline."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import qpsolvers

from octscan_env.config.base import check_types, require


@dataclass(frozen=True)
class PerceptionConfig:
    """Model-mode perception: true state plus calibrated noise."""

    # [px] std of the probe image position; None: the robot default (0 ideal, 1 backlash)
    pixel_noise: float | None = None
    dropout_prob: float = 0.0  # [-] probability that a marker detection is missed (estimate held)
    # [rad, rad, mm, mm, mm] std on the q estimate; None: the robot default (0 ideal,
    # (0.005, 0.005, 0.05, 0, 0) backlash: marker-based instrument joints, encoder camera)
    q_noise: tuple[float, float, float, float, float] | None = None
    # camera translation in the estimate: "true", or "commanded" (encoders through the nominal J_c,
    # what a real STRAS sees); None: the robot default ("true" ideal, "commanded" backlash)
    camera_estimate: str | None = None
    psi_deg: float = 0.0  # [deg] cone of the random disturbance on the normal m
    psi_convention: str = "full"  # "full": psi is the full aperture; "half": psi is the half-angle
    psi_sampling: str = (
        "cap"  # "cap": uniform over the cone's solid angle; "angle": tilt angle uniform
    )
    contact_flip_prob: float = 0.0  # [-] probability of a wrong contact state
    gap_noise: float = 0.0  # [mm] std of the OCT gap estimate (observation ``oct_gap``)

    def __post_init__(self) -> None:
        check_types(self)
        require(self.pixel_noise is None or self.pixel_noise >= 0, "pixel_noise must be >= 0 px")
        require(
            self.camera_estimate in ("true", "commanded", None),
            f"camera_estimate must be 'true' or 'commanded', got {self.camera_estimate!r}",
        )
        require(0 <= self.dropout_prob < 1, "dropout_prob must be in [0, 1)")
        require(
            self.q_noise is None or all(v >= 0 for v in self.q_noise),
            "q_noise must be 5 values >= 0",
        )
        require(
            self.psi_convention in ("full", "half"),
            f"psi_convention must be 'full' or 'half', got {self.psi_convention!r}",
        )
        require(
            self.psi_sampling in ("cap", "angle"),
            f"psi_sampling must be 'cap' or 'angle', got {self.psi_sampling!r}",
        )
        limit = 360.0 if self.psi_convention == "full" else 180.0
        require(
            0 <= self.psi_deg < limit,
            f"psi_deg must be in [0, {limit}) for the {self.psi_convention} convention",
        )
        require(0 <= self.contact_flip_prob < 1, "contact_flip_prob must be in [0, 1)")
        require(self.gap_noise >= 0, "gap_noise must be >= 0 mm")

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

    def __post_init__(self) -> None:
        check_types(self)
        sx, sy = self.board_squares
        require(sx >= 3 and sy >= 3, f"board_squares must be >= 3 each, got {self.board_squares}")
        require(
            0 < self.marker_mm < self.square_mm,
            f"need 0 < marker_mm < square_mm, got {self.marker_mm}, {self.square_mm}",
        )
        require(
            hasattr(cv2.aruco, self.dictionary), f"unknown ArUco dictionary {self.dictionary!r}"
        )
        require(self.texture_px_per_mm > 0, "texture_px_per_mm must be > 0")
        require(self.margin_mm >= 0, "margin_mm must be >= 0")
        require(self.light_exponent >= 0, "light_exponent must be >= 0")
        require(self.light_ref_mm > 0, "light_ref_mm must be > 0 mm")
        require(0 <= self.ambient < 1, "ambient must be in [0, 1)")
        require(self.grid[0] >= 4 and self.grid[1] >= 4, "grid must be at least 4x4")
        require(self.marker_length > 0 and self.marker_radius > 0, "marker size must be > 0 mm")
        require(self.tip_cap >= self.marker_length / 2, "tip_cap must cover half the tip marker")
        require(self.near_mm > 0, "near_mm must be > 0 mm")
        require(self.n_specular >= 0 and self.noise_std >= 0, "n_specular, noise_std must be >= 0")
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

    def __post_init__(self) -> None:
        check_types(self)
        require(
            self.rows >= 36 and self.n_alines >= 36,
            f"B-scan must be >= 36x36, got {self.rows}x{self.n_alines}",
        )
        require(self.pixel_size > 0, f"pixel_size must be > 0 mm/px, got {self.pixel_size}")
        require(self.h_s >= 1 and self.h_m >= 0, "h_s must be >= 1 px and h_m >= 0 px")
        require(
            self.h_s + self.h_m < self.rows - 2,
            "the sheath and marker bands must leave rows for tissue",
        )
        require(self.mu_t >= 0, "mu_t must be >= 0 1/mm")
        require(self.dynamic_range_db > 0, "dynamic_range_db must be > 0")
        require(self.noise_floor_db < self.signal_db, "noise floor must be below the tissue signal")
        require(
            self.additive_std >= 0 and 0 <= self.salt_prob < 0.05,
            "additive_std >= 0, salt_prob in [0, 0.05)",
        )
        require(
            self.cluster_rate >= 0 and self.cluster_size >= 1,
            "cluster_rate >= 0, cluster_size >= 1",
        )
        require(0 < self.threshold < 255, "threshold must be in (0, 255)")
        require(0 <= self.min_neighbours <= 8, "min_neighbours must be in [0, 8]")
        require(self.min_area >= 1 and self.contact_px >= 0, "min_area >= 1 px, contact_px >= 0 px")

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
    charuco_window: int = 11  # [px] single adaptive-threshold window of the ArUco detector (speed)
    camera_source: str = "charuco"  # camera translation for probe_px: "charuco" | "command"
    image_size: tuple[int, int] = (144, 180)  # [px] (height, width) of the camera observation
    occluders: tuple[Occluder, ...] = ()

    def __post_init__(self) -> None:
        check_types(self)
        require(self.min_marker_area >= 1, "min_marker_area must be >= 1 px")
        require(self.roi_half >= 8, "roi_half must be >= 8 px")
        require(self.gate_px > 0, "gate_px must be > 0 px")
        require(self.reinit_after >= 1, "reinit_after must be >= 1 frame")
        require(
            self.kf_meas_std > 0 and self.kf_accel_var > 0, "Kalman noise parameters must be > 0"
        )
        require(self.reg_iterations >= 1, "reg_iterations must be >= 1")
        require(all(b > 0 for b in self.reg_box), "reg_box must be > 0")
        require(all(w >= 0 for w in self.reg_prior), "reg_prior must be >= 0")
        require(all(w >= 0 for w in self.reg_encoder), "reg_encoder must be >= 0")
        require(
            self.reg_solver in qpsolvers.available_solvers,
            f"QP solver {self.reg_solver!r} is not available",
        )
        require(self.charuco_every >= 1, "charuco_every must be >= 1 frame")
        require(
            self.charuco_window >= 3 and self.charuco_window % 2 == 1,
            "charuco_window must be odd and >= 3",
        )
        require(
            self.camera_source in ("charuco", "command"),
            "camera_source must be 'charuco' or 'command'",
        )
        require(
            36 <= self.image_size[0] <= 2048 and 36 <= self.image_size[1] <= 2048,
            f"image_size must be within (36..2048, 36..2048) (height, width), got {self.image_size}",
        )
