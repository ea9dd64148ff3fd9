"""Validation helpers shared by every config section, and :func:`from_dict`.

Every section is a frozen dataclass whose ``__post_init__`` calls :func:`check_types` (each field
holds a value of its annotated type: integers are integers, floats are finite real numbers,
tuples have their annotated length) and then its own range checks through :func:`require`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

from octscan_env.errors import ConfigError

T = TypeVar("T")


def require(cond: bool, msg: str) -> None:
    """Raise :class:`ConfigError` with ``msg`` unless ``cond``."""
    if not cond:
        raise ConfigError(msg)


def finite(*values: float) -> bool:
    return all(math.isfinite(float(v)) for v in values)


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _type_error(path: str, expected: str, value: Any) -> ConfigError:
    err = ConfigError(f"{path} must be {expected}, got {value!r} ({type(value).__name__})")
    return err


def _check_value(path: str, hint: Any, value: Any) -> None:
    """Raise :class:`ConfigError` unless ``value`` matches ``hint`` (recursively)."""
    origin = typing.get_origin(hint)
    if hint is Any:
        return
    if origin in (typing.Union, types.UnionType):
        arms = typing.get_args(hint)
        if value is not None and type(None) in arms:  # an optional field given a value: its
            arms = tuple(a for a in arms if a is not type(None))  # errors, not "must be None"
            optional = " (or None)"
        else:
            optional = ""
        errors = []
        for arm in arms:
            try:
                _check_value(path, arm, value)
                return
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(" or ".join(errors) + optional)
    if hint is type(None):
        if value is not None:
            raise _type_error(path, "None", value)
        return
    if hint is bool:
        if not isinstance(value, bool):
            raise _type_error(path, "a bool", value)
        return
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise _type_error(path, "an integer", value)
        return
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise _type_error(path, "a real number", value)
        if not math.isfinite(float(value)):
            raise ConfigError(f"{path} must be finite, got {value!r}")
        return
    if hint is str:
        if not isinstance(value, str):
            raise _type_error(path, "a string", value)
        return
    if origin in (dict, Mapping):
        if not isinstance(value, Mapping):
            raise _type_error(path, "a mapping", value)
        return
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, tuple):
            raise _type_error(path, "a tuple (a list in YAML/JSON)", value)
        if len(args) == 2 and args[1] is Ellipsis:
            for i, v in enumerate(value):
                _check_value(f"{path}[{i}]", args[0], v)
            return
        if len(value) != len(args):
            raise ConfigError(f"{path} must have {len(args)} elements, got {len(value)}: {value!r}")
        for i, (a, v) in enumerate(zip(args, value, strict=True)):
            _check_value(f"{path}[{i}]", a, v)
        return
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        if not isinstance(value, hint):
            raise _type_error(path, f"a {hint.__name__}", value)
        return
    if isinstance(hint, type) and not isinstance(value, hint):  # pragma: no cover - other types
        raise _type_error(path, hint.__name__, value)


def require_int(name: str, value: Any) -> None:
    """:class:`ConfigError` unless ``value`` is an integer (not a bool): the check of a field
    annotated ``int``, for plain function arguments."""
    _check_value(name, int, value)


def check_types(obj: Any) -> None:
    """Check every field of dataclass ``obj`` against its annotation (see module docstring),
    then against the documented interval of its class's ``RANGES`` table (:func:`check_ranges`)."""
    cls = type(obj)
    for name, hint in _hints(cls).items():
        if name in cls.__dataclass_fields__:
            _check_value(f"{cls.__name__}.{name}", hint, getattr(obj, name))
    check_ranges(obj)


@functools.cache
def interval(spec: str) -> tuple[float, float, bool, bool]:
    """``"(0, 1e4]"`` -> (low, high, low_open, high_open); ``inf`` allowed as a bound."""
    text = spec.strip()
    if len(text) < 5 or text[0] not in "[(" or text[-1] not in "])" or "," not in text:
        raise ValueError(f"bad interval {spec!r}")
    lo, hi = (float(v) for v in text[1:-1].split(","))
    return lo, hi, text[0] == "(", text[-1] == ")"


def _inside(value: float, spec: str) -> bool:
    lo, hi, lo_open, hi_open = interval(spec)
    above = value > lo if lo_open else value >= lo
    below = value < hi if hi_open else value <= hi
    return above and below


def require_in(name: str, value: Any, kind: type, spec: str) -> None:
    """:class:`ConfigError` unless ``value`` is a ``kind`` (``int``: an integer; ``float``: a finite
    real; never a bool) in the interval ``spec`` (``"(0, inf)"``): the checks of a field and of
    its ``RANGES`` entry, for plain values."""
    _check_value(name, kind, value)
    if not _inside(float(value), spec):
        lo, hi, lo_open, _ = interval(spec)
        bound = f"{'>' if lo_open else '>='} {lo:g}" if hi == math.inf else f"in {spec}"
        raise ConfigError(f"{name} must be {bound}, got {value!r}")


