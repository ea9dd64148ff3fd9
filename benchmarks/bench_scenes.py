"""Script: the cost of a random-scene reset per id (``baselines.bench.bench_scenes``).

Run: ``python benchmarks/bench_scenes.py [--runs 3] [--resets 20] [--ids OCTScan-v0 ...]``
(also ``octscan bench --scenes``).
"""

from __future__ import annotations

import argparse
import json

from agents.cli.common import check_run, env_id, json_safe, positive_int, seed_int
from baselines.bench import bench_scenes, format_scenes

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=positive_int, default=3, help="runs (medians are reported)")
    ap.add_argument("--resets", type=positive_int, default=20, help="timed resets per run")
    ap.add_argument("--seed", type=seed_int, default=0, help="first seed (the untimed reset)")
    ap.add_argument("--ids", type=env_id, nargs="+", default=["OCTScan-v0", "OCTScanBacklash-v0"])
    ap.add_argument("--json", action="store_true", help="one-line JSON after the table")
    args = ap.parse_args()
    check_run(ap, args.seed, args.runs * args.resets + 1, what="timed resets")
    res = bench_scenes(args.runs, args.resets, tuple(args.ids), args.seed)
    print(format_scenes(res))
    print(json.dumps(json_safe(res), indent=None if args.json else 2, allow_nan=False))
