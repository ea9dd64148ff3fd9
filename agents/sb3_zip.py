"""Plain SB3 ``model.save`` zips: pickled, so loaded only on explicit trust.

SB3 stores the spaces, schedules and policy class cloudpickled in the zip's ``data`` member;
``SAC.load`` & co. unpickle them, and unpickling runs whatever code the file's author chose.
:func:`load_sb3_zip` therefore refuses unless ``trust_pickle=True``; convert trusted files once
with ``benchmarks/convert_models.py`` into pickle-free ``.agent.zip`` archives.
"""

from __future__ import annotations

import json
import warnings
import zipfile
from pathlib import Path
from typing import Any

from agents.agent_file import METADATA, zip_members
from agents.errors import AgentFileError, PickleRefusedError

DEFAULT_SCALE = 0.5  # agents.train.DEFAULTS["scale"], assumed when no metadata JSON is found
# keys of an SB3 zip's ``data`` JSON that tell the algorithm (read as plain JSON, no unpickling)
ALGO_MARKERS: tuple[tuple[str, str], ...] = (
    ("clip_range", "ppo"),
    ("target_policy_noise", "td3"),
    ("target_entropy", "sac"),
)


def sidecar_path(model_path: str | Path) -> Path:
    """``PATH.json`` next to ``PATH.zip`` (written by :func:`agents.train.train`)."""
    p = Path(model_path)
    return p.with_suffix(".json") if p.suffix == ".zip" else p.with_name(p.name + ".json")


def is_sb3_zip(path: str | Path) -> bool:
    """An SB3 ``model.save`` zip (``data`` + ``policy.pth``): loading it unpickles."""
    names = set(zip_members(path))
    return METADATA not in names and {"data", "policy.pth"} <= names


def require_sb3_zip(path: str | Path) -> None:
    """Raise :class:`AgentFileError` unless ``path`` is an SB3 zip (checked before any refusal:
    a zip that is no model at all is not "a plain SB3 zip")."""
    if not is_sb3_zip(path):
        raise AgentFileError(
            f"{path} is neither an .agent.zip archive nor an SB3 model zip (model.save writes "
            "'data' and 'policy.pth' members); give an agent file saved by octscan"
        )


def refusal(path: str | Path) -> str:
    """The message refusing to unpickle the SB3 zip ``path`` without explicit trust."""
    return (
        f"{path} is a plain SB3 zip: loading it unpickles objects, which can run arbitrary code. "
        "Load it only if you trust its origin: pass --trust-pickle (CLI) or trust_pickle=True, "
        "or convert it once with benchmarks/convert_models.py into a pickle-free .agent.zip"
    )


def sb3_data(path: str | Path) -> dict[str, Any]:
    """The ``data`` JSON of an SB3 zip, read as plain JSON: its pickled entries stay strings."""
    with zipfile.ZipFile(path) as zf:
        try:
            return dict(json.loads(zf.read("data").decode("utf-8")))
        except (KeyError, UnicodeDecodeError, json.JSONDecodeError, TypeError, ValueError) as exc:
            raise AgentFileError(f"{path}: unreadable SB3 'data' member ({exc})") from exc


def algo_from_data(path: str | Path, data: dict[str, Any] | None = None) -> str:
    """The algorithm of an SB3 zip from the keys of its ``data`` JSON (no unpickling)."""
    data = sb3_data(path) if data is None else data
    for key, algo in ALGO_MARKERS:
        if key in data:
            return algo
    raise AgentFileError(f"{path}: cannot tell whether this SB3 zip is SAC, TD3 or PPO")


def sb3_metadata(path: str | Path) -> dict[str, Any] | None:
    """The sidecar metadata JSON of an SB3 zip, or ``None`` when there is none."""
    side = sidecar_path(path)
    if not side.exists():
        return None
    try:
        meta = json.loads(side.read_text())
    except json.JSONDecodeError as exc:
        raise AgentFileError(f"{side} is not valid JSON ({exc})") from exc
    for key in ("algo", "scale", "residual"):
        if key not in meta:
            raise AgentFileError(f"metadata {side} lacks {key!r}")
    return meta


def load_sb3_zip(path: str | Path, trust_pickle: bool = False) -> tuple[Any, dict[str, Any]]:
    """``(model, metadata)`` of a pickled SB3 zip; refuses unless ``trust_pickle``.

    Metadata comes from the sidecar JSON when present, else from the zip itself: algorithm from
    the ``data`` keys, ``residual`` from a ``base_action`` key in the observation space, and the
    default ``scale`` (with a warning).
    """
    from agents.residual import algo_class

    p = Path(path)
    require_sb3_zip(p)
    if not trust_pickle:
        raise PickleRefusedError(refusal(p))
    warnings.warn(
        f"loading {p} with pickle (trust_pickle=True): a malicious file could run arbitrary "
        "code; prefer a pickle-free .agent.zip (benchmarks/convert_models.py)",
        stacklevel=2,
    )
    meta = sb3_metadata(p)
    algo = meta["algo"] if meta is not None else algo_from_data(p)
    model = algo_class(algo).load(str(p), device="cpu")
    if meta is None:
        keys = list(getattr(model.observation_space, "spaces", {}))
        meta = {
            "algo": algo,
            "residual": "base_action" in keys,
            "scale": DEFAULT_SCALE,
            "env_id": None,
            "feature_keys": keys,
            "metadata_source": f"inferred from {p.name} (no {sidecar_path(p).name})",
        }
        warnings.warn(
            f"no metadata {sidecar_path(p).name} next to {p.name}: algo {algo!r} and "
            f"residual={meta['residual']} read from the zip, scale={DEFAULT_SCALE} assumed",
            stacklevel=2,
        )
    return model, meta


__all__ = [
    "DEFAULT_SCALE",
    "algo_from_data",
    "is_sb3_zip",
    "load_sb3_zip",
    "refusal",
    "require_sb3_zip",
    "sb3_data",
    "sb3_metadata",
    "sidecar_path",
]
