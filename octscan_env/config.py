"""Frozen configuration dataclasses (units in comments) with validation at construction.

Every config can be built from a plain (nested) dict with :func:`from_dict`, which rejects
unknown keys, and changed with :func:`dataclasses.replace`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar

from octscan_env.errors import ConfigError

T = TypeVar("T")


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ConfigError(msg)


def _finite(*values: float) -> bool:
    return all(math.isfinite(float(v)) for v in values)


@dataclass(frozen=True)
class CameraConfig:
    """Pinhole endoscopic camera (OpenCV convention: x right, y down, z forward)."""

    width: int = 720  # [px]
    height: int = 576  # [px]
    fx: float = 424.0  # [px]
    fy: float = 454.3  # [px]
    cx: float = 349.6  # [px]
    cy: float = 285.0  # [px]
    # visibility rectangle (u_min, v_min, u_max, v_max) for the probe tip in the real image
    visibility_rect: tuple[float, float, float, float] = (20.0, 20.0, 700.0, 556.0)  # [px]

    def __post_init__(self) -> None:
        _check(
            self.width > 0 and self.height > 0,
            f"camera size must be positive, got {self.width}x{self.height}",
        )
        _check(
            self.fx > 0 and self.fy > 0,
            f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}",
        )
        _check(_finite(self.cx, self.cy), "principal point must be finite")
        u0, v0, u1, v1 = self.visibility_rect
        _check(
            0 <= u0 < u1 <= self.width and 0 <= v0 < v1 <= self.height,
            f"visibility_rect {self.visibility_rect} must satisfy 0 <= u_min < u_max <= width and "
            f"0 <= v_min < v_max <= height",
        )


@dataclass(frozen=True)
class RobotConfig:
    """STRAS kinematic model: instrument in the left channel, camera translated by tendons."""

    channel_exit: tuple[float, float, float] = (-13.3, 6.2, -34.3)  # [mm] channel exit in F_ck
    channel_tilt: float = 0.0  # [rad] tilt of the channel axis about the camera x axis
    bend_length: float = 18.5  # [mm] constant-curvature bending section s
    probe_length: float = 25.0  # [mm] rigid OCT probe beyond the bending section L_p
    sheath_radius: float = 0.6  # [mm] OCT sheath outer radius
    # configuration q = [alpha, beta, d, q_x, q_y]
    q_min: tuple[float, ...] = (-4.71, -2.1, 0.0, -30.0, -30.0)  # [rad, rad, mm, mm, mm]
    q_max: tuple[float, ...] = (6.28, 2.1, 100.0, 30.0, 30.0)  # [rad, rad, mm, mm, mm]
    dq_max: tuple[float, ...] = (0.157, 0.157, 2.0, 2.0, 2.0)  # [rad, rad, mm, mm, mm] per step
    # tendon-to-camera Jacobian J_c (3x2): camera translation per tendon displacement
    camera_jacobian: tuple[tuple[float, float], ...] = (
        (15.4, 0.0),
        (0.0, 15.4),
        (0.0, 0.0),
    )  # [mm/mm]

    def __post_init__(self) -> None:
        _check(
            len(self.channel_exit) == 3 and _finite(*self.channel_exit),
            "channel_exit must be 3 finite numbers [mm]",
        )
        _check(self.bend_length > 0, f"bend_length must be > 0 mm, got {self.bend_length}")
        _check(self.probe_length > 0, f"probe_length must be > 0 mm, got {self.probe_length}")
        _check(self.sheath_radius > 0, f"sheath_radius must be > 0 mm, got {self.sheath_radius}")
        _check(
            abs(self.channel_tilt) < math.pi / 2, "channel_tilt must be within (-pi/2, pi/2) rad"
        )
        for name in ("q_min", "q_max", "dq_max"):
            v = getattr(self, name)
            _check(
                len(v) == 5 and _finite(*v),
                f"{name} must be 5 finite numbers [alpha, beta, d, q_x, q_y]",
            )
        for i, (lo, hi) in enumerate(zip(self.q_min, self.q_max, strict=True)):
            _check(lo < hi, f"inverted position limits for joint {i}: q_min={lo} >= q_max={hi}")
        _check(
            all(v > 0 for v in self.dq_max),
            f"dq_max must be > 0 for every joint, got {self.dq_max}",
        )
        _check(self.q_min[2] >= 0, "insertion d cannot be negative (q_min[2] >= 0)")
        _check(
            len(self.camera_jacobian) == 3 and all(len(r) == 2 for r in self.camera_jacobian),
            "camera_jacobian must be 3x2",
        )
        jc = self.camera_jacobian
        det = jc[0][0] * jc[1][1] - jc[0][1] * jc[1][0]
        _check(abs(det) > 1e-9, "camera_jacobian's x-y block must be invertible")


@dataclass(frozen=True)
class SurfaceConfig:
    """Tissue surface. ``plane``: through ``point`` with ``normal`` (toward the camera).

    ``cylinder``: tangent to that plane at ``point``, axis along ``axis``, radius ``radius``;
    ``convex=True`` bulges toward the camera (a fold), ``False`` is a concave lumen wall.
    """

    kind: str = "plane"  # "plane" | "cylinder"
    point: tuple[float, float, float] = (0.0, 0.0, 70.0)  # [mm] in F_c0
    normal: tuple[float, float, float] = (-0.5, 0.0, -0.866025)  # unit, toward the camera
    radius: float = 100.0  # [mm] cylinder radius
    axis: tuple[float, float, float] = (0.0, 1.0, 0.0)  # cylinder axis (orthogonalised to normal)
    convex: bool = True

    def __post_init__(self) -> None:
        _check(
            self.kind in ("plane", "cylinder"),
            f"surface kind must be 'plane' or 'cylinder', got {self.kind!r}",
        )
        _check(
            len(self.point) == 3 and _finite(*self.point),
            "surface point must be 3 finite numbers [mm]",
        )
        nn = math.sqrt(sum(c * c for c in self.normal))
        _check(abs(nn - 1.0) < 1e-3, f"surface normal must be a unit vector, got norm {nn:.6f}")
        _check(
            self.normal[2] < 0, "surface normal must point toward the camera (negative z component)"
        )
        _check(self.radius > 0, f"cylinder radius must be > 0 mm, got {self.radius}")
        if self.kind == "cylinder":
            a = self.axis
            na = math.sqrt(sum(c * c for c in a))
            _check(na > 1e-9, "cylinder axis must be non-zero")
            dot = sum(x * y for x, y in zip(a, self.normal, strict=True)) / na
            _check(abs(dot) < 0.99, "cylinder axis must not be parallel to the normal")


@dataclass(frozen=True)
class PathConfig:
    """Desired scan path. Circle follows the paper: P(k) = P_start + [R - R cos(k/R), -R sin(k/R)]."""

    kind: str = "circle"  # "circle" | "line" | "ellipse" | "polyline"
    start_xy: tuple[float, float] = (-30.0, 0.0)  # [mm] P_start x-y in F_c0
    radius: float = 30.0  # [mm] circle radius (paper: 30)
    n_samples: int = 189  # one lap of the paper's circle
    spacing: float = 1.0  # [mm] x-y arc length between samples (line, ellipse, polyline)
    direction_deg: float = 0.0  # [deg] line direction in the x-y plane
    length: float = 40.0  # [mm] line length
    semi_axes: tuple[float, float] = (30.0, 18.0)  # [mm] ellipse semi-axes (x, y)
    polyline_px: tuple[tuple[float, float], ...] = ()  # [px] vertices drawn on the initial image

    def __post_init__(self) -> None:
        _check(
            self.kind in ("circle", "line", "ellipse", "polyline"),
            f"unknown path kind {self.kind!r}",
        )
        _check(self.radius > 0, f"path radius must be > 0 mm, got {self.radius}")
        _check(self.n_samples >= 2, f"n_samples must be >= 2, got {self.n_samples}")
        _check(self.spacing > 0, f"spacing must be > 0 mm, got {self.spacing}")
        _check(self.length > 0, f"line length must be > 0 mm, got {self.length}")
        _check(
            all(a > 0 for a in self.semi_axes),
            f"ellipse semi-axes must be > 0 mm, got {self.semi_axes}",
        )
        if self.kind == "polyline":
            _check(
                len(self.polyline_px) >= 2,
                "a polyline path needs at least 2 vertices (polyline_px)",
            )


@dataclass(frozen=True)
class OCTConfig:
    """Side-viewing OCT probe: perception range, contact states and the approach speeds eta."""

    range_mm: float = 3.0  # [mm] perception range outside the sheath (paper §V)
    contact_tol: float = 0.0  # [mm] gap at or below which contact (state III) is detected
    eta: tuple[float, float, float] = (
        2.0,
        0.2,
        -0.1,
    )  # [mm] eta_1, eta_2, eta_3 for states I, II, III
    n_alines: int = 64  # A-lines per revolution used for curved-surface gap and B-scans

    def __post_init__(self) -> None:
        _check(self.range_mm > 0, f"OCT range must be > 0 mm, got {self.range_mm}")
        _check(self.contact_tol >= 0, "contact_tol must be >= 0 mm")
        e1, e2, e3 = self.eta
        _check(
            e1 > e2 > 0 > e3 and -e3 < e2,
            f"eta must satisfy eta1 > eta2 > 0 > eta3 and -eta3 < eta2 (paper §IV-D), got {self.eta}",
        )
        _check(self.n_alines >= 8, "n_alines must be >= 8")


@dataclass(frozen=True)
class ContactConfig:
    """Soft-tissue indentation: tissue and instrument share the penetration as springs in series."""

    kappa: float = 0.3  # [-] fraction of the kinematic penetration taken by the tissue
    k_tissue: float = 0.2  # [N/mm] tissue stiffness
    delta_max: float = 3.0  # [mm] indentation beyond which the step is a safety violation

    def __post_init__(self) -> None:
        _check(0 <= self.kappa <= 1, f"kappa must be in [0, 1], got {self.kappa}")
        _check(self.k_tissue > 0, "k_tissue must be > 0 N/mm")
        _check(self.delta_max > 0, "delta_max must be > 0 mm")


@dataclass(frozen=True)
class PerceptionConfig:
    """Model-mode perception: true state plus calibrated noise."""

    pixel_noise: float = 0.0  # [px] std of the probe image position
    dropout_prob: float = 0.0  # [-] probability that a marker detection is missed (estimate held)
    q_noise: tuple[float, ...] = (
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
    )  # [rad, rad, mm, mm, mm] std on q estimate
    psi_deg: float = 0.0  # [deg] cone of the random disturbance on the normal m
    psi_convention: str = "full"  # "full": psi is the full aperture; "half": psi is the half-angle
    psi_sampling: str = (
        "cap"  # "cap": uniform over the cone's solid angle; "angle": tilt angle uniform
    )
    contact_flip_prob: float = 0.0  # [-] probability of a wrong contact state

    def __post_init__(self) -> None:
        _check(self.pixel_noise >= 0, "pixel_noise must be >= 0 px")
        _check(0 <= self.dropout_prob < 1, "dropout_prob must be in [0, 1)")
        _check(
            len(self.q_noise) == 5 and all(v >= 0 for v in self.q_noise),
            "q_noise must be 5 values >= 0",
        )
        _check(
            self.psi_convention in ("full", "half"),
            f"psi_convention must be 'full' or 'half', got {self.psi_convention!r}",
        )
        _check(
            self.psi_sampling in ("cap", "angle"),
            f"psi_sampling must be 'cap' or 'angle', got {self.psi_sampling!r}",
        )
        limit = 360.0 if self.psi_convention == "full" else 180.0
        _check(
            0 <= self.psi_deg < limit,
            f"psi_deg must be in [0, {limit}) for the {self.psi_convention} convention",
        )
        _check(0 <= self.contact_flip_prob < 1, "contact_flip_prob must be in [0, 1)")

    @property
    def half_angle(self) -> float:
        """Half-angle of the disturbance cone [rad]."""
        h = self.psi_deg / 2 if self.psi_convention == "full" else self.psi_deg
        return math.radians(h)


@dataclass(frozen=True)
class TaskConfig:
    """Path-tracking task: schedule, thresholds, start state."""

    schedule: str = "timed"  # "timed" (paper §V) | "gated" (Algorithm 1)
    positioning_steps: int = 30  # steps on the first target before the timed schedule advances
    e_o_threshold: float = 0.1  # [-] |n.m| gate threshold e_o,t
    e_i_threshold: float = 10.0  # [px] image-error gate threshold e_i,t
    preview: int = 5  # number of future targets in the observation
    coverage_tol: float = 1.0  # [mm] 3D error under which a path sample counts as scanned
    start_height: float = 6.0  # [mm] initial probe height above P_start along m
    start_noise: tuple[float, float] = (
        2.0,
        0.1,
    )  # [mm, rad] uniform perturbation of start position / joints

    def __post_init__(self) -> None:
        _check(
            self.schedule in ("timed", "gated"),
            f"schedule must be 'timed' or 'gated', got {self.schedule!r}",
        )
        _check(self.positioning_steps >= 0, "positioning_steps must be >= 0")
        _check(self.e_o_threshold > 0 and self.e_i_threshold > 0, "gate thresholds must be > 0")
        _check(self.preview >= 1, "preview must be >= 1")
        _check(self.coverage_tol > 0, "coverage_tol must be > 0 mm")
        _check(self.start_height >= 0, "start_height must be >= 0 mm")
        _check(all(v >= 0 for v in self.start_noise), "start_noise must be >= 0")


@dataclass(frozen=True)
class RewardConfig:
    """Weights of the named reward terms; the reward is sum(weight * term)."""

    image: float = 1.0  # term: -min(e_i / e_i,t, 5)
    orientation: float = 1.0  # term: -min(|n.m| / e_o,t, 5)
    depth: float = 1.0  # term: -min(|depth error| / 1 mm, 5)
    progress: float = 1.0  # term: +1 per path sample advanced
    safety: float = 10.0  # term: -1 on a safety violation
    effort: float = 0.01  # term: -||dq / dq_max||^2

    def __post_init__(self) -> None:
        _check(_finite(*dataclasses.astuple(self)), "reward weights must be finite")

    def as_dict(self) -> dict[str, float]:
        # shallow (fields are floats): dataclasses.asdict deep-copies and was 19 % of a step
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


@dataclass(frozen=True)
class EnvConfig:
    """Everything an ``OCTScan`` environment needs."""

    camera: CameraConfig = field(default_factory=CameraConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    surface: SurfaceConfig = field(default_factory=SurfaceConfig)
    path: PathConfig = field(default_factory=PathConfig)
    oct: OCTConfig = field(default_factory=OCTConfig)
    contact: ContactConfig = field(default_factory=ContactConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    task: TaskConfig = field(default_factory=TaskConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)


def from_dict(cls: type[T], data: Mapping[str, Any] | None) -> T:
    """Build dataclass ``cls`` from a nested mapping, rejecting unknown keys."""
    if data is None:
        return cls()
    if isinstance(data, cls):
        return data
    if not isinstance(data, Mapping):
        raise ConfigError(f"{cls.__name__} expects a mapping, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"unknown {cls.__name__} keys {unknown}; valid keys are {sorted(fields)}")
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        ftype = fields[key].type
        sub = _NESTED.get(ftype if isinstance(ftype, str) else getattr(ftype, "__name__", ""))
        if sub is not None:
            kwargs[key] = from_dict(sub, value)
        elif isinstance(value, list):
            kwargs[key] = _to_tuple(value)
        else:
            kwargs[key] = value
    return cls(**kwargs)


def _to_tuple(value: Any) -> Any:
    return tuple(_to_tuple(v) for v in value) if isinstance(value, list | tuple) else value


_NESTED: dict[str, type] = {
    c.__name__: c
    for c in (
        CameraConfig,
        RobotConfig,
        SurfaceConfig,
        PathConfig,
        OCTConfig,
        ContactConfig,
        PerceptionConfig,
        TaskConfig,
        RewardConfig,
    )
}
