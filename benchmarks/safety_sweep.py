"""Safety sweep: the paper's QP servo against ours (safety layer) under the issue-9 disturbances.

Usage: python benchmarks/safety_sweep.py [--episodes 40] [--seed 10000] [--scenarios ...]
[--servos paper safe] [--out docs/results/safety_sweep.json] [--table1 N] [--jobs 2]
[--config '{"surface": {...}, "path": {...}}']

Per scenario (``OCTScanBacklash-v0`` with its defaults unless noted, gated schedule, held-out
seeds) and servo:
episodes with a safety violation (indentation or shaft penetration > delta_max) and their seeds,
the deepest indentation / shaft penetration, the image error of the tracking phase (mean over
episodes of the per-episode mean), coverage and how many episodes finished the path. ``--config``
(JSON: an ``EnvConfig`` mapping, e.g. another scene's ``surface`` and ``path``) is given to every
scenario's env as ``config=``.
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

import gymnasium as gym
import numpy as np

import octscan_env  # noqa: F401  (registers the ids)
from agents.cli.common import (
    atomic_output,
    check_run,
    json_safe,
    non_negative_int,
    positive_int,
    seed_int,
)
from baselines.rollout import run_episode
from baselines.servo import QPVisualServo
from octscan_env.errors import OctscanError

SCENARIOS: dict[str, tuple[str, dict[str, Any]]] = {
    "backlash": ("OCTScanBacklash-v0", {}),
    "dropout_0.3": ("OCTScanBacklash-v0", {"dropout_prob": 0.3}),
    "dropout_0.5": ("OCTScanBacklash-v0", {"dropout_prob": 0.5}),
    "pixel_noise_2": ("OCTScanBacklash-v0", {"pixel_noise": 2.0}),
    "psi_84": ("OCTScanBacklash-v0", {"psi_deg": 84.0}),
    "latency_1": ("OCTScanBacklash-v0", {"backlash": {"sensing_latency": 1}}),
    "ideal": ("OCTScan-v0", {}),
    "ideal_dropout_0.3": ("OCTScan-v0", {"dropout_prob": 0.3}),
    "ideal_latency_1": ("OCTScan-v0", {"backlash": {"sensing_latency": 1}}),
    "ideal_psi_62": ("OCTScan-v0", {"psi_deg": 62.0}),
    "ideal_psi_84": ("OCTScan-v0", {"psi_deg": 84.0}),
}


def run(
    env_id: str,
    kwargs: dict[str, Any],
    servo: str,
    episodes: int,
    seed: int,
    config: dict[str, Any] | None = None,
) -> dict:
    """One scenario with one servo (``paper`` or ``safe``); ``config``: the env's ``config=``."""
    env = gym.make(env_id, **kwargs, **({} if config is None else {"config": config}))
    pol = QPVisualServo.from_env(env, safety=servo == "safe")
    seeds, img, cov, fin, ind, shaft, cmd, steps = [], [], [], [], [], [], [], []
    t0 = time.perf_counter()
    for k in range(episodes):
        rec = run_episode(env, pol, seed + k)
        if rec.safety_violations:
            seeds.append(seed + k)
        e = rec.tracking_errors("image_px")
        img.append(float(e.mean()) if len(e) else float("nan"))
        cov.append(rec.coverage)
        fin.append(rec.finished)
        ind.append(rec.max_indentation)
        shaft.append(rec.max_shaft_penetration)
        cmd.append(rec.max_commanded_penetration)
        steps.append(rec.steps)
    env.close()
    return {
        "safety_violations": len(seeds),
        "violation_seeds": seeds,
        "image_px_mean": float(np.nanmean(img)),
        "coverage_mean": float(np.mean(cov)),
        "finished": int(np.sum(fin)),
        "max_indentation_mm": float(np.max(ind)),
        "max_shaft_penetration_mm": float(np.max(shaft)),
        "max_commanded_penetration_mm": float(np.max(cmd)),
        "steps_mean": float(np.mean(steps)),
        "wall_s": time.perf_counter() - t0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=positive_int, default=40, help="episodes per run")
    ap.add_argument("--seed", type=seed_int, default=10_000, help="first env seed")
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=list(SCENARIOS))
    ap.add_argument("--servos", nargs="+", default=["paper", "safe"], choices=["paper", "safe"])
    ap.add_argument("--out", default=None, help="JSON file for the results")
    ap.add_argument(
        "--table1", type=non_negative_int, default=0, help="also Table I, N episodes per row"
    )
    ap.add_argument(
        "--jobs", type=positive_int, default=1, help="scenario runs in parallel (processes)"
    )
    ap.add_argument(
        "--config",
        type=json.loads,
        default=None,
        help="JSON EnvConfig mapping for every scenario's env (e.g. a scene's surface and path)",
    )
    args = ap.parse_args()
    if args.config is not None and not isinstance(args.config, dict):
        ap.error(f"--config must be a JSON object, got {args.config!r}")
    check_run(ap, args.seed, args.episodes, args.out)  # before the runs, which take minutes
    if args.config is not None and not args.table1:  # a bad config: one line, before any run
        for name in args.scenarios:
            env_id, kwargs = SCENARIOS[name]
            try:
                gym.make(env_id, **kwargs, config=args.config).close()
            except (OctscanError, TypeError, ValueError) as e:
                ap.error(f"--config (scenario {name}): {e}")
    results: dict[str, Any] = {}
    if args.table1:
        from baselines.table1 import format_table1, table1

        for servo in args.servos:
            res = table1(episodes=args.table1, servo=servo, progress=False)
            print(format_table1(res), flush=True)
            results[f"table1_{servo}"] = res
        args.scenarios = []
    tasks = [(name, servo) for name in args.scenarios for servo in args.servos]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = {
            pool.submit(run, *SCENARIOS[name], servo, args.episodes, args.seed, args.config): (
                name,
                servo,
            )
            for name, servo in tasks
        }
        for fut in as_completed(futures):
            name, servo = futures[fut]
            r = fut.result()
            env_id, kwargs = SCENARIOS[name]
            results.setdefault(name, {"env_id": env_id, "kwargs": kwargs})[servo] = r
            _write(args, results)  # after every run: a partial sweep is kept
            print(
                f"{name:>18} {servo:>5}: violations {r['safety_violations']:>2}/{args.episodes} "
                f"{r['violation_seeds'][:8]} image {r['image_px_mean']:.2f} px, coverage "
                f"{r['coverage_mean']:.3f}, finished {r['finished']}, max indentation "
                f"{r['max_indentation_mm']:.2f} mm, shaft {r['max_shaft_penetration_mm']:.2f} mm "
                f"({r['wall_s']:.0f} s)",
                flush=True,
            )
    for servo in args.servos:  # latency: error with one step of latency over the error without
        for base, lat in (("backlash", "latency_1"), ("ideal", "ideal_latency_1")):
            if base in results and lat in results and servo in results[lat]:
                ratio = results[lat][servo]["image_px_mean"] / results[base][servo]["image_px_mean"]
                results[lat][servo]["image_ratio_to_no_latency"] = ratio
                print(f"latency ratio ({servo}, {base}): {ratio:.2f}")
    _write(args, results)
    if args.out is not None:
        print("wrote", args.out)


def _write(args: argparse.Namespace, results: dict[str, Any]) -> None:
    if args.out is None:
        return
    meta = {"episodes": args.episodes, "seed": args.seed, "date": time.strftime("%Y-%m-%d")}
    if args.config is not None:
        meta["config"] = args.config
    text = json.dumps(json_safe({"meta": meta, "scenarios": results}), indent=2, allow_nan=False)
    with atomic_output(args.out) as tmp:
        tmp.write_text(text + "\n")


if __name__ == "__main__":
    main()
