"""Property test: a random configuration is refused at construction, or it runs 50 finite steps.

Values are drawn per field from the documented ``RANGES`` of each section: inside, on and just
beyond the bounds, far outside, non-finite, of the wrong type or length. No configuration may
construct and then fail (or go non-finite, or leave the observation space) later.
Run ``pytest tests/test_config_property.py -m slow --hypothesis-show-statistics`` for the
500-example version and the counts of refused / run configurations.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

import octscan_env  # registers the ids
import octscan_env.config
from octscan_env.config import EnvConfig
from octscan_env.config.base import interval

SECTIONS = (
    "robot",
    "surface",
    "path",
    "oct",
    "contact",
    "perception",
    "task",
    "reward",
    "backlash",
)
KINDS = {
    ("path", "kind"): ["circle", "line", "ellipse", "polyline", "spiral"],
    ("surface", "kind"): ["plane", "cylinder", "sphere"],
    ("perception", "psi_convention"): ["full", "half", "quarter"],
    ("perception", "psi_sampling"): ["cap", "angle"],
    ("perception", "camera_estimate"): ["true", "commanded", None, "magic"],
    ("task", "schedule"): ["timed", "gated", None, "never"],
    ("backlash", "initial"): ["random", "center", "left"],
}
STEPS = 50


def _cls(name: str) -> type:
    return type(getattr(EnvConfig(), name))


@st.composite
def number(draw: st.DrawFn, spec: str, default: Any) -> Any:
    """A number near the default, on or beyond the interval's bounds, or garbage."""
    lo, hi, _, _ = interval(spec)
    is_int = isinstance(default, int) and not isinstance(default, bool)
    base = float(default) if isinstance(default, int | float) else 1.0
    span = (hi - lo) if math.isfinite(hi - lo) else 1e6
    choice = draw(
        st.sampled_from(["near"] * 12 + ["low", "high", "below", "above", "far", "weird"])
    )
    if choice == "near":
        v = base * draw(st.floats(0.5, 1.5)) + draw(st.floats(-0.05, 0.05)) * min(span, 10.0)
    elif choice == "low":
        v = lo
    elif choice == "high":
        v = hi
    elif choice == "below":
        v = lo - draw(st.sampled_from([1e-9, 1e-3, 1.0]))
    elif choice == "above":
        v = hi + draw(st.sampled_from([1e-9, 1e-3, 1.0]))
    elif choice == "far":
        v = draw(st.sampled_from([1e9, -1e9, 1e300, -1e300, 0.0, -1.0]))
    else:
        return draw(st.sampled_from([math.inf, -math.inf, math.nan, "1.0", None, True, [1.0]]))
    if is_int and draw(st.integers(0, 9)) > 0:  # mostly integers for int fields
        return int(max(min(v, 2**40), -(2**40)))
    return float(v)


def _range_of(cls: type, name: str) -> str | None:
    spec = getattr(cls, "RANGES", {}).get(name, "")
    if not spec or spec[0] not in "[(":
        return None
    cut = max(spec.find("]"), spec.find(")")) + 1
    return spec[:cut]


@st.composite
def field_value(draw: st.DrawFn, section: str, cls: type, name: str, default: Any) -> Any:
    if (section, name) in KINDS:
        return draw(st.sampled_from(KINDS[(section, name)]))
    spec = _range_of(cls, name)
    if spec is None:  # booleans, or constraints in words (unit normals, ...): perturb the default
        if isinstance(default, bool):
            return draw(st.sampled_from([True, False, "yes", 1]))
        if isinstance(default, tuple) and default and isinstance(default[0], float):
            return [c * draw(st.floats(0.5, 1.5)) for c in default]
        return draw(st.just(default))
    if isinstance(default, tuple):
        length = len(default) if draw(st.integers(0, 9)) > 0 else draw(st.sampled_from([0, 1, 3]))
        items = list(default) + [default[-1] if default else 0.0] * max(0, length - len(default))
        out = []
        for item in items[:length]:
            if isinstance(item, tuple):
                out.append([draw(number(spec, c)) for c in item])
            else:
                out.append(draw(number(spec, item)))
        return out
    return draw(number(spec, default if default is not None else 1.0))


@st.composite
def polyline(draw: st.DrawFn) -> list[list[float]]:
    n = draw(st.integers(1, 6))
    return [[draw(st.floats(-50, 770)), draw(st.floats(-50, 620))] for _ in range(n)]


