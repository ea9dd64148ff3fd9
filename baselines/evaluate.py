"""Run any ``predict()`` policy on an octscan env and compute the paper's metrics."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

METRICS = ("orientation", "image_px", "depth_mm", "position_mm")

# Table I of the paper: psi -> metric -> (avg, max)
PAPER_TABLE1: dict[int, dict[str, tuple[float, float]]] = {
    0: {
        "orientation": (0.00, 0.01),
        "image_px": (0.70, 2.97),
        "depth_mm": (0.09, 0.24),
        "position_mm": (0.18, 0.47),
    },
    33: {
        "orientation": (0.06, 0.22),
        "image_px": (0.98, 2.82),
        "depth_mm": (0.10, 0.55),
        "position_mm": (0.22, 0.58),
    },
    62: {
        "orientation": (0.08, 0.29),
        "image_px": (1.08, 3.36),
        "depth_mm": (0.18, 1.00),
        "position_mm": (0.30, 1.22),
    },
    84: {
        "orientation": (0.14, 0.47),
        "image_px": (1.26, 4.85),
        "depth_mm": (0.48, 2.62),
        "position_mm": (0.58, 2.66),
    },
}


class RandomPolicy:
    """Uniform random actions from the env's action space, seeded; ``predict()`` protocol."""

    def __init__(self, action_space: gym.spaces.Box, seed: int | None = None) -> None:
        self.action_space = action_space
        self.rng = np.random.default_rng(seed)

    def reset(self) -> None:
        pass

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        lo, hi = self.action_space.low, self.action_space.high
        return self.rng.uniform(lo, hi).astype(np.float32), state


@dataclass
class EpisodeRecord:
    """One episode: per-step errors (tracking phase flagged) and, optionally, trajectories for figures."""

    seed: int
    steps: int = 0
    errors: dict[str, list[float]] = field(
        default_factory=lambda: {k: [] for k in (*METRICS, "depth_signed_mm")}
    )
    tracking: list[bool] = field(default_factory=list)
    coverage: float = 0.0
    finished: bool = False
    safety_violations: int = 0
    max_indentation: float = 0.0
    visibility_relaxed: int = 0
    reward: float = 0.0
    trace: dict[str, list[Any]] = field(default_factory=dict)

    def tracking_errors(self, key: str) -> np.ndarray:
        e = np.asarray(self.errors[key])
        return e[np.asarray(self.tracking, dtype=bool)] if len(e) else e


def run_episode(
    env: gym.Env, policy: Any, seed: int, record: bool = False, max_steps: int | None = None
) -> EpisodeRecord:
    """Roll one episode out; ``record`` keeps the trajectories needed by the figures."""
    obs, _ = env.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset()
    base = env.unwrapped
    rec = EpisodeRecord(seed=seed)
    if record:
        rec.trace = {
            k: [] for k in ("tip", "target", "tip_px", "target_px_ck", "camera", "axis", "q")
        }
    start = True
    while True:
        action, _ = policy.predict(obs, episode_start=np.array([start]), deterministic=True)
        start = False
        obs, reward, terminated, truncated, info = env.step(action)
        rec.steps += 1
        rec.reward += float(reward)
        err = info["errors"]
        for k in rec.errors:
            rec.errors[k].append(float(err[k]))
        rec.tracking.append(bool(info["tracking"]))
        rec.safety_violations += int(info["safety_violation"])
        rec.max_indentation = max(rec.max_indentation, float(info["indentation_mm"]))
        rec.visibility_relaxed += int(
            getattr(policy, "last_info", {}).get("visibility_relaxed", False)
        )
        if record:
            s = base.state
            idx = info["target_index"]
            td = base.task.targets[idx]
            rec.trace["tip"].append(s.tip.copy())
            rec.trace["target"].append(td.copy())
            rec.trace["tip_px"].append(np.array(base.kin.project_point(s.tip_ck)))
            rec.trace["target_px_ck"].append(np.array(base.kin.project_point(td - s.camera)))
            rec.trace["camera"].append(s.camera[:2].copy())
            rec.trace["axis"].append(s.tip - 8.0 * s.direction)
            rec.trace["q"].append(s.q_true.copy())
        if terminated or truncated or (max_steps is not None and rec.steps >= max_steps):
            rec.coverage = float(info["coverage"])
            rec.finished = bool(info["path_finished"])
            break
    return rec


