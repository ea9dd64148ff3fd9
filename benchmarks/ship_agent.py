"""Script: evaluate a trained agent on held-out seeds and ship it under agents/models/.

Run: ``python benchmarks/ship_agent.py RUN/NAME.agent.zip --name residual_sac_backlash
[--episodes 20] [--seed 10000]``: the held-out row (mean image error +- 95 % interval, coverage,
safety violations) goes into the archive's metadata (``held_out``), which ``octscan models``
lists.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import octscan_env  # noqa: F401
from agents.agent_copy import copy_with_metadata
from agents.agent_file import AGENT_SUFFIX, read_metadata
from agents.cli.common import check_run, json_safe, positive_int, seed_int
from agents.registry import ALIASES
from agents.seeds import HELD_OUT_SEED
from octscan_env.errors import OctscanError

NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]*")  # a file stem: no path, no dots
MODELS = Path(__file__).resolve().parents[1] / "agents" / "models"


def check_name(name: str) -> None:
    """Raise ``ValueError`` unless ``name`` is a shipped-agent name of its own."""
    if not NAME.fullmatch(name):
        raise ValueError(
            f"--name {name!r}: a shipped name is letters, digits, '_' and '-' (the file stem "
            f"in agents/models, e.g. residual_sac_backlash)"
        )
    if name in ALIASES:
        raise ValueError(f"--name {name!r} is an alias of {ALIASES[name]!r}; pick another name")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("agent", type=Path, help="the trained .agent.zip")
    ap.add_argument("--name", required=True, help="shipped name (file stem in agents/models)")
    ap.add_argument("--episodes", type=positive_int, default=20, help="held-out episodes")
    ap.add_argument("--seed", type=seed_int, default=HELD_OUT_SEED, help="first held-out seed")
    ap.add_argument("--command", default=None, help="the training command to record")
    args = ap.parse_args()
    if args.seed < HELD_OUT_SEED:
        ap.error(f"--seed {args.seed}: seeds must be held out (>= {HELD_OUT_SEED})")
    check_run(ap, args.seed, args.episodes)
    try:  # before the evaluation
        check_name(args.name)
        meta = read_metadata(args.agent)
    except (OctscanError, OSError, ValueError) as e:
        ap.error(str(e))
    from agents.residual import load_policy  # torch: after the checks
    from agents.results import evaluate_policy_rows
    from baselines.metrics import aggregate

    out = MODELS / f"{args.name}{AGENT_SUFFIX}"
    env_id = meta["env_id"]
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
    held = json_safe(held)  # NaN (e.g. the ci95 of one episode) -> null: the metadata is JSON
    if args.command:
        meta_changes = {"held_out": held, "training_command": args.command, "command": args.command}
    else:
        meta_changes = {"held_out": held}
    copy_with_metadata(args.agent, out, meta_changes)
    print(f"shipped {out}: {held}")


if __name__ == "__main__":
    main()
