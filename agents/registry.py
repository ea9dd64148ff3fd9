"""Shipped agents by name: ``list_models()`` and ``resolve_model("residual_sac")``.

The shipped agents are the ``agents/models/*.agent.zip`` archives (package data, found with
:mod:`importlib.resources`, so names work from any directory). A model's name is its file name
without ``.agent.zip``; :data:`ALIASES` adds the short names users know (``residual_sac`` is
the committed residual SAC agent trained on ``OCTScanBacklash-v0``).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

from agents.agent_file import AGENT_SUFFIX, read_metadata
from agents.errors import UnknownModelError

ALIASES: dict[str, str] = {
    "residual_sac": "residual_sac_backlash",
    "dagger": "dagger_backlash",
    "residual_sac_vision": "residual_sac_backlash_vision",
    "pure_sac": "pure_sac_backlash",
    "residual_sac_random": "residual_sac_backlash_random",
}


def models_dir() -> Path:
    """The directory of the shipped ``.agent.zip`` files (installed or source tree)."""
    d = resources.files("agents").joinpath("models")
    if not isinstance(d, Path):  # e.g. a zipped install: not supported for model files
        raise UnknownModelError(f"agents/models is not a directory on disk ({d})")
    return d


def shipped() -> dict[str, Path]:
    """Name -> path of every shipped agent, sorted by name."""
    files = sorted(models_dir().glob(f"*{AGENT_SUFFIX}"))
    return {f.name.removesuffix(AGENT_SUFFIX): f for f in files}


def _aliases_of(name: str) -> list[str]:
    return sorted(a for a, n in ALIASES.items() if n == name)


def list_models() -> list[dict[str, Any]]:
    """One summary per shipped agent, read from the archives' metadata (no torch import)."""
    out = []
    for name, path in shipped().items():
        meta = read_metadata(path)
        out.append(
            {
                "name": name,
                "aliases": _aliases_of(name),
                "env_id": meta["env_id"],
                "algo": meta["algo"],
                "residual": meta["residual"],
                "scale": meta["scale"],
                "timesteps": meta.get("timesteps"),
                "wall_time_s": meta.get("wall_time_s"),
                "held_out": meta.get("held_out"),
                "training_command": meta.get("training_command"),
                "path": str(path),
                "size_bytes": path.stat().st_size,
            }
        )
    return out


def _looks_like_path(s: str) -> bool:
    return s.endswith(".zip") or "/" in s or "\\" in s


def resolve_model(name_or_path: str | Path) -> Path:
    """An existing file path as is, else a shipped agent's name or alias -> its archive path."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    key = str(name_or_path)
    models = shipped()
    name = ALIASES.get(key, key)
    if name in models:
        return models[name]
    if isinstance(name_or_path, Path) or _looks_like_path(key):
        raise FileNotFoundError(f"no model file {p}")
    known = sorted([*models, *(a for a, n in ALIASES.items() if n in models)])
    raise UnknownModelError(f"unknown model {key!r}; shipped models: {known} (or give a file path)")


__all__ = ["ALIASES", "UnknownModelError", "list_models", "models_dir", "resolve_model", "shipped"]