@st.composite
def configs(draw: st.DrawFn) -> tuple[str, dict[str, Any]]:
    env_id = draw(st.sampled_from(["OCTScan-v0", "OCTScanBacklash-v0"]))
    cfg: dict[str, Any] = {}
    for section in draw(st.lists(st.sampled_from(SECTIONS), min_size=1, max_size=3, unique=True)):
        cls = _cls(section)
        defaults = cls()
        names = [f.name for f in dataclasses.fields(cls)]
        chosen = draw(st.lists(st.sampled_from(names), min_size=1, max_size=3, unique=True))
        values = {n: draw(field_value(section, cls, n, getattr(defaults, n))) for n in chosen}
        if section == "path" and values.get("kind") == "polyline":
            values["polyline_px"] = draw(polyline())
        cfg[section] = values
    return env_id, cfg


def _finite_inside(env: gym.Env, obs: dict[str, np.ndarray]) -> bool:
    finite = all(np.isfinite(v).all() for v in obs.values())
    return finite and env.observation_space.contains(obs)


def check_config(env_id: str, cfg: dict[str, Any], seed: int) -> None:
    try:
        env = gym.make(env_id, config=cfg)
    except (ValueError, TypeError) as exc:  # refused at construction: fine
        event(f"refused: {type(exc).__name__}")
        return
    event("constructed and ran 50 steps")
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    assert _finite_inside(env, obs), f"reset observation not finite / inside: {cfg}"
    for _ in range(STEPS):
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        assert math.isfinite(reward), f"non-finite reward {reward} for {cfg}"
        assert _finite_inside(env, obs), f"observation not finite / inside the space for {cfg}"
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()


@settings(
    max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow], database=None
)
@given(configs(), st.integers(0, 2**31 - 1))
# found by test_random_configs: accepted at construction, then a reset drew a 226 mm probe
# (RobotConfig.probe_length <= 200 mm) and raised there; now refused at construction
@example(("OCTScanBacklash-v0", {"backlash": {"probe_length_scale": [0.97, 10.0]}}), 0)
def test_random_configs_fast(case: tuple[str, dict[str, Any]], seed: int) -> None:
    check_config(*case, seed)


@pytest.mark.slow
@settings(
    max_examples=500, deadline=None, suppress_health_check=[HealthCheck.too_slow], database=None
)
@given(configs(), st.integers(0, 2**31 - 1))
def test_random_configs(case: tuple[str, dict[str, Any]], seed: int) -> None:
    check_config(*case, seed)


SECTION_CLASSES = [
    getattr(octscan_env.config, name)
    for name in octscan_env.config.__all__
    if isinstance(getattr(octscan_env.config, name), type)
    and dataclasses.is_dataclass(getattr(octscan_env.config, name))
]


@pytest.mark.parametrize("cls", SECTION_CLASSES, ids=lambda c: c.__name__)
def test_every_number_has_a_documented_range(cls: type) -> None:
    from octscan_env.config.base import numeric_fields

    ranges = getattr(cls, "RANGES", {})
    assert set(numeric_fields(cls)) <= set(ranges), f"{cls.__name__}: fields without a range"
    assert set(ranges) <= {f.name for f in dataclasses.fields(cls)}  # no stale entries
    for spec in ranges.values():
        if spec[0] in "[(":
            lo, hi, _, _ = interval(spec[: max(spec.find("]"), spec.find(")")) + 1])
            assert lo < hi


@pytest.mark.parametrize(
    ("section", "field", "value"),
    [
        ("path", "n_samples", 100_000_000),
        ("path", "spacing", 1e-9),
        ("oct", "range_mm", 1e30),
        ("oct", "contact_tol", 1e30),
        ("task", "e_i_threshold", 1e300),
        ("robot", "dq_max", [1e300] * 5),
        ("contact", "k_tissue", 1e12),
        ("perception", "pixel_noise", 1e9),
    ],
)
def test_out_of_range_message_names_field_and_value(section: str, field: str, value: Any) -> None:
    with pytest.raises(ValueError, match=rf"\.{field} must be in .*got") as exc:
        gym.make("OCTScan-v0", config={section: {field: value}})
    assert repr(value if not isinstance(value, list) else tuple(value)) in str(exc.value)


@pytest.mark.parametrize(
    "path",
    [
        {"kind": "line", "length": 400.0},  # targets far outside the image
        {"kind": "line", "length": 1e9},  # 1e9 samples
        {"kind": "polyline", "polyline_px": [[100, 100], [900, 100]]},  # vertex off the image
        {"kind": "polyline", "polyline_px": [[100, 100, 1], [300, 100, 1]]},  # 3 coordinates
    ],
)
def test_paths_that_cannot_be_scanned_are_refused_at_construction(path: dict[str, Any]) -> None:
    with pytest.raises(ValueError, match=r"PathConfig|path sample"):
        gym.make("OCTScanBacklash-v0", config={"path": path})
