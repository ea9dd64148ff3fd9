"""Scene configuration: tissue surface, scan path, OCT probe and soft-tissue contact."""

from __future__ import annotations

import math
from dataclasses import dataclass

from octscan_env.config.base import check_types, finite, require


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
        check_types(self)
        require(
            self.kind in ("plane", "cylinder"),
            f"surface kind must be 'plane' or 'cylinder', got {self.kind!r}",
        )
        require(
            len(self.point) == 3 and finite(*self.point),
            "surface point must be 3 finite numbers [mm]",
        )
        nn = math.sqrt(sum(c * c for c in self.normal))
        require(abs(nn - 1.0) < 1e-3, f"surface normal must be a unit vector, got norm {nn:.6f}")
        require(
            self.normal[2] < 0, "surface normal must point toward the camera (negative z component)"
        )
        require(self.radius > 0, f"cylinder radius must be > 0 mm, got {self.radius}")
        if self.kind == "cylinder":
            a = self.axis
            na = math.sqrt(sum(c * c for c in a))
            require(na > 1e-9, "cylinder axis must be non-zero")
            dot = sum(x * y for x, y in zip(a, self.normal, strict=True)) / na
            require(abs(dot) < 0.99, "cylinder axis must not be parallel to the normal")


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
        check_types(self)
        require(
            self.kind in ("circle", "line", "ellipse", "polyline"),
            f"unknown path kind {self.kind!r}",
        )
        require(self.radius > 0, f"path radius must be > 0 mm, got {self.radius}")
        require(self.n_samples >= 2, f"n_samples must be >= 2, got {self.n_samples}")
        require(self.spacing > 0, f"spacing must be > 0 mm, got {self.spacing}")
        require(self.length > 0, f"line length must be > 0 mm, got {self.length}")
        require(
            all(a > 0 for a in self.semi_axes),
            f"ellipse semi-axes must be > 0 mm, got {self.semi_axes}",
        )
        if self.kind == "polyline":
            require(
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
        check_types(self)
        require(self.range_mm > 0, f"OCT range must be > 0 mm, got {self.range_mm}")
        require(self.contact_tol >= 0, "contact_tol must be >= 0 mm")
        e1, e2, e3 = self.eta
        require(
            e1 > e2 > 0 > e3 and -e3 < e2,
            f"eta must satisfy eta1 > eta2 > 0 > eta3 and -eta3 < eta2 (paper §IV-D), got {self.eta}",
        )
        require(self.n_alines >= 8, "n_alines must be >= 8")


@dataclass(frozen=True)
class ContactConfig:
    """Soft-tissue indentation: tissue and instrument share the penetration as springs in series."""

    kappa: float = 0.3  # [-] fraction of the kinematic penetration taken by the tissue
    k_tissue: float = 0.2  # [N/mm] tissue stiffness
    delta_max: float = 3.0  # [mm] indentation beyond which the step is a safety violation
    # True: the deepest point of the whole instrument (bending section, rigid probe, tip) meets
    # the tissue, and its penetration beyond delta_max is a violation; False: the paper's model,
    # the tip only (the shaft penetration is still reported in info, not a violation)
    whole_probe: bool = True

    def __post_init__(self) -> None:
        check_types(self)
        require(0 <= self.kappa <= 1, f"kappa must be in [0, 1], got {self.kappa}")
        require(self.k_tissue > 0, "k_tissue must be > 0 N/mm")
        require(self.delta_max > 0, "delta_max must be > 0 mm")
