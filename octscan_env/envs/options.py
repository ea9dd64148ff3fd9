"""``gym.make`` keywords -> one :class:`EnvConfig`, and the robot/sensing defaults of its ``None``s.

Precedence: the config (or its dict) first, then the keyword shortcuts on top; the remaining
``None`` fields take the defaults of the robot model, then of the sensing mode.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from octscan_env.config import EnvConfig, PathConfig, SurfaceConfig, from_dict, replace
from octscan_env.config.scene import MAX_PATH_SAMPLES
from octscan_env.errors import ConfigError

# keyword -> (section, field) of EnvConfig; None section: a top-level field
SHORTCUTS: dict[str, tuple[str | None, str]] = {
    "robot": (None, "robot_model"),
    "sensing": (None, "sensing"),
    "backlash": (None, "backlash"),
    "vision": (None, "vision"),
    "schedule": ("task", "schedule"),
    "psi_deg": ("perception", "psi_deg"),
    "psi_convention": ("perception", "psi_convention"),
    "psi_sampling": ("perception", "psi_sampling"),
    "pixel_noise": ("perception", "pixel_noise"),
    "dropout_prob": ("perception", "dropout_prob"),
    "q_noise": ("perception", "q_noise"),
    "camera_estimate": ("perception", "camera_estimate"),
    "image_size": ("vision", "image_size"),
}
# fields that take their default from the robot model / sensing mode when None
DEFAULTED: dict[str, tuple[str, str]] = {
    "schedule": ("task", "schedule"),
    "pixel_noise": ("perception", "pixel_noise"),
    "q_noise": ("perception", "q_noise"),
    "camera_estimate": ("perception", "camera_estimate"),
    "charuco_motion": ("vision", "charuco_motion"),
}


def build_config(config: EnvConfig | Mapping[str, Any] | None, **keywords: Any) -> EnvConfig:
    """The config with the keyword shortcuts (``path``, ``surface``, ``scenario`` ("fixed" |
    "random" or a dict / :class:`ScenarioConfig`) and :data:`SHORTCUTS`) applied."""
    if config is not None and not isinstance(config, EnvConfig | Mapping):
        raise ConfigError(
            f"config must be an EnvConfig or a mapping of its sections, got {type(config).__name__}"
        )
    cfg = from_dict(EnvConfig, config)
    check_preset_conflicts(config, cfg, keywords)
    path, surface = keywords.pop("path", None), keywords.pop("surface", None)
    scenario = keywords.pop("scenario", None)
    changes: dict[str, Any] = {}
    if scenario is not None:
        changes["scenario"] = (
            replace(cfg.scenario, kind=scenario) if isinstance(scenario, str) else scenario
        )
    if path is not None:
        changes["path"] = PathConfig(kind=path) if isinstance(path, str) else path
    if surface is not None:
        changes["surface"] = SurfaceConfig(kind=surface) if isinstance(surface, str) else surface
    sections: dict[str, dict[str, Any]] = {}
    for key, value in keywords.items():
        if key not in SHORTCUTS:
            valid = sorted([*SHORTCUTS, "config", "path", "surface", "scenario", "render_mode"])
            raise ConfigError(f"unknown keyword {key!r}; valid ones are {valid}")
        if value is None:
            continue
        section, name = SHORTCUTS[key]
        if section is None:
            changes[name] = value
        else:
            sections.setdefault(section, {})[name] = value
    cfg = replace(cfg, **changes) if changes else cfg
    for section, values in sections.items():
        cfg = replace(cfg, **{section: replace(getattr(cfg, section), **values)})
    check_polyline_size(cfg)
    return cfg


PRESET_KEYWORDS = ("robot", "sensing")  # what every registered id passes (registration.PRESETS)
# EnvConfig's defaults of those fields (plain strings: no EnvConfig built per gym.make)
_DEFAULTS = {
    f.name: f.default
    for f in dataclasses.fields(EnvConfig)
    if f.name in {SHORTCUTS[k][1] for k in PRESET_KEYWORDS}
}


def check_preset_conflicts(
    config: EnvConfig | Mapping[str, Any] | None, cfg: EnvConfig, keywords: Mapping[str, Any]
) -> None:
    """Refuse a config whose robot model or sensing mode differs from the id's (or the keyword's):
    every id passes ``robot`` and ``sensing``, which would otherwise override it silently."""
    if config is None:
        return
    for key in PRESET_KEYWORDS:
        value = keywords.get(key)
        name = SHORTCUTS[key][1]
        given = getattr(cfg, name)
        # a mapping names what it sets; an EnvConfig instance only differs from the default
        explicit = name in config if isinstance(config, Mapping) else given != _DEFAULTS[name]
        if value is not None and explicit and given != value:
            raise ConfigError(
                f"config {name}={given!r} conflicts with {key}={value!r} (the env id's preset, or "
                f"the keyword): choose the {key} with the id (e.g. OCTScanBacklash-v0, "
                f"OCTScanVision-v0) or the keyword {key}=..., not inside config"
            )


def check_polyline_size(cfg: EnvConfig) -> None:
    """Refuse a polyline whose back-projected length / spacing exceeds ``MAX_PATH_SAMPLES``
    (a vertex that grazes the surface lands far away), before any sample is allocated."""
    if cfg.path.kind != "polyline":
        return
    from octscan_env.sim.kinematics import Kinematics
    from octscan_env.sim.tissue import make_surface

    rays = Kinematics(cfg.robot, cfg.camera).back_project(np.asarray(cfg.path.polyline_px, float))
    lam = make_surface(cfg.surface).intersect_rays(np.zeros_like(rays), rays)  # (V,)
    if not np.all(np.isfinite(lam)):
        return  # make_path names the vertices that miss the surface
    length = float(np.linalg.norm(np.diff(rays * lam[:, None], axis=0), axis=1).sum())  # [mm]
    n = math.floor(length / cfg.path.spacing) + 1
    if n > MAX_PATH_SAMPLES:
        raise ConfigError(
            f"PathConfig: the polyline is {length:.4g} mm long on the surface, {n} samples at "
            f"spacing {cfg.path.spacing} mm; the limit is {MAX_PATH_SAMPLES}"
        )


def resolve_defaults(
    cfg: EnvConfig, robot_defaults: Mapping[str, Any], sensing_defaults: Mapping[str, Any]
) -> EnvConfig:
    """Fill the ``None`` fields of :data:`DEFAULTED` (sensing defaults override the robot's)."""
    defaults = {**robot_defaults, **sensing_defaults}
    for key, (section, name) in DEFAULTED.items():
        sec = getattr(cfg, section)
        if getattr(sec, name) is None:
            cfg = replace(cfg, **{section: replace(sec, **{name: defaults[key]})})
    return cfg
