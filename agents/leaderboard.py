"""The leaderboard: every baseline and shipped agent through the benchmark suite, as markdown.

Rows: the QP servo, QP + inverse backlash (true widths), then every shipped agent
(:func:`agents.registry.list_models`: residual RL, pure RL, behaviour cloning). Columns: the
tasks of :data:`agents.benchmark.TASKS`. Cells: mean image error [px] over episodes ± the
half-width of its 95 % t-interval, and the mean coverage; "n/a" where the policy does not apply
(an agent on another env than its own), "not available" where the task's env cannot be made.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from agents.benchmark import get_tasks, run_benchmark

HEADER = (
    "`octscan benchmark --leaderboard PATH.md`: every baseline and shipped agent on the benchmark "
    "suite (`agents/benchmark.py`), held-out seeds 20000-24999."
)


def leaderboard_rows() -> list[tuple[str, str]]:
    """``(label, policy)`` of every leaderboard row."""
    from agents.agent_file import read_metadata
    from agents.registry import list_models

    rows = [
        ("QP", "qp"),
        ("QP + inverse backlash (true widths)", "inverse_backlash"),
        ("QP + adaptive inverse + image filter (no privileged info)", "qp-adaptive-inverse"),
        ("QP + play-aware estimate + inverse (no privileged info)", "qp-play-estimator"),
        ("QP + play-aware estimate + fused image + inverse", "qp-play-estimator-fused"),
        ("safe QP + play-aware estimate + inverse (no privileged info)", "qp-play-estimator-safe"),
    ]
    for m in list_models():
        kind = ("residual " if m["residual"] else "pure ") + m["algo"]
        if m["algo"] == "bc":
            dagger = read_metadata(m["path"]).get("imitation") == "dagger"
            kind = "BC of QP + DAgger" if dagger else "BC of QP"
        rows.append((f"{m['name']} ({kind})", m["name"]))
    return rows


def cell(task: dict[str, Any]) -> str:
    if task["status"] != "ok":
        return task["status"]
    m = task["metrics"]
    px, cov = m["image_px_mean"], m["coverage"]
    if not math.isfinite(px["mean"]):
        return f"no tracking, cov {cov['mean']:.3f}"
    return f"{px['mean']:.2f} ± {px['ci95']:.2f} px, cov {cov['mean']:.3f}"


def markdown(board: dict[str, Any]) -> str:
    """Rows = policies, columns = tasks (with their env id, seeds and episodes)."""
    tasks = board["rows"][0]["result"]["tasks"] if board["rows"] else []
    head = "| policy | " + " | ".join(t["task"] for t in tasks) + " |"
    sub = "| | " + " | ".join(
        f"{t['env_id']}, seeds {t['seeds'][0]}-{t['seeds'][1]}" for t in tasks
    )
    lines = [head, "|---" * (len(tasks) + 1) + "|", sub + " |"]
    for row in board["rows"]:
        cells = " | ".join(cell(t) for t in row["result"]["tasks"])
        lines.append(f"| {row['label']} | {cells} |")
    lines.append("")
    lines.append(
        "Cells: mean over episodes of the per-episode mean image error (tracking phase) ± "
        "half-width of the 95 % t-interval, and mean coverage. n/a: agent trained on another env."
    )
    return "\n".join(lines)


def leaderboard(
    path: str | Path,
    tasks: list[str] | None = None,
    episodes: int | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Run every row, write ``path`` (markdown) and ``path`` with ``.json``; returns the board."""
    rows = []
    for label, policy in leaderboard_rows():
        rows.append(
            {
                "label": label,
                "policy": policy,
                "result": run_benchmark(policy, tasks, episodes, progress=progress),
            }
        )
    board = {
        "tasks": [t.name for t in get_tasks(tasks)],
        "episodes_override": episodes,
        "rows": rows,
    }
    board["markdown"] = markdown(board)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(f"# Leaderboard\n\n{HEADER}\n\n{board['markdown']}\n")
    p.with_suffix(".json").write_text(json.dumps(board, indent=2, default=float))
    return board


__all__ = ["cell", "leaderboard", "leaderboard_rows", "markdown"]
