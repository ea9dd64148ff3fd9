"""Script: throughput and latency of OCTScan-v0 and the QP servo (``baselines.bench``).

Run: ``python benchmarks/bench_core.py [--runs 5] [--steps 2000]`` (same as ``octscan bench``).
"""

from __future__ import annotations

import argparse
import json

from agents.cli.common import json_safe, positive_int
from baselines.bench import bench_core, format_bench

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=positive_int, default=5, help="runs (medians are reported)")
    ap.add_argument("--steps", type=positive_int, default=2000, help="env steps per run")
    args = ap.parse_args()
    res = bench_core(runs=args.runs, steps=args.steps)
    print(format_bench(res))
    print(json.dumps(json_safe(res), indent=2, allow_nan=False))
