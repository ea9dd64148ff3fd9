"""Script: per-stage latency of the vision pipeline and OCTScanVision-v0 throughput, on one core.

Run: ``python benchmarks/bench_vision.py [--runs 5] [--steps 300] [--surface plane cylinder]
[--accuracy 3]``
(library: ``baselines.bench_vision``; also ``octscan bench --vision``).
"""

from __future__ import annotations

import argparse
import json

from agents.cli.common import json_safe, non_negative_int, positive_int, seed_int
from baselines.bench_vision import bench_vision

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=positive_int, default=5, help="runs (medians are reported)")
    ap.add_argument("--steps", type=positive_int, default=300, help="steps per run")
    ap.add_argument("--seed", type=seed_int, default=0, help="first env seed")
    ap.add_argument(
        "--surface",
        nargs="+",
        choices=["plane", "cylinder"],
        default=["plane", "cylinder"],
        help="scenes",
    )
    ap.add_argument(
        "--accuracy",
        type=non_negative_int,
        default=0,
        help="episodes of the accuracy check (0: off)",
    )
    ap.add_argument("--json", action="store_true", help="one-line JSON")
    args = ap.parse_args()
    out = {
        s: bench_vision(
            args.runs, args.steps, args.seed, surface=s, accuracy_episodes=args.accuracy
        )
        for s in args.surface
    }
    print(json.dumps(json_safe(out), indent=None if args.json else 2, allow_nan=False))
