"""Backlash results: QP, QP + inverse backlash, residual and pure RL on HELD-OUT seeds.

Training uses env seeds < 10000 (``agents.train``); this table uses seeds ``>= 10000`` (default
10000 ... 10000 + episodes - 1), i.e. backlash widths and model errors never seen in training.
Statistics: per-episode values (tracking phase), their mean over episodes and the half-width of
the 95 % t-interval (:func:`baselines.metrics.ci95`, scipy.stats).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym

from baselines.metrics import aggregate, episode_row
from baselines.rollout import Policy, evaluate

MODELS_DIR = Path(__file__).resolve().parent / "models"
DEFAULT_MODELS: dict[str, str] = {
    "QP + play-aware estimate + fused image + inverse + residual SAC (`residual_sac`)": (
        "residual_sac_backlash.agent.zip"
    ),
    "the same, twice the SAC updates (`residual_sac_backlash_full`)": (
        "residual_sac_backlash_full.agent.zip"
    ),
    "QP + play-aware estimate + inverse + residual SAC (`residual_sac_backlash_play`)": (
        "residual_sac_backlash_play.agent.zip"
    ),
    "QP + adaptive inverse + image filter + residual SAC (`residual_sac_backlash_filter`)": (
        "residual_sac_backlash_filter.agent.zip"
    ),
    "DAgger (BC of the QP servo; trained on the encoder-camera env)": "dagger_backlash.agent.zip",
}

QP_PAPER = "QP (paper servo, safety=False)"  # the reference of image_error_reduction_vs_qp
QP_DEFAULT = "QP (default ServoConfig, safety layer)"
FILTERED = "QP + adaptive inverse + image filter (classical, no privileged info)"
PLAY = "QP + play-aware estimate + inverse (classical, no privileged info)"
PLAY_FUSED = "QP + play-aware estimate + fused image measurement + inverse (classical)"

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


def evaluate_policy_rows(
    env_id: str,
    make_policy: Callable[[gym.Env], Policy],
    episodes: int,
    seed: int,
    env_kwargs: dict[str, Any] | None = None,
) -> list[dict[str, float]]:
    """Per-episode rows (:func:`~baselines.metrics.episode_row`) on seeds ``seed, seed + 1...``."""
    _, records = evaluate(
        lambda: gym.make(env_id, **(env_kwargs or {})), make_policy, episodes, seed, progress=False
    )
    return [episode_row(r) for r in records]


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
    """Table of the QP servo (paper's and default), QP + inverse backlash (true widths, adaptive,
    adaptive + image filter, play-aware estimate alone and with the fused image measurement; all
    on the paper's servo) and the trained agents found.

    ``models`` maps a row name to a model zip (default: the files of :data:`DEFAULT_MODELS` that
    exist in ``agents/models``). Seeds must be held out (``>= 10000``).
    """
    from agents.train import HELD_OUT_SEED

    if seed < HELD_OUT_SEED:
        raise ValueError(f"evaluation seeds must be held out (>= {HELD_OUT_SEED}), got seed={seed}")
    if episodes < 2:
        raise ValueError(f"episodes must be >= 2 for a confidence interval, got {episodes}")
    from agents.benchmark import PLAY_ESTIMATOR_FUSED
    from agents.residual import make_base_policy
    from baselines.inverse_backlash import AdaptiveInverseBacklashServo, InverseBacklashServo
    from baselines.servo import QPVisualServo

    paper = {"safety": False}  # the paper's servo (Algorithm 1) exactly
    policies: dict[str, Callable[[gym.Env], Any]] = {
        QP_PAPER: lambda env: QPVisualServo.from_env(env, **paper),
        QP_DEFAULT: lambda env: QPVisualServo.from_env(env),
        "QP + inverse backlash (true widths)": lambda env: InverseBacklashServo.from_env(
            env, **paper
        ),
        "QP + adaptive inverse backlash (estimated widths)": lambda env: (
            AdaptiveInverseBacklashServo.from_env(env, **paper)
        ),
        FILTERED: lambda env: make_base_policy(env, "adaptive_inverse_filtered", paper),
        PLAY: lambda env: make_base_policy(env, "play_estimator", paper),
        PLAY_FUSED: lambda env: make_base_policy(env, *PLAY_ESTIMATOR_FUSED),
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
    qp = rows[QP_PAPER]["stats"]["image_px_mean"]["mean"]
    out["image_error_reduction_vs_qp"] = {  # relative to the paper's QP servo
        name: 1.0 - r["stats"]["image_px_mean"]["mean"] / qp
        for name, r in rows.items()
        if name != QP_PAPER
    }
    out["markdown"] = markdown_table(out)
    return out


__all__ = ["backlash_results", "evaluate_policy_rows", "markdown_table"]
