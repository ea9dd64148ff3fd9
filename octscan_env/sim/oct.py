"""OCT probe geometry: the gap d_OCT to the tissue in the imaging plane and the contact states."""

from __future__ import annotations

import math
from enum import IntEnum

import numpy as np

from octscan_env.sim.tissue import Plane, Surface, aline_angles, aline_hits


class ContactState(IntEnum):
    """Contact states of §IV-D / §VI-B."""

    NONE = 0  # I: no tissue within the perception range
    NEAR = 1  # II: tissue seen, no contact
    CONTACT = 2  # III: contact


def oct_gap(
    surface: Surface, tip: np.ndarray, n: np.ndarray, r_sheath: float, n_alines: int = 64
) -> float:
    """Shortest distance d_OCT (mm) from the sheath to the tissue within the OCT imaging plane.

    Negative when the sheath indents the tissue; ``inf`` when the imaging plane never meets it.
    For a plane it is ``sd / sqrt(1 - (n.m)^2) - r``; for curved surfaces the A-line rays are cast.
    """
    sd = surface.signed_distance(tip)
    if isinstance(surface, Plane):
        nm = float(
            n[0] * surface.normal_xyz[0]
            + n[1] * surface.normal_xyz[1]
            + n[2] * surface.normal_xyz[2]
        )
        sin2 = 1.0 - nm * nm
        if sin2 < 1e-12:
            return math.inf if sd > 0 else sd - r_sheath
        return sd / math.sqrt(sin2) - r_sheath
    if sd <= 0:
        return sd - r_sheath
    return float(aline_hits(surface, tip, n, n_alines).min()) - r_sheath


def aline_hit_distances(
    surface: Surface, tip: np.ndarray, n: np.ndarray, n_alines: int
) -> tuple[np.ndarray, np.ndarray]:
    """A-line angles (n_alines,) [rad] and distance from the probe axis to the tissue along each (inf: none)."""
    return aline_angles(n_alines)[0], aline_hits(surface, tip, n, n_alines)


def contact_state(gap: float, range_mm: float, contact_tol: float = 0.0) -> ContactState:
    """Classify the gap: III if <= contact_tol, II if within range, I otherwise."""
    if gap <= contact_tol:
        return ContactState.CONTACT
    if gap <= range_mm:
        return ContactState.NEAR
    return ContactState.NONE


def eta_for_state(state: int, eta: tuple[float, float, float]) -> float:
    """Approach speed eta (mm per step) for a contact state (§IV-D)."""
    return float(eta[int(state)])
