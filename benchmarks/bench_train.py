"""Script: the cost of a training command per env step, next to Pendulum-v1 timed in the same run.

Run: ``python benchmarks/bench_train.py [--config A.yaml [B.yaml ...]] [--env OCTScanBacklash-v0]
[--n-envs 4] [--steps 8000] [--runs 3] [--timesteps 250000]``

Builds the run exactly as ``octscan train`` does (:class:`agents.train_run.TrainRun`: the same
envs, model and initialisation, in a temporary folder), lets SB3 collect ``learning_starts``
transitions, then times ``--steps`` env steps of ``model.learn`` (collection + gradient updates;
no evaluation or checkpoint callbacks). Each run times Pendulum-v1 (unwrapped, 20,000 random
steps, as the other benchmarks: :mod:`baselines.bench_vector`) just before, on the same core. Reported: medians over the runs of the seconds per env
step, the projected wall time of ``--timesteps`` steps, and that projection scaled to a machine
running Pendulum-v1 at ``--ref-pendulum`` steps/s (the machine the issues' wall-time budgets were
written on ran it at about 100k). Training mixes Python with torch kernels, so the scaled figure
is an estimate; the measured wall time of the real command stays the figure of record. Several
configs are timed in turn within each run (A, B, A, B, ...) and each gets its cost relative to
the first (``relative_cost``): on a shared machine whose speed drifts by 2x within minutes,
that ratio is the comparison to trust.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import agents
from agents.cli.common import env_id, positive_float, seed_int
from baselines.bench_vector import _pendulum
from octscan_env.errors import OctscanError

# the repository's (or the installed package's) config, whatever the working directory
DEFAULT_CONFIG = Path(agents.__file__).resolve().parent / "configs" / "residual_sac_play.yaml"


def one_run(config: str | None, env_id: str, n_envs: int, steps: int, seed: int) -> float:
    """Seconds per env step of ``model.learn`` after ``learning_starts``."""
    import torch

    from agents.config import validate
    from agents.train import load_config, new_run_paths
    from agents.train_run import TrainRun

    torch.set_num_threads(1)  # octscan train's default
    cfg = load_config(config, "sac")
    validate(cfg, "sac", env_id)
    with tempfile.TemporaryDirectory() as tmp:
        paths = new_run_paths(tmp, "bench")
        run = TrainRun("sac", env_id, cfg, seed, n_envs, paths, False, [], 1)
        try:
            run.build(None, None)
            model = run.model
            warm = int(model.learning_starts) + 4 * n_envs
            model.learn(total_timesteps=warm, progress_bar=False)
            t0 = time.perf_counter()
            model.learn(total_timesteps=steps, reset_num_timesteps=False, progress_bar=False)
            return (time.perf_counter() - t0) / steps
        finally:
            run.close()


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--config",
        nargs="+",
        default=[str(DEFAULT_CONFIG)],
        help="YAMLs (default: the installed agents package's configs/residual_sac_play.yaml)",
    )
    ap.add_argument("--env", type=env_id, default="OCTScanBacklash-v0", help="environment id")
    ap.add_argument("--n-envs", type=int, default=4, help="parallel training envs")
    ap.add_argument("--steps", type=int, default=8000, help="timed env steps per run")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--timesteps", type=int, default=250_000, help="the command's steps")
    ap.add_argument("--ref-pendulum", type=positive_float, default=100_000.0, help="[steps/s]")
    ap.add_argument("--seed", type=seed_int, default=0, help="training seed")
    ap.add_argument("--json", action="store_true", help="one-line JSON")
    return ap


def check_configs(configs: list[str], env: str) -> None:
    """Load and validate every YAML before the runs (a bad one: ConfigError or OSError)."""
    from agents.config import validate
    from agents.train import load_config

    for c in configs:
        validate(load_config(c, "sac"), "sac", env)


def main() -> None:
    ap = build_parser()
    args = ap.parse_args()
    if args.steps < 1 or args.runs < 1 or args.n_envs < 1 or args.timesteps < 1:
        ap.error("--steps, --runs, --n-envs and --timesteps must be >= 1")
    try:
        check_configs(args.config, args.env)
    except (OctscanError, OSError, TypeError, ValueError) as e:
        ap.error(f"--config: {e}")
    if hasattr(os, "sched_setaffinity"):  # one core, as the budgets are stated
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    per_step: dict[str, list[float]] = {c: [] for c in args.config}
    pend: dict[str, list[float]] = {c: [] for c in args.config}
    for _ in range(args.runs):
        for c in args.config:
            pend[c].append(_pendulum(20_000, args.seed, unwrapped=True))
            per_step[c].append(one_run(c, args.env, args.n_envs, args.steps, args.seed))
    first = statistics.median(per_step[args.config[0]])
    rows = []
    for c in args.config:
        s, p = statistics.median(per_step[c]), statistics.median(pend[c])
        wall = s * args.timesteps
        rows.append(
            {
                "config": c,
                "ms_per_env_step": round(1e3 * s, 3),
                "env_steps_per_s": round(1.0 / s, 1),
                "pendulum_steps_per_s": round(p),
                "ratio_to_pendulum": round((1.0 / s) / p, 5),
                "relative_cost": round(s / first, 3),
                "projected_wall_s": round(wall),
                "projected_wall_s_at_ref_pendulum": round(wall * p / args.ref_pendulum),
            }
        )
    out = {
        "env_id": args.env,
        "n_envs": args.n_envs,
        "runs": args.runs,
        "timed_steps": args.steps,
        "timesteps": args.timesteps,
        "ref_pendulum_steps_per_s": args.ref_pendulum,
        "configs": rows,
    }
    print(json.dumps(out, indent=None if args.json else 2))


if __name__ == "__main__":
    main()
