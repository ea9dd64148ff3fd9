"""Backlash results: QP, QP + inverse backlash, residual and pure RL on HELD-OUT seeds.

Training uses env seeds < 10000 (``agents.train``); this table uses seeds ``>= 10000`` (default
10000 ... 10000 + episodes - 1), i.e. backlash widths and model errors never seen in training.
Statistics: per-episode values (tracking phase), their mean over episodes and the half-width of
the 95 % t-interval (scipy-free: t quantiles from :func:`baselines.evaluate.ci95`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from baselines.evaluate import EpisodeRecord, ci95, run_episode

MODELS_DIR = Path(__file__).resolve().parent / "models"
DEFAULT_MODELS: dict[str, str] = {
    "QP + residual SAC": "residual_sac_backlash.agent.zip",
    "QP + residual PPO": "residual_ppo_backlash.agent.zip",
    "QP + residual TD3": "residual_td3_backlash.agent.zip",
    "pure SAC": "pure_sac_backlash.agent.zip",
}

# (row key, label, unit)
COLUMNS: tuple[tuple[str, str], ...] = (
    ("image_px_mean", "image mean [px]"),
    ("image_px_max", "image max [px]"),
    ("depth_mm_mean", "depth [mm]"),
    ("orientation_mean", "orientation |n.m|"),
    ("coverage", "coverage"),
    ("steps", "steps"),
    ("max_indentation_mm", "max indent. [mm]"),
)


def episode_row(rec: EpisodeRecord) -> dict[str, float]:
    """Per-episode scalars (tracking phase; NaN where the episode never tracked)."""

    def stat(key: str, fn: Callable[[np.ndarray], float]) -> float:
        e = rec.tracking_errors(key)
        return float(fn(e)) if len(e) else math.nan

    return {
        "image_px_mean": stat("image_px", np.mean),
        "image_px_max": stat("image_px", np.max),
        "depth_mm_mean": stat("depth_mm", np.mean),
        "orientation_mean": stat("orientation", np.mean),
        "coverage": rec.coverage,
        "steps": float(rec.steps),
        "finished": float(rec.finished),
        "max_indentation_mm": rec.max_indentation,
        "safety_violations": float(rec.safety_violations),
    }


def aggregate(rows: Sequence[dict[str, float]]) -> dict[str, dict[str, float]]:
    """Mean and 95 % t-interval half-width over episodes of every per-episode scalar."""
    out: dict[str, dict[str, float]] = {}
    for key in rows[0]:
        v = np.asarray([r[key] for r in rows], dtype=float)
        v = v[np.isfinite(v)]
        out[key] = {
            "mean": float(v.mean()) if len(v) else math.nan,
            "ci95": ci95(v.tolist()) if len(v) > 1 else 0.0,
            "n": len(v),
        }
    out["safety_violations"]["total"] = float(sum(r["safety_violations"] for r in rows))
    return out


def evaluate_policy_rows(
    env_id: str,
    make_policy: Callable[[gym.Env], Any],
    episodes: int,
    seed: int,
    env_kwargs: dict[str, Any] | None = None,
) -> list[dict[str, float]]:
    env = gym.make(env_id, **(env_kwargs or {}))
    policy = make_policy(env)
    rows = [episode_row(run_episode(env, policy, seed + i)) for i in range(episodes)]
    env.close()
    return rows


def markdown_table(results: dict[str, Any]) -> str:
    """Markdown table: mean +- 95 % CI half-width per column."""
    head = "| policy | " + " | ".join(lbl for _, lbl in COLUMNS) + " | safety viol. |"
    sep = "|---" * (len(COLUMNS) + 2) + "|"
    lines = [head, sep]
    # n/a: the policy never reached the tracking phase (no gate opened) in any episode
    for name, row in results["rows"].items():
        agg = row["stats"]
        cells = []
        for key, _ in COLUMNS:
            m, c = agg[key]["mean"], agg[key]["ci95"]
            fmt = ".3f" if key in ("orientation_mean", "coverage", "depth_mm_mean") else ".2f"
            if key == "steps":
                fmt = ".0f"
            cells.append("n/a" if not math.isfinite(m) else f"{m:{fmt}} ± {c:{fmt}}")
        cells.append(f"{int(agg['safety_violations']['total'])}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def backlash_results(
    episodes: int = 20,
    seed: int = 10_000,
    env_id: str = "OCTScanBacklash-v0",
    models: dict[str, str | Path] | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Table of QP, QP + inverse backlash (true widths) and the trained agents found.

    ``models`` maps a row name to a model zip (default: the files of :data:`DEFAULT_MODELS` that
    exist in ``agents/models``). Seeds must be held out (``>= 10000``).
    """
    from agents.train import HELD_OUT_SEED

    if seed < HELD_OUT_SEED:
        raise ValueError(f"evaluation seeds must be held out (>= {HELD_OUT_SEED}), got seed={seed}")
    if episodes < 2:
        raise ValueError(f"episodes must be >= 2 for a confidence interval, got {episodes}")
    from baselines.inverse_backlash import InverseBacklashServo
    from baselines.servo import QPVisualServo

    policies: dict[str, Callable[[gym.Env], Any]] = {
        "QP": lambda env: QPVisualServo.from_env(env),
        "QP + inverse backlash (true widths)": lambda env: InverseBacklashServo.from_env(env),
    }
    if models is None:
        models = {k: MODELS_DIR / v for k, v in DEFAULT_MODELS.items() if (MODELS_DIR / v).exists()}
    if models:
        from agents.residual import load_policy

        for name, path in models.items():
            policies[name] = lambda env, p=path: load_policy(p, env)
    rows: dict[str, Any] = {}
    for name, make in policies.items():
        per_ep = evaluate_policy_rows(env_id, make, episodes, seed, env_kwargs)
        rows[name] = {"stats": aggregate(per_ep), "episodes": per_ep}
    out: dict[str, Any] = {
        "env_id": env_id,
        "episodes": episodes,
        "seeds": [seed, seed + episodes - 1],
        "statistics": "per-episode tracking-phase values; mean over episodes ± half-width of the 95 % t-interval",
        "models": {k: str(v) for k, v in models.items()},
        "rows": rows,
    }
    qp = rows["QP"]["stats"]["image_px_mean"]["mean"]
    out["image_error_reduction_vs_qp"] = {
        name: 1.0 - r["stats"]["image_px_mean"]["mean"] / qp
        for name, r in rows.items()
        if name != "QP"
    }
    out["markdown"] = markdown_table(out)
    return out


__all__ = ["aggregate", "backlash_results", "episode_row", "markdown_table"]
