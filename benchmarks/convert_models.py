"""Convert trusted pickled SB3 zips (+ their sidecar JSON) into pickle-free ``.agent.zip`` files.

Loads each source with pickle ONCE (only run this on files you trust, e.g. our own), writes
``<out>/<stem>.agent.zip`` with the sidecar metadata and, when ``--results`` has a row for the
model, its held-out score; then reloads the archive without pickle and checks that it gives
bit-identical actions to the SB3 model on sampled observations. The shipped agents were made with

    git show e0761c3:agents/models/residual_sac_backlash.zip > /tmp/m/residual_sac_backlash.zip
    (same for the .json and the other three models)
    python benchmarks/convert_models.py /tmp/m/*.zip --out agents/models \\
        --results agents/models/backlash_results.json
"""

from __future__ import annotations

import argparse
import json
import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from agents.agent_file import AGENT_SUFFIX, load_agent, save_agent
from agents.results import DEFAULT_MODELS
from agents.sb3_zip import load_sb3_zip

HELD_OUT_KEYS = ("image_px_mean", "image_px_max", "depth_mm_mean", "coverage", "finished")


def held_out_score(stem: str, results_path: Path | None) -> dict[str, Any] | None:
    """The model's row (and the QP row) of an ``octscan results --json`` file, when present."""
    if results_path is None or not results_path.exists():
        return None
    res = json.loads(results_path.read_text())
    labels = [k for k, f in DEFAULT_MODELS.items() if f.removesuffix(AGENT_SUFFIX) == stem]
    if not labels or labels[0] not in res.get("rows", {}):
        return None
    label = labels[0]

    def pick(row: str) -> dict[str, Any]:
        stats = res["rows"][row]["stats"]
        fin = lambda v: v if math.isfinite(v) else None  # noqa: E731  NaN: never tracked
        return {
            k: {"mean": fin(stats[k]["mean"]), "ci95": fin(stats[k]["ci95"]), "n": stats[k]["n"]}
            for k in HELD_OUT_KEYS
        }

    return {
        "source": f"{results_path.name} (octscan results)",
        "row": label,
        "env_id": res["env_id"],
        "episodes": res["episodes"],
        "seeds": res["seeds"],
        "statistics": res.get("statistics"),
        "metrics": pick(label),
        "qp_metrics": pick("QP") if "QP" in res["rows"] else None,
    }


def max_action_difference(model: Any, policy: Any, n: int = 256, seed: int = 0) -> float:
    """Max |a_sb3 - a_archive| over ``n`` observations sampled from the observation space."""
    space = model.observation_space
    space.seed(seed)
    worst = 0.0
    for _ in range(n):
        obs = space.sample()
        a, _ = model.predict(obs, deterministic=True)
        b, _ = policy.predict(obs, deterministic=True)
        worst = max(worst, float(np.max(np.abs(np.asarray(a) - np.asarray(b)))))
    return worst


def convert(src: Path, out_dir: Path, results: Path | None) -> tuple[Path, float]:
    """One SB3 zip -> ``<out_dir>/<stem>.agent.zip``; returns the path and the action check."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # trusted on purpose: our own files
        model, meta = load_sb3_zip(src, trust_pickle=True)
    meta = dict(meta)
    meta["converted_from"] = src.name
    held = held_out_score(src.stem, results)
    if held is not None:
        meta["held_out"] = held
    path = save_agent(model, out_dir / f"{src.stem}{AGENT_SUFFIX}", meta)
    policy, _ = load_agent(path)
    return path, max_action_difference(model, policy)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("sources", nargs="+", type=Path, help="SB3 model zips (trusted)")
    p.add_argument("--out", type=Path, default=Path("agents/models"))
    p.add_argument("--results", type=Path, help="octscan results JSON with held-out scores")
    args = p.parse_args(argv)
    worst = 0.0
    for src in args.sources:
        path, diff = convert(src, args.out, args.results)
        worst = max(worst, diff)
        print(f"{src} -> {path} ({path.stat().st_size / 2**20:.2f} MB), max action diff {diff:g}")
    if worst != 0.0:
        print(f"FAILED: the archives' actions differ from the SB3 models' by up to {worst:g}")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