def _numbers(value: Any) -> list[float]:
    """The numbers in a (nested tuple of) numbers, or None; non-numbers are skipped."""
    if isinstance(value, tuple):
        return [x for v in value for x in _numbers(v)]
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        return [float(value)]
    return []


def check_ranges(obj: Any) -> None:
    """Every number of each field named in ``type(obj).RANGES`` (element-wise for tuples) lies in
    its interval, written like ``"(0, 1e4]"`` with the unit after it: ``"(0, 1e4] mm"``; an entry
    in words (``"unit vector"``) documents a constraint the section's ``__post_init__`` checks."""
    cls = type(obj)
    for name, spec in getattr(cls, "RANGES", {}).items():
        if not spec or spec[0] not in "[(":  # documented in words, checked by the section itself
            continue
        cut = max(spec.find("]"), spec.find(")")) + 1
        bounds, unit = spec[:cut], spec[cut:].strip()
        for v in _numbers(getattr(obj, name)):
            if not _inside(v, bounds):
                value = getattr(obj, name)
                raise ConfigError(
                    f"{cls.__name__}.{name} must be in {bounds}{' ' + unit if unit else ''}, "
                    f"got {value!r}"
                )


def numeric_fields(cls: type) -> list[str]:
    """Fields of dataclass ``cls`` whose annotation holds int or float (for the RANGES test)."""
    out = []
    for name, hint in _hints(cls).items():
        if name in cls.__dataclass_fields__ and _has_number(hint):
            out.append(name)
    return out


def _has_number(hint: Any) -> bool:
    if hint in (int, float):
        return True
    return any(_has_number(a) for a in typing.get_args(hint) if a is not Ellipsis)


def _dataclass_of(hint: Any) -> type | None:
    """The dataclass type in ``hint`` (``X`` or ``X | None``), if any."""
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return hint
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        for arm in typing.get_args(hint):
            if isinstance(arm, type) and dataclasses.is_dataclass(arm):
                return arm
    return None


def _convert(hint: Any, value: Any) -> Any:
    """Plain (YAML/JSON) value -> the annotated type: nested dicts to dataclasses, lists to tuples."""
    sub = _dataclass_of(hint)
    if sub is not None and (isinstance(value, Mapping) or value is None):
        return from_dict(sub, value)
    if typing.get_origin(hint) in (typing.Union, types.UnionType) and isinstance(value, list):
        # an optional tuple (``tuple[float, ...] | None``): a YAML/JSON list is its tuple
        tuples = [a for a in typing.get_args(hint) if typing.get_origin(a) is tuple]
        if tuples:
            hint = tuples[0]
    if typing.get_origin(hint) is tuple and isinstance(value, list | tuple):
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v) for v in value)
        if len(args) == len(value):
            return tuple(_convert(a, v) for a, v in zip(args, value, strict=True))
        return tuple(value)
    return value


def from_dict(cls: type[T], data: Mapping[str, Any] | T | None) -> T:
    """Build dataclass ``cls`` from a nested mapping; the nesting follows the field types.

    Unknown keys, and missing keys of fields without a default, are rejected at every level
    (:class:`ConfigError`); lists become tuples.
    """
    if isinstance(data, cls):
        return data
    if data is not None and not isinstance(data, Mapping):
        raise ConfigError(
            f"{cls.__name__} expects a mapping (or a {cls.__name__}), got {type(data).__name__}"
        )
    data = {} if data is None else data
    fields = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(str(k) for k in set(data) - fields)
    if unknown:
        raise ConfigError(f"unknown {cls.__name__} keys {unknown}; valid keys are {sorted(fields)}")
    required = [
        f.name
        for f in dataclasses.fields(cls)  # type: ignore[arg-type]
        if f.init and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]
    missing = [k for k in required if k not in data]
    if missing:
        raise ConfigError(
            f"{cls.__name__} needs the keys {missing} (required, no default); "
            f"got {sorted(str(k) for k in data)}"
        )
    hints = _hints(cls)
    return cls(**{k: _convert(hints[k], v) for k, v in data.items()})


def replace(obj: T, **changes: Any) -> T:
    """:func:`dataclasses.replace` with plain values converted as in :func:`from_dict`."""
    hints = _hints(type(obj))
    fields = {f.name for f in dataclasses.fields(obj)}
    unknown = sorted(set(changes) - fields)
    if unknown:
        raise ConfigError(
            f"unknown {type(obj).__name__} keys {unknown}; valid keys are {sorted(fields)}"
        )
    return dataclasses.replace(obj, **{k: _convert(hints[k], v) for k, v in changes.items()})  # type: ignore[type-var]
