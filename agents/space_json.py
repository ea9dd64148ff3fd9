"""Gymnasium ``Box`` / ``Dict``-of-``Box`` spaces <-> JSON (for agent archives' metadata)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium import spaces

from agents.errors import AgentFileError

# [elements] bound on a space read from a file (all of a Dict's parts): a memory guard; the
# shipped agents' observations have ~50
MAX_SPACE_SIZE = 10**7


def _num(v: float) -> float | str:
    return float(v) if math.isfinite(v) else str(float(v))  # JSON has no inf: "inf" / "-inf"


def _bound(x: np.ndarray) -> Any:
    """A Box bound as one number when uniform, else a nested list (infinities as strings)."""
    flat = np.unique(x)
    if flat.size == 1:
        return _num(flat[0])
    return np.vectorize(_num, otypes=[object])(x.astype(float)).tolist()


def space_to_json(space: spaces.Space) -> dict[str, Any]:
    """``Box`` / ``Dict`` of ``Box`` -> JSON (Dict keys kept in order as ``[key, space]`` pairs)."""
    if isinstance(space, spaces.Box):
        return {
            "type": "Box",
            "shape": list(space.shape),
            "dtype": str(space.dtype),
            "low": _bound(space.low),
            "high": _bound(space.high),
        }
    if isinstance(space, spaces.Dict):
        return {"type": "Dict", "spaces": [[k, space_to_json(s)] for k, s in space.spaces.items()]}
    raise AgentFileError(f"only Box and Dict-of-Box spaces are supported, got {space}")


def space_from_json(d: Any, where: str = "space") -> spaces.Space:
    """Inverse of :func:`space_to_json`; raises :class:`AgentFileError` on a malformed entry,
    or a space of more than :data:`MAX_SPACE_SIZE` elements (all of a Dict's parts together)."""
    return _space_from_json(d, where, [0])


def _space_from_json(d: Any, where: str, used: list[int]) -> spaces.Space:
    """``used[0]``: the elements of the spaces read so far (bounded before any allocation)."""
    try:
        if d["type"] == "Box":
            shape = tuple(int(s) for s in d["shape"])
            if any(s < 0 for s in shape):
                raise ValueError(f"negative dimension in shape {list(shape)}")
            used[0] += math.prod(shape)
            if used[0] > MAX_SPACE_SIZE:
                raise AgentFileError(
                    f"{where} in the metadata is too large (shape {list(shape)}; more than "
                    f"{MAX_SPACE_SIZE} elements in all, a memory guard): the file is corrupt "
                    "or not an octscan agent"
                )
            dtype = np.dtype(d["dtype"])
            if dtype.kind != "f":
                raise ValueError(f"dtype {dtype} is not floating")
            low = np.broadcast_to(np.asarray(d["low"], dtype=dtype), shape)
            high = np.broadcast_to(np.asarray(d["high"], dtype=dtype), shape)
            return spaces.Box(low, high, shape, dtype=dtype)
        if d["type"] == "Dict":
            pairs = [(str(k), _space_from_json(s, f"{where}[{k!r}]", used)) for k, s in d["spaces"]]
            out = spaces.Dict(pairs)
            if list(out.spaces) != [k for k, _ in pairs]:
                raise ValueError("gymnasium reordered the Dict keys")
            return out
        raise ValueError(f"unknown space type {d['type']!r}")
    except AgentFileError:
        raise
    except (KeyError, TypeError, ValueError) as exc:
        raise AgentFileError(f"malformed {where} in the metadata: {exc!r}") from exc


def same_layout(a: spaces.Space, b: spaces.Space) -> bool:
    """Same type, Dict keys (in order), shapes, dtypes and bounds (other space types: ``==``)."""
    try:
        return space_to_json(a) == space_to_json(b)
    except AgentFileError:
        return bool(a == b)


__all__ = ["MAX_SPACE_SIZE", "same_layout", "space_from_json", "space_to_json"]
