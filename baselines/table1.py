"""Table I of the paper (§V scenario, four cone disturbances psi) with the QP servo."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym

from baselines.rollout import METRICS, evaluate
from octscan_env.errors import ConfigError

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


# over 60 lines: the four rows and the result's documentation in one place
def table1(
    episodes: int = 10,
    convention: str = "full",
    seed: int = 0,
    solver: str = "proxqp",
    sampling: str = "cap",
    psis: Sequence[int] = (0, 33, 62, 84),
    progress: bool = True,
    env_id: str = "OCTScan-v0",
    servo: str = "paper",
    whole_probe: bool = False,
) -> dict[str, Any]:
    """The paper's §V scenario (timed schedule, circle) for each psi row of Table I.

    ``servo``: ``"paper"`` (Algorithm 1 exactly) or ``"safe"`` (with our safety layer).
    ``whole_probe``: False (default) is the paper's contact model, the tip only; True our whole-
    instrument contact (``ContactConfig.whole_probe``).
    """
    from baselines.servo import QPVisualServo

    if servo not in ("paper", "safe"):
        raise ConfigError(f"servo must be 'paper' or 'safe', got {servo!r}")
    if isinstance(psis, str | bytes) or not isinstance(psis, Sequence) or not psis:
        raise ConfigError(f"psis must be a non-empty sequence of angles [deg], got {psis!r}")
    if not all(isinstance(p, int | float) and not isinstance(p, bool) for p in psis):
        raise ConfigError(f"psis must hold numbers (angles in degrees), got {list(psis)!r}")
    rows = []
    for psi in psis:
        metrics, records = evaluate(
            lambda psi=psi: gym.make(
                env_id,
                config={"contact": {"whole_probe": whole_probe}},
                schedule="timed",
                psi_deg=float(psi),
                psi_convention=convention,
                psi_sampling=sampling,
            ),
            lambda env: QPVisualServo.from_env(env, solver=solver, safety=servo == "safe"),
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
        bad = [r.seed for r in records if r.safety_violations]
        row["safety_violations"] = len(bad)  # episodes with any violation
        row["safety_violation_seeds"] = bad
        rows.append(row)
    return {
        "convention": convention,
        "sampling": sampling,
        "episodes": episodes,
        "seed": seed,
        "solver": solver,
        "servo": servo,
        "whole_probe": whole_probe,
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
        f"Table I - QP visual servo ({result.get('servo', 'paper')}), OCTScan-v0, timed schedule, circle; "
        f"{result['episodes']} episodes per row",
        f"cone convention: psi = {'full aperture (half-angle psi/2)' if conv == 'full' else 'half-angle'}; "
        f"{'uniform over the cone solid angle' if result.get('sampling', 'cap') == 'cap' else 'tilt angle uniform'}; "
        "tracking phase only (after the 30 positioning steps)",
        "avg pooled over episodes; (max) = median of the episode maxima, [worst] over all episodes; "
        "violations = episodes with a safety violation [their seeds]",
        f"{'psi':>4} | {'orientation':>30} | {'image (px)':>23} | {'depth (mm)':>23} | {'3D (mm)':>23} | "
        "coverage | violations",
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
        viol = f"{row.get('safety_violations', 0)}"
        if row.get("safety_violation_seeds"):
            viol += f" {row['safety_violation_seeds']}"
        lines.append(
            f"{psi:>4} | " + " | ".join(cells) + f" | {100 * row['coverage']:7.1f}% | {viol}"
        )
    return "\n".join(lines)
