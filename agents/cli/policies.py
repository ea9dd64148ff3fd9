"""Policies on the command line: ``--policy NAME|PATH`` checks, ``evaluate``, ``models``, ``record``."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import Any

from agents.benchmark import BACKLASH_ONLY, BUILTIN, MODEL_SENSING_ONLY
from agents.benchmark import policy_factory as builtin_factory
from agents.cli.common import (
    SOLVERS,
    CLIError,
    Formatter,
    add_env_kwarg,
    add_json,
    env_id,
    env_kwargs,
    positive_int,
    seed_int,
    warn,
    write_json,
)

# the builtin names users type (the benchmark's list; "inverse_backlash" is its internal spelling
# of qp-inverse-backlash)
BUILTIN_POLICIES = tuple(p for p in BUILTIN if p != "inverse_backlash")
POLICY_HELP = (
    "qp | random | qp-inverse-backlash (true widths) | qp-adaptive-inverse (estimated widths + "
    "image filter) | qp-play-estimator (play-aware joint and image estimate + inverse) | "
    "qp-play-estimator-fused (the same, tip_px fused in and the camera filtered) | "
    "qp-play-estimator-safe (the play-aware estimate under the safe servo) | a shipped model name "
    "(octscan models) | PATH.agent.zip"
)


BACKLASH_ENV = "OCTScanBacklash-v0"  # --env default of the backlash-only builtin policies


def agent_path(policy: str) -> Path:
    """``--policy`` NAME or PATH -> the agent file."""
    from agents.registry import UnknownModelError, resolve_model

    try:
        return resolve_model(policy)
    except (FileNotFoundError, UnknownModelError) as exc:
        if Path(policy).expanduser().is_dir():
            raise CLIError(
                f"--policy {policy} is a directory; give an agent file inside it (PATH.agent.zip)"
            ) from exc
        if isinstance(exc, FileNotFoundError):
            raise CLIError(f"policy file {policy} does not exist ({exc})") from exc
        raise CLIError(
            f"--policy must be {', '.join(BUILTIN_POLICIES)}, a shipped model name (octscan "
            f"models) or a saved agent file; {exc}"
        ) from exc


def check_agent(policy: str, env: str | None, trust_pickle: bool, force: bool) -> str | None:
    """Refuse untrusted pickled zips, and agents run on another env id than their own; returns
    the env id to run (``env``, or the agent's own when ``env`` is None)."""
    from agents.agent_file import is_agent_file, read_metadata
    from agents.sb3_zip import refusal, require_sb3_zip, sb3_metadata
    from octscan_env.envs.registration import ENV_IDS

    path = agent_path(policy)
    if is_agent_file(path):
        own = read_metadata(path)["env_id"]
    else:
        require_sb3_zip(path)
        if not trust_pickle:
            raise CLIError(refusal(path))
        own = (sb3_metadata(path) or {}).get("env_id")
    if env is None:  # no --env: the agent's own env id
        if own is not None and own not in ENV_IDS:  # an SB3 zip's (agent files: read_metadata)
            raise CLIError(
                f"{path} records env id {own!r}, not an octscan id ({', '.join(ENV_IDS)}); "
                "pass --env ID (and --force) to run it on one"
            )
        return own
    if own is None:
        warn(f"{path} records no env id; cannot check it against {env}")
    elif own != env and not force:
        raise CLIError(
            f"{path.name} was trained on {own}, not {env}; pass --force to run it there anyway"
        )
    return env


def policy_factory(args: argparse.Namespace) -> Callable[[Any], Any]:
    """``--policy`` -> a function env -> policy (agents checked first, before any work)."""
    policy = args.policy
    if policy in BUILTIN_POLICIES:
        if args.env is None:  # the backlash compensators run on the backlash robot by default
            args.env = BACKLASH_ENV if policy in BACKLASH_ONLY else args.env_default
        require_fitting_env(policy, args)
        return builtin_factory(policy, seed=args.seed, solver=args.solver)
    from agents.residual import load_policy

    args.env = check_agent(policy, args.env, args.trust_pickle, args.force) or args.env_default
    path = agent_path(policy)
    # check_agent refused another env id unless --force
    return lambda env: load_policy(path, env, trust_pickle=args.trust_pickle, force=True)


def require_fitting_env(policy: str, args: argparse.Namespace) -> None:
    """Refuse a builtin policy on an env it cannot run on (``--env-kwarg`` overrides the preset):
    the inverse-backlash servos need the backlash robot, the fused estimator model sensing."""
    from octscan_env.envs.registration import PRESETS

    needs: dict[str, tuple[str, str]] = {}
    if policy in BACKLASH_ONLY:
        needs["robot"] = ("backlash", "compensates tendon backlash")
    if policy in MODEL_SENSING_ONLY:
        needs["sensing"] = ("model", "fuses model sensing's tip_px and board camera")
    kwargs = env_kwargs(getattr(args, "env_kwarg", None))
    for key, (value, why) in needs.items():
        got = kwargs.get(key, PRESETS.get(args.env, {}).get(key))
        if got != value:
            ids = [k for k, v in PRESETS.items() if all(v[n] == w for n, (w, _) in needs.items())]
            raise CLIError(
                f"--policy {policy} {why}: use it on {' or '.join(ids)}, "
                f"not {args.env} ({key} {got!r})"
            )


def add_policy_options(p: argparse.ArgumentParser, env_default: str) -> None:
    """``--env``, ``--policy``, ``--solver``, ``--trust-pickle``, ``--force``, ``--env-kwarg``."""
    p.add_argument(
        "--env",
        type=env_id,
        default=None,
        help=(
            f"environment id; if not given: an agent's own, {BACKLASH_ENV} for the "
            f"inverse-backlash policies, else {env_default}"
        ),
    )
    p.set_defaults(env_default=env_default)
    p.add_argument("--policy", default="qp", help=POLICY_HELP)
    p.add_argument("--solver", choices=SOLVERS, default="proxqp", help="QP solver of the servo")
    p.add_argument(
        "--trust-pickle",
        action="store_true",
        help="allow a plain (pickled) SB3 zip: loading it can run arbitrary code",
    )
    p.add_argument(
        "--force", action="store_true", help="run an agent on an env id other than its own"
    )
    add_env_kwarg(p)


# ----------------------------------------------------------------------------- evaluate
def add_evaluate(sub: Any) -> None:
    from agents.seeds import HELD_OUT_SEED

    e = sub.add_parser(
        "evaluate",
        help="evaluate a policy over seeded episodes",
        description="evaluate a policy over seeded episodes",
        formatter_class=Formatter,
    )
    add_policy_options(e, "OCTScan-v0")
    e.add_argument("--episodes", type=positive_int, default=10, help="number of episodes")
    e.add_argument(
        "--seed",
        type=seed_int,
        default=HELD_OUT_SEED,
        help=f"first env seed (episodes use seed, seed+1, ...); held-out seeds are >= "
        f"{HELD_OUT_SEED}, training uses [0, {HELD_OUT_SEED})",
    )
    add_json(e, "the metrics and per-episode rows")
    e.set_defaults(func=cmd_evaluate, outputs={"json": ()})


def cmd_evaluate(args: argparse.Namespace) -> int:
    import gymnasium as gym

    from agents.seeds import HELD_OUT_SEED
    from baselines.metrics import per_episode
    from baselines.rollout import evaluate

    kwargs = env_kwargs(args.env_kwarg)
    make_policy = policy_factory(args)
    if args.seed < HELD_OUT_SEED:
        warn(
            f"seeds {args.seed}..{args.seed + args.episodes - 1} overlap the training range "
            f"[0, {HELD_OUT_SEED}); use --seed >= {HELD_OUT_SEED} for held-out numbers"
        )
    gym.make(args.env, **kwargs).close()  # bad keywords fail here, before any episode
    metrics, records = evaluate(
        lambda: gym.make(args.env, **kwargs),
        make_policy,
        args.episodes,
        args.seed,
        desc=f"{args.policy} on {args.env}",
    )
    from baselines.rollout import METRICS

    for k in METRICS:  # episodes ended before the tracking phase have no errors: not averaged
        metrics[k]["n"] = sum(len(r.tracking_errors(k)) > 0 for r in records)
    print(format_metrics(args, metrics))
    out = {
        "env_id": args.env,
        "policy": args.policy,
        "episodes": args.episodes,
        "seed": args.seed,
        "env_kwargs": kwargs,
        "metrics": metrics,
        "success_rate": metrics["success_rate"],
        "per_episode": per_episode(records),
    }
    write_json(out, args.json)
    return 0


def format_metrics(args: argparse.Namespace, metrics: dict[str, Any]) -> str:
    """The evaluate summary printed to the terminal."""
    from baselines.rollout import METRICS

    lines = [
        f"{args.policy} on {args.env}: {args.episodes} episodes from seed {args.seed} "
        "(tracking phase)"
    ]
    for k in METRICS:
        lines.append(f"  {k:12s} {_tracking_stats(metrics[k], args.episodes)}")
    cov = metrics["coverage"]
    lines.append(f"  coverage     {100 * cov['avg']:.1f}% (min {100 * cov['min']:.1f}%)")
    lines.append(
        f"  success rate {100 * metrics['success_rate']:.0f}%   safety violations "
        f"{metrics['safety_violations']}   steps {metrics['steps']['avg']:.0f}"
    )
    return "\n".join(lines)


def _tracking_stats(m: dict[str, Any], episodes: int) -> str:
    """``avg +- CI  max`` of one error, saying over how many episodes (``m["n"]``: the episodes
    that reached the tracking phase; all of them when absent)."""
    n = int(m.get("n", episodes))
    if n == 0:
        return f"no tracking steps in any of the {episodes} episodes"
    scope = f"{n} of {episodes} episodes" if n < episodes else f"{n} episode{'s' * (n > 1)}"
    if n > 1:
        spread = f"+- {m['ci95']:.3f} (95% CI over {scope})"
    else:
        spread = f"(over {scope}: no CI)"
    return f"avg {m['avg']:.3f} {spread}   max {m['max']:.3f}"


# ----------------------------------------------------------------------------- models
def add_models(sub: Any) -> None:
    mo = sub.add_parser(
        "models",
        help="list the shipped agents (name, algo, env, held-out score)",
        description="list the shipped agents (name, algo, env, held-out score)",
        formatter_class=Formatter,
    )
    add_json(mo, "the list")
    mo.set_defaults(func=cmd_models, outputs={"json": ()})


def cmd_models(args: argparse.Namespace) -> int:
    from agents.registry import list_models

    models = list_models()
    print(models_table(models))
    write_json(models, args.json)
    return 0


def models_table(models: list[dict[str, Any]]) -> str:
    """Plain-text table of :func:`agents.registry.list_models` rows (columns sized to fit)."""
    wn = max([24, *(len(m["name"]) for m in models)])
    wa = max([14, *(len(",".join(m["aliases"])) for m in models)])
    we = max([20, *(len(m["env_id"]) for m in models)])
    head = f"{'name':{wn}s} {'aliases':{wa}s} {'algo':5s} {'kind':9s} {'env id':{we}s} {'wall [s]':>9s}"
    lines = [head + "  held-out image error [px] when shipped (mean +- 95% CI)"]
    for m in models:
        held = (m.get("held_out") or {}).get("metrics", {}).get("image_px_mean", {})
        score = "-"
        if held.get("mean") is not None:
            score = f"{held['mean']:.2f} +- {held['ci95']:.2f} (n={held['n']})"
        kind = "residual" if m["residual"] else "pure RL"
        wall = "-" if m["wall_time_s"] is None else f"{m['wall_time_s']:.0f}"
        lines.append(
            f"{m['name']:{wn}s} {','.join(m['aliases']):{wa}s} {m['algo']:5s} {kind:9s} "
            f"{m['env_id']:{we}s} {wall:>9s}  {score}"
        )
    return "\n".join(lines)