def ci95(values: Sequence[float]) -> float:
    """Half-width of the 95 % t-interval of the mean."""
    v = np.asarray(values, dtype=float)
    if len(v) < 2:
        return 0.0
    # two-sided t quantiles for small samples; 1.96 beyond
    t = {
        2: 12.71,
        3: 4.30,
        4: 3.18,
        5: 2.78,
        6: 2.57,
        7: 2.45,
        8: 2.36,
        9: 2.31,
        10: 2.26,
        15: 2.14,
        20: 2.09,
        30: 2.05,
    }
    n = len(v)
    q = t.get(n) or next((t[k] for k in sorted(t) if k >= n), 1.96)
    return float(q * v.std(ddof=1) / math.sqrt(n))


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
        np.mean([r.finished and r.safety_violations == 0 for r in records])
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


def evaluate(
    make_env: Callable[[], gym.Env],
    make_policy: Callable[[gym.Env], Any],
    episodes: int,
    seed: int,
    progress: bool = True,
    desc: str = "episodes",
) -> tuple[dict[str, Any], list[EpisodeRecord]]:
    """Evaluate over ``episodes`` seeded episodes (seeds ``seed, seed + 1, ...``)."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    from tqdm.auto import tqdm

    env = make_env()
    policy = make_policy(env)
    records = [
        run_episode(env, policy, seed + i)
        for i in tqdm(range(episodes), desc=desc, disable=not progress, leave=False)
    ]
    env.close()
    return summarize(records), records


def table1(
    episodes: int = 10,
    convention: str = "full",
    seed: int = 0,
    solver: str = "proxqp",
    sampling: str = "cap",
    psis: Sequence[int] = (0, 33, 62, 84),
    progress: bool = True,
    env_id: str = "OCTScan-v0",
) -> dict[str, Any]:
    """The paper's §V scenario (timed schedule, circle) for each psi row of Table I."""
    from baselines.servo import QPVisualServo

    rows = []
    for psi in psis:
        metrics, _ = evaluate(
            lambda psi=psi: gym.make(
                env_id,
                schedule="timed",
                psi_deg=float(psi),
                psi_convention=convention,
                psi_sampling=sampling,
            ),
            lambda env: QPVisualServo.from_env(env, solver=solver),
            episodes,
            seed,
            progress,
            desc=f"psi={psi}",
        )
        row: dict[str, Any] = {"psi_deg": psi}
        for k in METRICS:
            # the paper reports one run: its max compares with the typical (median) episode max
            row[k] = {
                "avg": metrics[k]["avg"],
                "max": metrics[k]["episode_max_median"],
                "max_all": metrics[k]["max"],
            }
        row["coverage"] = metrics["coverage"]["avg"]
        row["safety_violations"] = metrics["safety_violations"]
        rows.append(row)
    return {
        "convention": convention,
        "sampling": sampling,
        "episodes": episodes,
        "seed": seed,
        "solver": solver,
        "statistics": (
            "tracking phase only (after the 30 positioning steps); avg pooled over all episodes; max = median over "
            "episodes of each episode's max (the paper reports one run); max_all = worst over all episodes"
        ),
        "rows": rows,
        "paper": {str(k): v for k, v in PAPER_TABLE1.items()},
    }


def format_table1(result: dict[str, Any]) -> str:
    """Paper-style text table, ours next to the paper's, average (max)."""
    conv = result["convention"]
    lines = [
        f"Table I - QP visual servo, OCTScan-v0, timed schedule, circle; {result['episodes']} episodes per row",
        f"cone convention: psi = {'full aperture (half-angle psi/2)' if conv == 'full' else 'half-angle'}; "
        f"{'uniform over the cone solid angle' if result.get('sampling', 'cap') == 'cap' else 'tilt angle uniform'}; "
        "tracking phase only (after the 30 positioning steps)",
        "avg pooled over episodes; (max) = median of the episode maxima, [worst] over all episodes",
        f"{'psi':>4} | {'orientation':>30} | {'image (px)':>23} | {'depth (mm)':>23} | {'3D (mm)':>23} | coverage",
        f"{'':>4} | {'ours':>18} {'paper':>11} | {'ours':>18} {'paper':>11} | {'ours':>18} {'paper':>11} | {'ours':>18} {'paper':>11} |",
    ]
    for row in result["rows"]:
        psi = row["psi_deg"]
        paper = PAPER_TABLE1.get(int(psi))
        cells = []
        for k in METRICS:
            ours = f"{row[k]['avg']:.2f} ({row[k]['max']:.2f}) [{row[k]['max_all']:.2f}]"
            ref = f"{paper[k][0]:.2f} ({paper[k][1]:.2f})" if paper else "-"
            cells.append(f"{ours:>18} {ref:>11}")
        lines.append(f"{psi:>4} | " + " | ".join(cells) + f" | {100 * row['coverage']:.1f}%")
    return "\n".join(lines)
