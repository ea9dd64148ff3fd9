"""Script: throughput of the batched env and the batched QP servo against N, beside Pendulum-v1.

Run: ``python benchmarks/bench_vector.py --json out.json --plot out.png`` (library:
``baselines.bench_vector``; also ``octscan bench --vector``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from baselines.bench_vector import RANDOM_NS, SERVO_NS, bench_vector, format_table, plot


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    ap.add_argument("--plot", type=Path, default=None, help="write the log-log plot here")
    ap.add_argument("--random-ns", type=int, nargs="+", default=list(RANDOM_NS))
    ap.add_argument("--servo-ns", type=int, nargs="+", default=list(SERVO_NS))
    args = ap.parse_args(argv)
    res = bench_vector(args.runs, args.seed, tuple(args.random_ns), tuple(args.servo_ns))
    print(format_table(res))
    if args.json is not None:
        args.json.write_text(json.dumps(res, indent=2))
    if args.plot is not None:
        plot(res, args.plot)


if __name__ == "__main__":
    main()
