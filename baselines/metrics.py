"""Metrics over episodes: pooled and per-episode statistics with 95 % t-intervals (scipy.stats)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from scipy import stats

from baselines.rollout import METRICS, EpisodeRecord


def ci95(values: Sequence[float]) -> float:
    """Half-width of the 95 % t-interval of the mean (0 for fewer than 2 values)."""
    v = np.asarray(values, dtype=float)
    n = len(v)
    if n < 2:
        return 0.0
    return float(stats.t.ppf(0.975, n - 1) * v.std(ddof=1) / math.sqrt(n))


def summarize(records: Sequence[EpisodeRecord]) -> dict[str, Any]:
    """Pooled average and max over the tracking steps of all episodes, with per-episode spread."""
    metrics: dict[str, Any] = {}
    for k in METRICS:
        pooled = np.concatenate([r.tracking_errors(k) for r in records]) if records else np.empty(0)
        per_ep = [float(r.tracking_errors(k).mean()) for r in records if len(r.tracking_errors(k))]
        per_ep_max = [
            float(r.tracking_errors(k).max()) for r in records if len(r.tracking_errors(k))
        ]
        metrics[k] = {
            "avg": float(pooled.mean()) if len(pooled) else math.nan,
            "max": float(pooled.max()) if len(pooled) else math.nan,
            "episode_max_median": float(np.median(per_ep_max)) if per_ep_max else math.nan,
            "episode_mean_std": float(np.std(per_ep, ddof=1)) if len(per_ep) > 1 else 0.0,
            "ci95": ci95(per_ep),
        }
    cov = [r.coverage for r in records]
    metrics["coverage"] = {
        "avg": float(np.mean(cov)),
        "min": float(np.min(cov)),
        "ci95": ci95(cov),
    }
    steps = [r.steps for r in records]
    metrics["steps"] = {"avg": float(np.mean(steps)), "ci95": ci95(steps)}
    metrics["max_indentation_mm"] = {
        "avg": float(np.mean([r.max_indentation for r in records])),
        "max": float(np.max([r.max_indentation for r in records])),
    }
    metrics["safety_violations"] = int(sum(r.safety_violations for r in records))
    metrics["visibility_relaxed_steps"] = int(sum(r.visibility_relaxed for r in records))
    metrics["success_rate"] = float(
        np.mean([r.success and r.safety_violations == 0 for r in records])
    )
    return metrics


def per_episode(records: Sequence[EpisodeRecord]) -> list[dict[str, Any]]:
    out = []
    for r in records:
        row: dict[str, Any] = {
            "seed": r.seed,
            "steps": r.steps,
            "coverage": r.coverage,
            "finished": r.finished,
            "safety_violations": r.safety_violations,
            "reward": r.reward,
        }
        for k in METRICS:
            e = r.tracking_errors(k)
            row[k] = {
                "avg": float(e.mean()) if len(e) else math.nan,
                "max": float(e.max()) if len(e) else math.nan,
            }
        out.append(row)
    return out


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
