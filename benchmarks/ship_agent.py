"""Script: evaluate a trained agent on held-out seeds and ship it under agents/models/.

Run: ``python benchmarks/ship_agent.py RUN/NAME.agent.zip --name residual_sac_backlash
[--episodes 20] [--seed 10000]``: the held-out row (mean image error +- 95 % interval, coverage,
safety violations) goes into the archive's metadata (``held_out``), which ``octscan models``
lists.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import octscan_env  # noqa: F401
from agents.agent_copy import copy_with_metadata
from agents.agent_file import read_metadata
from agents.residual import load_policy
from agents.results import evaluate_policy_rows
from agents.seeds import HELD_OUT_SEED
from baselines.metrics import aggregate

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("agent", type=Path, help="the trained .agent.zip")
    ap.add_argument("--name", required=True, help="shipped name (file stem in agents/models)")
    ap.add_argument("--episodes", type=int, default=20, help="held-out episodes")
    ap.add_argument("--seed", type=int, default=HELD_OUT_SEED, help="first held-out seed")
    ap.add_argument("--command", default=None, help="the training command to record")
    args = ap.parse_args()
    if args.seed < HELD_OUT_SEED:
        raise SystemExit(f"seeds must be held out (>= {HELD_OUT_SEED})")
    env_id = read_metadata(args.agent)["env_id"]
    rows = evaluate_policy_rows(
        env_id, lambda e: load_policy(args.agent, e), args.episodes, args.seed
    )
    a = aggregate(rows)
    held = {
        "metric": "image_px_mean",
        "mean": a["image_px_mean"]["mean"],
        "ci95": a["image_px_mean"]["ci95"],
        "n": args.episodes,
        "seeds": [args.seed, args.seed + args.episodes - 1],
        "coverage": a["coverage"]["mean"],
        "safety_violations": a["safety_violations"]["total"],
        "metrics": a,  # every per-episode scalar: mean, ci95, n
    }
    out = Path(__file__).resolve().parents[1] / "agents" / "models" / f"{args.name}.agent.zip"
    meta = read_metadata(args.agent)
    if args.command:
        meta_changes = {"held_out": held, "training_command": args.command, "command": args.command}
    else:
        meta_changes = {"held_out": held}
    copy_with_metadata(args.agent, out, meta_changes)
    print(f"shipped {out}: {held}")
