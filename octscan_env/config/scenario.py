"""Scene space: a fixed scene (the ``surface`` and ``path`` sections) or random scenes per reset."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from octscan_env.config.base import check_types, finite, require

SURFACE_KINDS = ("plane", "convex", "concave")
PATH_KINDS = ("circle", "ellipse", "line", "polyline")


def _range(name: str, pair: tuple[float, float], low: float, high: float) -> None:
    require(
        finite(*pair) and low <= pair[0] <= pair[1] <= high,
        f"{name} must be a (low, high) pair with {low} <= low <= high <= {high}, got {pair}",
    )


@dataclass(frozen=True)
class ScenarioConfig:
    """``kind="fixed"``: the scene of ``EnvConfig.surface`` / ``EnvConfig.path``. ``"random"``: a
    new scene at every ``reset(seed)``, drawn uniformly from these ranges with the env's RNG and
    re-drawn (at most ``max_draws`` times) until the whole-path feasibility sweep accepts it.

    Paths are centred within ``center_radius`` of the optical axis; circle radius, ellipse
    semi-axes, line half-length and polyline vertex radius are drawn from ``path_size``.
    """

    kind: str = "fixed"  # "fixed" | "random"
    tilt_deg: tuple[float, float] = (0.0, 30.0)  # [deg] angle of the surface normal to -z
    depth: tuple[float, float] = (55.0, 85.0)  # [mm] z of the surface on the optical axis
    surfaces: tuple[str, ...] = SURFACE_KINDS  # drawn uniformly
    cylinder_radius: tuple[float, float] = (60.0, 200.0)  # [mm] convex and concave cylinders
    paths: tuple[str, ...] = PATH_KINDS  # drawn uniformly
    path_size: tuple[float, float] = (12.0, 30.0)  # [mm] radius / semi-axis / half-length
    center_radius: float = 10.0  # [mm] path centre within this distance of the optical axis
    ellipse_ratio: tuple[float, float] = (0.5, 1.0)  # [-] minor / major semi-axis
    polyline_vertices: tuple[int, int] = (3, 5)  # vertex count range (inclusive)
    max_draws: int = 30  # draws per reset before giving up (UnreachableError)

    # documented interval of every number (element-wise for tuples), checked by check_types
    RANGES: ClassVar[dict[str, str]] = {
        "tilt_deg": "[0, 80] deg",
        "depth": "[1, 500] mm",
        "cylinder_radius": "[1, 1e4] mm",
        "path_size": "[0.5, 200] mm",
        "center_radius": "[0, 100] mm",
        "ellipse_ratio": "[0.05, 1]",
        "polyline_vertices": "[2, 200]",
        "max_draws": "[1, 1000]",
    }

    def __post_init__(self) -> None:
        check_types(self)
        require(
            self.kind in ("fixed", "random"),
            f"scenario kind must be 'fixed' or 'random', got {self.kind!r}",
        )
        _range("tilt_deg", self.tilt_deg, 0.0, 80.0)
        _range("depth", self.depth, 1.0, 500.0)
        _range("cylinder_radius", self.cylinder_radius, 1.0, 1e4)
        _range("path_size", self.path_size, 0.5, 200.0)
        _range("ellipse_ratio", self.ellipse_ratio, 0.05, 1.0)
        require(self.center_radius >= 0, "center_radius must be >= 0 mm")
        require(
            len(self.surfaces) > 0 and set(self.surfaces) <= set(SURFACE_KINDS),
            f"surfaces must be a non-empty subset of {SURFACE_KINDS}, got {self.surfaces}",
        )
        require(
            len(self.paths) > 0 and set(self.paths) <= set(PATH_KINDS),
            f"paths must be a non-empty subset of {PATH_KINDS}, got {self.paths}",
        )
        lo, hi = self.polyline_vertices
        require(2 <= lo <= hi, f"polyline_vertices must satisfy 2 <= low <= high, got {(lo, hi)}")
        require(self.max_draws >= 1, f"max_draws must be >= 1, got {self.max_draws}")
