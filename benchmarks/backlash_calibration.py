"""Calibration of OCTScanBacklash-v0: QP-servo image errors on the gated circle (tracking phase).

Usage: python benchmarks/backlash_calibration.py [--episodes 20] [--seed 10000] [--scale 1.0 ...]
[--no-model-errors] [--pixel-noise PX] [--camera-estimate board|commanded|true] [--latency 0|1]

``--scale`` multiplies the default width ranges (to see the sensitivity). Prints, per scale, the
mean over episodes of the per-episode mean image error (tracking phase), the mean and the worst
of the per-episode maxima, coverage and steps (the paper's servo). Results are in the ``OCTScanEnv`` docstring (octscan_env/envs/octscan.py).
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import gymnasium as gym
import numpy as np

import octscan_env  # noqa: F401  (registers the ids)
from agents.cli.common import check_run, finite_float, json_safe, positive_int, seed_int
from baselines.servo import QPVisualServo
from octscan_env.config import BacklashConfig
from octscan_env.errors import OctscanError


def make_env(
    scale: float, model_errors: bool, latency: int, env_kwargs: dict | None = None
) -> gym.Env:
    """OCTScanBacklash-v0 with the width ranges times ``scale`` (a bad value: ConfigError)."""
    base = BacklashConfig()
    cfg = dataclasses.replace(
        base,
        width_low=tuple(scale * w for w in base.width_low),
        width_high=tuple(scale * w for w in base.width_high),
        sensing_latency=latency,
    )
    if not model_errors:
        ideal = BacklashConfig.ideal()
        cfg = dataclasses.replace(
            cfg,
            bend_length_scale=ideal.bend_length_scale,
            probe_length_scale=ideal.probe_length_scale,
            jc_gain_scale=ideal.jc_gain_scale,
            jc_rotation=ideal.jc_rotation,
        )
    return gym.make("OCTScanBacklash-v0", backlash=cfg, **(env_kwargs or {}))


def run(
    episodes: int,
    seed: int,
    scale: float,
    model_errors: bool,
    latency: int,
    env_kwargs: dict | None = None,
) -> dict[str, float]:
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    env = make_env(scale, model_errors, latency, env_kwargs)
    pol = QPVisualServo.from_env(
        env, safety=False
    )  # the paper's servo: the calibration is of the env
    means, maxes, covs, steps, allerr = [], [], [], [], []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        pol.reset()
        errs: list[float] = []
        k = 0
        while True:
            a, _ = pol.predict(obs)
            obs, _, te, tr, info = env.step(a)
            k += 1
            if info["tracking"]:
                errs.append(info["errors"]["image_px"])
            if te or tr:
                break
        e = np.asarray(errs) if errs else np.array([np.nan])
        means.append(float(e.mean()))
        maxes.append(float(e.max()))
        covs.append(info["coverage"])
        steps.append(k)
        allerr.extend(errs)
    return {
        "mean_px": float(np.mean(means)),
        "mean_px_sd": float(np.std(means, ddof=1)) if episodes > 1 else 0.0,
        "max_px_mean": float(np.mean(maxes)),
        "max_px_all": float(np.max(maxes)),
        "p95_px": float(np.percentile(allerr, 95)) if allerr else float("nan"),
        "coverage": float(np.mean(covs)),
        "steps": float(np.mean(steps)),
        "finished_frac": float(np.mean([s < 600 for s in steps])),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=positive_int, default=20, help="episodes per scale")
    ap.add_argument("--seed", type=seed_int, default=10_000, help="first env seed")
    ap.add_argument(
        "--scale", type=finite_float, nargs="+", default=[1.0], help="width range factors"
    )
    ap.add_argument("--no-model-errors", action="store_true")
    ap.add_argument("--latency", type=int, choices=[0, 1], default=0, help="sensing latency")
    ap.add_argument("--pixel-noise", type=finite_float, default=None, help="[px]")
    ap.add_argument("--camera-estimate", choices=["board", "commanded", "true"], default=None)
    args = ap.parse_args()
    check_run(ap, args.seed, args.episodes)
    kw: dict = {} if args.pixel_noise is None else {"pixel_noise": args.pixel_noise}
    if args.camera_estimate is not None:
        kw["camera_estimate"] = args.camera_estimate
    for s in args.scale:  # a bad value fails here, in one line, before any episode
        try:
            make_env(s, not args.no_model_errors, args.latency, kw).close()
        except OctscanError as e:
            ap.error(f"{e} (with --scale {s:g})")
    for s in args.scale:
        r = run(args.episodes, args.seed, s, not args.no_model_errors, args.latency, kw)
        row = {"scale": s, **{k: round(v, 3) for k, v in r.items()}}
        print(json.dumps(json_safe(row), allow_nan=False))


if __name__ == "__main__":
    main()
