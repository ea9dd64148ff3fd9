"""Closed-loop accuracy of the QP servo on OCTScanBacklashVision-v0 (paper §VI-D, fig 6).

Run: ``python -m baselines.experiment --episodes 20 --seed 10000 --schedule gated
[--estimator ekf] [--e-i 10]``. Prints the pooled/episode metrics as JSON.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import gymnasium as gym

import octscan_env  # noqa: F401
from baselines.figures import figure6
from baselines.metrics import summarize
from baselines.rollout import run_episode
from baselines.servo import QPVisualServo

ENV_ID = "OCTScanBacklashVision-v0"


def evaluate_backlash_vision(
    episodes: int,
    seed: int,
    schedule: str,
    config: dict[str, Any] | None = None,
    safety: bool = False,
) -> dict[str, Any]:
    """Summary of ``episodes`` QP-servo episodes (seeds ``seed, seed + 1, ...``): the paper's
    servo by default (the experiment of §VI-D), ours with ``safety=True``."""
    env = gym.make(ENV_ID, config=config, schedule=schedule)
    policy = QPVisualServo.from_env(env, safety=safety)
    recs = [run_episode(env, policy, seed + i) for i in range(episodes)]
    env.close()
    s = summarize(recs)
    return {
        "schedule": schedule,
        "episodes": episodes,
        "seed": seed,
        "image_px": s["image_px"],
        "orientation": s["orientation"],
        "coverage": s["coverage"],
        "safety_violations": s["safety_violations"],
        "steps": s["steps"],
        "per_episode": [
            {
                "seed": r.seed,
                "img_mean": float(r.tracking_errors("image_px").mean()),
                "img_max": float(r.tracking_errors("image_px").max()),
                "coverage": r.coverage,
            }
            for r in recs
        ],
    }


def fig6_experiment(
    path: str | Path,
    env_id: str = ENV_ID,
    seed: int = 10000,
    psi: float = 0.0,
    solver: str = "proxqp",
    env_kwargs: dict[str, Any] | None = None,
) -> Path:
    """Paper fig 6: one seed without (timed) and with (gated) the error threshold."""
    recs = {}
    for sched in ("timed", "gated"):
        env = gym.make(env_id, schedule=sched, psi_deg=psi, **(env_kwargs or {}))
        pol = QPVisualServo.from_env(env, solver=solver, safety=False)
        recs[sched] = run_episode(env, pol, seed=seed, record=True)
    title = f"{env_id}, QP servo, psi={psi:g} deg, seed {seed}"
    return figure6(env, recs, path, title=title)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=10000)
    ap.add_argument("--schedule", default="gated", choices=("gated", "timed"))
    ap.add_argument("--estimator", default=None)
    ap.add_argument("--e-i", type=float, default=None, help="image gate threshold e_i,t [px]")
    ap.add_argument("--vision", type=str, default=None, help="JSON dict of VisionConfig fields")
    args = ap.parse_args(argv)
    vision: dict[str, Any] = json.loads(args.vision) if args.vision else {}
    if args.estimator:
        vision["estimator"] = args.estimator
    config: dict[str, Any] = {"vision": vision} if vision else {}
    if args.e_i is not None:
        config["task"] = {"e_i_threshold": args.e_i}
    print(
        json.dumps(
            evaluate_backlash_vision(args.episodes, args.seed, args.schedule, config or None)
        )
    )


if __name__ == "__main__":
    main()
