"""Per-episode robot model errors: the true robot the controller does not know (no gymnasium here).

:func:`sample_episode_model` draws, from one :class:`BacklashConfig` and the env's RNG, the true
widths, the initial position inside each band and a perturbed true :class:`RobotConfig` (bending
length, probe length, ``J_c`` gains and rotation). The draws are returned as a plain dict for
``info``; they must never enter an observation.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Any

import numpy as np

from octscan_env.config import BacklashConfig, RobotConfig
from octscan_env.errors import ConfigError
from octscan_env.sim.actuation import BacklashActuation

_N = 5


def perturb_robot(
    nominal: RobotConfig,
    bend_scale: float,
    probe_scale: float,
    jc_gains: tuple[float, float],
    jc_rotation: float,
) -> RobotConfig:
    """True robot: nominal lengths scaled, J_c's x-y block = R(rotation) J_c,nom diag(gains)."""
    jc = np.asarray(nominal.camera_jacobian, dtype=float)  # (3, 2)
    c, s = math.cos(jc_rotation), math.sin(jc_rotation)
    rot = np.array([[c, -s], [s, c]])  # (2, 2)
    xy = rot @ jc[:2] @ np.diag(jc_gains)  # (2, 2)
    jc_true = np.vstack([xy, jc[2:] @ np.diag(jc_gains)])  # (3, 2)
    return dataclasses.replace(
        nominal,
        bend_length=nominal.bend_length * bend_scale,
        probe_length=nominal.probe_length * probe_scale,
        camera_jacobian=tuple(tuple(float(v) for v in row) for row in jc_true),
    )


def check_model_error_ranges(cfg: BacklashConfig, nominal: RobotConfig) -> None:
    """:class:`ConfigError` now, at construction, when some draw of ``cfg``'s model-error ranges
    would give an invalid true robot at a reset (e.g. ``probe_length_scale`` up to 10 on a 25 mm
    probe: 250 mm, past ``RobotConfig.probe_length``'s 200 mm). The lengths and gains are monotone
    in their scales, so the corners of their ranges decide; the rotation is tried at its ends."""
    for bend, probe, g0, g1, rot in itertools.product(
        cfg.bend_length_scale, cfg.probe_length_scale, cfg.jc_gain_scale, cfg.jc_gain_scale,
        cfg.jc_rotation,
    ):  # fmt: skip
        try:
            perturb_robot(nominal, bend, probe, (g0, g1), rot)
        except ConfigError as e:
            raise ConfigError(
                f"the backlash model errors give an invalid true robot at the corner "
                f"bend_length_scale={bend}, probe_length_scale={probe}, jc_gain_scale=({g0}, "
                f"{g1}), jc_rotation={rot}: {e}; narrow those BacklashConfig ranges "
                "(config={'backlash': {...}}) or change the nominal robot"
            ) from None


def sample_episode_model(
    cfg: BacklashConfig, nominal: RobotConfig, rng: np.random.Generator
) -> tuple[RobotConfig, BacklashActuation, dict[str, Any]]:
    """Draw one episode's true robot, its backlash actuation and the draws (for ``info``)."""
    u = rng.random(_N + 6)  # one call: widths (5), bend, probe, gains (2), rotation, spare
    lo, hi = np.asarray(cfg.width_low), np.asarray(cfg.width_high)
    widths = lo + (hi - lo) * u[:_N]  # (5,)

    def lerp(r: tuple[float, float], t: float) -> float:
        return float(r[0] + (r[1] - r[0]) * t)

    bend = lerp(cfg.bend_length_scale, u[5])
    probe = lerp(cfg.probe_length_scale, u[6])
    gains = (lerp(cfg.jc_gain_scale, u[7]), lerp(cfg.jc_gain_scale, u[8]))
    rot = lerp(cfg.jc_rotation, u[9])
    robot = perturb_robot(nominal, bend, probe, gains, rot)
    draws: dict[str, Any] = {
        "widths": widths.tolist(),
        "bend_length_mm": robot.bend_length,
        "probe_length_mm": robot.probe_length,
        "bend_length_scale": bend,
        "probe_length_scale": probe,
        "jc_gains": list(gains),
        "jc_rotation_rad": rot,
        "camera_jacobian": [list(r) for r in robot.camera_jacobian],
    }
    return robot, BacklashActuation(widths, cfg.initial), draws
