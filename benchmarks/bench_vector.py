"""Script: throughput of the batched env and the batched QP servo against N, beside Pendulum-v1.

Run: ``python benchmarks/bench_vector.py --json out.json --plot out.png`` (library:
``baselines.bench_vector``; also ``octscan bench --vector``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from agents.cli.common import (
    FIGURE_SUFFIXES,
    CLIError,
    atomic_output,
    check_output,
    positive_int,
    seed_int,
    write_json,
)
from baselines.bench_vector import RANDOM_NS, SERVO_NS, bench_vector, format_table, plot


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=positive_int, default=3)
    ap.add_argument("--seed", type=seed_int, default=0)
    ap.add_argument("--json", default=None, help="write the results here")
    ap.add_argument("--plot", default=None, help="write the log-log plot here")
    ap.add_argument("--random-ns", type=positive_int, nargs="+", default=list(RANDOM_NS))
    ap.add_argument("--servo-ns", type=positive_int, nargs="+", default=list(SERVO_NS))
    args = ap.parse_args(argv)
    try:  # before the measurements, which take minutes
        check_output(args.json, "--json")
        check_output(args.plot, "--plot", FIGURE_SUFFIXES)
    except CLIError as e:
        ap.error(str(e))
    res = bench_vector(args.runs, args.seed, tuple(args.random_ns), tuple(args.servo_ns))
    print(format_table(res))
    write_json(res, args.json)
    if args.plot is not None:
        with atomic_output(args.plot) as tmp:
            plot(res, Path(tmp))


if __name__ == "__main__":
    main()
