"""Saved agents on the command line: ``--policy NAME|PATH`` checks and the ``models`` table."""

from __future__ import annotations

from pathlib import Path
from typing import Any

PROG = "octscan"
BUILTIN_POLICIES = ("qp", "random", "qp-inverse-backlash")


def agent_path(policy: str) -> Path:
    """``--policy`` NAME or PATH -> the agent file (``octscan: error:`` exit when unknown)."""
    from agents.registry import UnknownModelError, resolve_model

    try:
        return resolve_model(policy)
    except FileNotFoundError as exc:
        raise SystemExit(f"{PROG}: error: policy file {policy} does not exist ({exc})") from exc
    except UnknownModelError as exc:
        raise SystemExit(
            f"{PROG}: error: --policy must be {', '.join(BUILTIN_POLICIES)}, a shipped model "
            f"name (octscan models) or a saved agent file; {exc}"
        ) from exc


def check_agent(policy: str, env_id: str, trust_pickle: bool, force: bool) -> None:
    """Refuse untrusted pickled zips, and agents run on another env id than their own."""
    from agents.agent_file import AgentError, is_agent_file, read_metadata
    from agents.sb3_zip import refusal, sb3_metadata

    path = agent_path(policy)
    try:
        if is_agent_file(path):
            own = read_metadata(path)["env_id"]
        elif not trust_pickle:
            raise SystemExit(f"{PROG}: error: {refusal(path)}")
        else:
            own = (sb3_metadata(path) or {}).get("env_id")
    except AgentError as exc:
        raise SystemExit(f"{PROG}: error: {exc}") from exc
    if own is None:
        print(f"{PROG}: warning: {path} records no env id; cannot check it against {env_id}")
    elif own != env_id and not force:
        raise SystemExit(
            f"{PROG}: error: {path.name} was trained on {own}, not {env_id}; "
            "pass --force to evaluate it there anyway"
        )


def models_table(models: list[dict[str, Any]]) -> str:
    """Plain-text table of :func:`agents.registry.list_models` rows."""
    head = f"{'name':24s} {'aliases':14s} {'algo':5s} {'kind':9s} {'env id':20s} {'wall [s]':>9s}"
    lines = [head + "  held-out image error [px] (mean +- 95% CI)"]
    for m in models:
        held = (m.get("held_out") or {}).get("metrics", {}).get("image_px_mean", {})
        score = "-"
        if held.get("mean") is not None:
            score = f"{held['mean']:.2f} +- {held['ci95']:.2f} (n={held['n']})"
        kind = "BC" if m["algo"] == "bc" else ("residual" if m["residual"] else "pure RL")
        wall = "-" if m["wall_time_s"] is None else f"{m['wall_time_s']:.0f}"
        lines.append(
            f"{m['name']:24s} {','.join(m['aliases']):14s} {m['algo']:5s} {kind:9s} "
            f"{m['env_id']:20s} {wall:>9s}  {score}"
        )
    return "\n".join(lines)
