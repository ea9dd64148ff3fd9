"""Scene configuration: tissue surface, scan path, OCT probe and soft-tissue contact."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from octscan_env.config.base import check_types, require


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

    # documented interval of every number (element-wise for tuples), checked by check_types
    RANGES: ClassVar[dict[str, str]] = {
        "point": "[-1000, 1000] mm",
        "normal": "unit vector, negative z",
        "radius": "(0, 1e5] mm",
        "axis": "[-1000, 1000]",
    }

    def __post_init__(self) -> None:
        check_types(self)
        require(
            self.kind in ("plane", "cylinder"),
            f"SurfaceConfig.kind must be 'plane' or 'cylinder', got {self.kind!r}",
        )
        nn = math.sqrt(sum(c * c for c in self.normal))
        unit = tuple(round(c / nn, 6) for c in self.normal) if nn > 0 else None
        require(
            abs(nn - 1.0) < 1e-3,
            f"SurfaceConfig.normal must be a unit vector, got {self.normal!r} (norm {nn:.6f})"
            + (f"; normalised: {unit}" if unit else ""),
        )
        require(
            self.normal[2] < 0,
            f"SurfaceConfig.normal must point toward the camera (negative z), got {self.normal!r}",
        )
        if self.kind == "cylinder":
            a = self.axis
            na = math.sqrt(sum(c * c for c in a))
            require(na > 1e-9, f"SurfaceConfig.axis must be non-zero, got {a!r}")
            dot = sum(x * y for x, y in zip(a, self.normal, strict=True)) / na
            require(abs(dot) < 0.99, f"SurfaceConfig.axis {a!r} must not be parallel to the normal")


MAX_PATH_SAMPLES = 5000  # samples of one path (n_samples, length / spacing)
MAX_POLYLINE_VERTICES = 200


@dataclass(frozen=True)
class PathConfig:
    """Desired scan path. Circle follows the paper: P(k) = P_start + [R - R cos(k/R), -R sin(k/R)]."""

    kind: str = "circle"  # "circle" | "line" | "ellipse" | "polyline"
    start_xy: tuple[float, float] = (-30.0, 0.0)  # [mm] P_start x-y in F_c0
    radius: float = 30.0  # [mm] circle radius (paper: 30)
    # circle samples; None: one lap at ``spacing``, floor(2 pi R / spacing) + 1 (189 for the
    # paper's R = 30 mm); an int keeps only the first n_samples of the lap (short episodes)
    n_samples: int | None = None
    spacing: float = 1.0  # [mm] x-y arc length between samples (every path kind)
    direction_deg: float = 0.0  # [deg] line direction in the x-y plane
    length: float = 30.0  # [mm] line length (ends on the optical axis from the default start)
    semi_axes: tuple[float, float] = (30.0, 24.0)  # [mm] ellipse semi-axes (x, y)
    polyline_px: tuple[tuple[float, float], ...] = ()  # [px] vertices drawn on the initial image

    # documented interval of every number (element-wise for tuples), checked by check_types
    RANGES: ClassVar[dict[str, str]] = {
        "start_xy": "[-1000, 1000] mm",
        "radius": "(0, 1000] mm",
        "n_samples": "[2, 5000]",
        "spacing": "[0.01, 100] mm",
        "direction_deg": "[-360, 360] deg",
        "length": "(0, 5000] mm",
        "semi_axes": "(0, 1000] mm",
        "polyline_px": "[-1e5, 1e5] px",
    }

    def __post_init__(self) -> None:
        check_types(self)
        require(
            self.kind in ("circle", "line", "ellipse", "polyline"),
            f"PathConfig.kind must be circle, line, ellipse or polyline, got {self.kind!r}",
        )
        require(self.radius > 0, f"path radius must be > 0 mm, got {self.radius}")
        require(
            self.n_samples is None or 2 <= self.n_samples <= self.lap_samples(),
            f"n_samples must be None (one lap) or in [2, {self.lap_samples()}] (one lap of "
            f"R = {self.radius} mm at {self.spacing} mm), got {self.n_samples}",
        )
        require(self.spacing > 0, f"spacing must be > 0 mm, got {self.spacing}")
        require(self.length > 0, f"line length must be > 0 mm, got {self.length}")
        require(
            all(a > 0 for a in self.semi_axes),
            f"ellipse semi-axes must be > 0 mm, got {self.semi_axes}",
        )
        if self.kind == "polyline":
            require(
                2 <= len(self.polyline_px) <= MAX_POLYLINE_VERTICES,
                f"PathConfig.polyline_px needs 2 to {MAX_POLYLINE_VERTICES} vertices, got "
                f"{len(self.polyline_px)}",
            )
        n = self.expected_samples()
        require(
            n is None or n <= MAX_PATH_SAMPLES,
            f"PathConfig: a {self.kind} path of {n} samples is over the limit of "
            f"{MAX_PATH_SAMPLES} (n_samples, or length / spacing)",
        )

    def expected_samples(self) -> int | None:
        """Number of path samples (circle, line, ellipse); None for a polyline (needs the scene)."""
        if self.kind == "circle":
            return self.n_samples
        if self.kind == "line":
            return math.floor(self.length / self.spacing + 1e-9) + 1
        if self.kind == "ellipse":  # Ramanujan's perimeter
            a, b = self.semi_axes
            h = ((a - b) / (a + b)) ** 2
            perimeter = math.pi * (a + b) * (1 + 3 * h / (10 + math.sqrt(4 - 3 * h)))
            return math.floor(perimeter / self.spacing + 1e-9) + 1
        return None

    def lap_samples(self) -> int:
        """Samples of one circle lap at ``spacing``: floor(2 pi R / spacing) + 1."""
        return math.floor(2.0 * math.pi * self.radius / self.spacing + 1e-9) + 1

    def circle_samples(self) -> int:
        """Samples of the circle path: ``n_samples``, or one lap when it is None."""
        return self.lap_samples() if self.n_samples is None else self.n_samples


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

    # documented interval of every number (element-wise for tuples), checked by check_types
    RANGES: ClassVar[dict[str, str]] = {
        "range_mm": "(0, 20] mm",
        "contact_tol": "[0, 5] mm",
        "eta": "[-10, 10] mm",
        "n_alines": "[8, 4096]",
    }

    def __post_init__(self) -> None:
        check_types(self)
        e1, e2, e3 = self.eta
        require(
            e1 > e2 > 0 > e3 and -e3 < e2,
            f"OCTConfig.eta must satisfy eta1 > eta2 > 0 > eta3 and -eta3 < eta2 (paper §IV-D), got {self.eta}",
        )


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

    # documented interval of every number (element-wise for tuples), checked by check_types
    RANGES: ClassVar[dict[str, str]] = {
        "kappa": "[0, 1]",
        "k_tissue": "(0, 1000] N/mm",
        "delta_max": "(0, 100] mm",
    }

    def __post_init__(self) -> None:
        check_types(self)
        require(0 <= self.kappa <= 1, f"kappa must be in [0, 1], got {self.kappa}")
        require(self.k_tissue > 0, "k_tissue must be > 0 N/mm")
        require(self.delta_max > 0, "delta_max must be > 0 mm")
