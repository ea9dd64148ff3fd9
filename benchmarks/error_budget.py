"""Error budget of OCTScanBacklash-v0: where the QP servo's image error comes from.

Usage: python benchmarks/error_budget.py [--episodes 20] [--seed 10000]
[--out docs/results/error_budget.json]

Switches the env's three error sources off one at a time and together (measurement noise: the
marker pixel noise and the joint/camera estimate noise; tendon backlash; the robot model errors)
and runs the default QP servo, and the QP servo behind the complementary image filter
(:class:`baselines.image_filter.FilteredServo`, gain 0.25), on the gated circle. It bounds what a
learned correction can reach: issue 11's 70 % below the QP servo is 0.8 px.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import gymnasium as gym

import octscan_env  # noqa: F401  (registers the ids)
from agents.cli.common import (
    atomic_output,
    check_run,
    json_safe,
    positive_int,
    seed_int,
)
from baselines.image_filter import FilteredServo
from baselines.rollout import evaluate
from baselines.servo import QPVisualServo

_ZERO5 = (0.0,) * 5
_NO_NOISE: dict[str, Any] = {"pixel_noise": 0.0, "q_noise": _ZERO5}
_NO_BACKLASH = {"width_low": _ZERO5, "width_high": _ZERO5}
_NO_MODEL_ERRORS = {
    "bend_length_scale": (1.0, 1.0),
    "probe_length_scale": (1.0, 1.0),
    "jc_gain_scale": (1.0, 1.0),
    "jc_rotation": (0.0, 0.0),
}
SETTINGS: dict[str, dict[str, Any]] = {
    "all three (the env's defaults)": {},
    "no measurement noise": _NO_NOISE,
    "no backlash, no model errors (noise only)": {
        "config": {"backlash": {**_NO_BACKLASH, **_NO_MODEL_ERRORS}}
    },
    "no noise, no backlash (model errors only)": {
        **_NO_NOISE,
        "config": {"backlash": _NO_BACKLASH},
    },
    "none": {**_NO_NOISE, "config": {"backlash": {**_NO_BACKLASH, **_NO_MODEL_ERRORS}}},
}
FILTER_GAIN = 0.25  # [-] weight of a new measurement in the filtered rows


def _policies() -> dict[str, Any]:
    return {
        "qp": lambda env: QPVisualServo.from_env(env),
        f"qp + image filter {FILTER_GAIN}": lambda env: FilteredServo(
            QPVisualServo.from_env(env), FILTER_GAIN
        ),
    }


def error_budget(episodes: int, seed: int) -> list[dict[str, Any]]:
    """One row per (setting, policy): mean image error [px] with its 95 % interval, coverage."""
    rows = []
    for name, kw in SETTINGS.items():
        for policy, make_policy in _policies().items():
            m, _ = evaluate(
                lambda kw=kw: gym.make("OCTScanBacklash-v0", **kw),
                make_policy,
                episodes,
                seed,
                progress=True,
                desc=f"{name} / {policy}",
            )
            rows.append(
                {
                    "setting": name,
                    "policy": policy,
                    "image_px": m["image_px"]["avg"],
                    "image_px_ci95": m["image_px"]["ci95"],
                    "coverage": m["coverage"]["avg"],
                }
            )
            print(json.dumps(rows[-1]), flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=positive_int, default=20, help="episodes per row")
    ap.add_argument("--seed", type=seed_int, default=10000, help="first env seed")
    ap.add_argument("--out", default="docs/results/error_budget.json", help="JSON of the rows")
    args = ap.parse_args()
    check_run(ap, args.seed, args.episodes, args.out)  # before the episodes, which take minutes
    rows = error_budget(args.episodes, args.seed)
    data = {"episodes": args.episodes, "seed": args.seed, "rows": rows}
    text = json.dumps(json_safe(data), indent=1, allow_nan=False)
    with atomic_output(args.out) as tmp:
        tmp.write_text(text + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
