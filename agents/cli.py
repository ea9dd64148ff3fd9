"""The ``octscan`` command line: table1, evaluate, models, figure, bench, perception, train, results."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from agents.cli_agents import BUILTIN_POLICIES

PROG = "octscan"


def _write_json(data: Any, path: str | None) -> None:
    if path:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(data, indent=2, default=float))
        print(f"wrote {p}")


def _positive(value: str) -> int:
    v = int(value)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


def _env_kwargs(pairs: list[str] | None) -> dict[str, Any]:
    """Parse ``--env-kwarg key=value`` (value as JSON when it parses, else string)."""
    out: dict[str, Any] = {}
    for pair in pairs or []:
        if "=" not in pair:
            raise SystemExit(f"{PROG}: --env-kwarg expects key=value, got {pair!r}")
        k, v = pair.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def cmd_table1(args: argparse.Namespace) -> int:
    from baselines.table1 import format_table1, table1

    conventions = ["full", "half"] if args.convention == "both" else [args.convention]
    results = []
    for conv in conventions:
        res = table1(
            episodes=args.episodes,
            convention=conv,
            seed=args.seed,
            solver=args.solver,
            sampling=args.sampling,
        )
        print(format_table1(res))
        print()
        results.append(res)
    _write_json(results[0] if len(results) == 1 else {"tables": results}, args.json)
    if args.figure:
        _figure(
            args.figure,
            psi=0.0,
            seed=args.seed,
            solver=args.solver,
            env_id="OCTScan-v0",
            schedule="timed",
        )
    return 0


def _figure(
    path: str,
    psi: float,
    seed: int,
    solver: str,
    env_id: str,
    schedule: str,
    kind: str = "fig4",
    env_kwargs: dict[str, Any] | None = None,
) -> None:
    import gymnasium as gym

    import octscan_env  # noqa: F401
    from baselines.experiment import fig6_experiment
    from baselines.figures import figure4
    from baselines.rollout import run_episode
    from baselines.servo import QPVisualServo

    if kind == "fig6":  # both schedules on the same seed
        print(f"wrote {fig6_experiment(path, env_id, seed, psi, solver, env_kwargs)}")
        return
    env = gym.make(env_id, schedule=schedule, psi_deg=psi, **(env_kwargs or {}))
    pol = QPVisualServo.from_env(env, solver=solver)
    rec = run_episode(env, pol, seed=seed, record=True)
    title = f"{env_id}, QP servo, {schedule} schedule, psi={psi:g} deg, seed {seed}"
    print(f"wrote {figure4(env, rec, path, title=title)}")


def cmd_figure(args: argparse.Namespace) -> int:
    out = args.out or ("docs/figures/fig6.png" if args.kind == "fig6" else "figures/fig4.png")
    a = args
    _figure(out, a.psi, a.seed, a.solver, a.env, a.schedule, a.kind, _env_kwargs(a.env_kwarg))
    return 0


def _make_policy_factory(policy: str, solver: str, seed: int, trust_pickle: bool = False) -> Any:
    from baselines.rollout import RandomPolicy
    from baselines.servo import QPVisualServo

    if policy == "qp":
        return lambda env: QPVisualServo.from_env(env, solver=solver)
    if policy == "random":
        return lambda env: RandomPolicy(env.action_space, seed=seed)
    if policy == "qp-inverse-backlash":
        from baselines.inverse_backlash import InverseBacklashServo  # type: ignore[import-not-found]

        return lambda env: InverseBacklashServo.from_env(env, solver=solver)
    from agents.cli_agents import agent_path
    from agents.residual import load_policy

    path = agent_path(policy)
    return lambda env: load_policy(path, env, trust_pickle=trust_pickle)


def cmd_models(args: argparse.Namespace) -> int:
    from agents.cli_agents import models_table
    from agents.registry import list_models

    models = list_models()
    print(models_table(models))
    _write_json(models, args.json)
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    import gymnasium as gym

    import octscan_env
    from baselines.metrics import per_episode
    from baselines.rollout import METRICS, evaluate

    if args.env not in octscan_env.ENV_IDS:
        raise SystemExit(
            f"{PROG}: unknown env {args.env!r}; registered ids: {list(octscan_env.ENV_IDS)}"
        )
    kwargs = _env_kwargs(args.env_kwarg)
    if args.policy not in BUILTIN_POLICIES:
        from agents.cli_agents import check_agent

        check_agent(args.policy, args.env, args.trust_pickle, args.force)
    metrics, records = evaluate(
        lambda: gym.make(args.env, **kwargs),
        _make_policy_factory(args.policy, args.solver, args.seed, args.trust_pickle),
        args.episodes,
        args.seed,
        desc=f"{args.policy} on {args.env}",
    )
    print(
        f"{args.policy} on {args.env}: {args.episodes} episodes from seed {args.seed} (tracking phase)"
    )
    for k in METRICS:
        m = metrics[k]
        print(
            f"  {k:12s} avg {m['avg']:.3f} +- {m['ci95']:.3f} (95% CI over episodes)   max {m['max']:.3f}"
        )
    print(
        f"  coverage     {100 * metrics['coverage']['avg']:.1f}% (min {100 * metrics['coverage']['min']:.1f}%)"
    )
    print(
        f"  success rate {100 * metrics['success_rate']:.0f}%   safety violations {metrics['safety_violations']}   steps {metrics['steps']['avg']:.0f}"
    )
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
    _write_json(out, args.json)
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from benchmarks.bench_core import bench_core, format_bench

    res: dict[str, Any] = {"core": bench_core(runs=args.runs, steps=args.steps)}
    print(format_bench(res["core"]))
    if args.vision:
        from benchmarks.bench_vision import bench_vision

        res["vision"] = bench_vision(runs=args.runs)
        print(json.dumps(res["vision"], indent=2, default=float))
    if args.vector:  # batched env and batched servo against N (benchmarks/bench_vector.py)
        from pathlib import Path

        from benchmarks.bench_vector import bench_vector, format_table, plot

        res["vector"] = bench_vector(runs=min(args.runs, 3))
        print(format_table(res["vector"]))
        if args.vector_plot:
            plot(res["vector"], Path(args.vector_plot))
    _write_json(res, args.json)
    return 0


def cmd_perception(args: argparse.Namespace) -> int:
    from baselines.perception_report import figure_fig5, perception_report, vision_closed_loop

    kw = {"surface": args.surface} if args.surface else None
    rep = perception_report(episodes=args.episodes, seed=args.seed, env_kwargs=kw, env_id=args.env)
    print(json.dumps(rep, indent=2, default=float))
    out: dict[str, Any] = {"perception": rep}
    if args.closed_loop:
        row = vision_closed_loop(
            episodes=args.episodes, seed=args.seed, env_kwargs=kw, env_id=args.env
        )
        print(json.dumps(row, indent=2, default=float))
        out["closed_loop"] = row
    if args.fig5:
        print(f"wrote {figure_fig5(args.fig5, seed=args.seed)}")
    _write_json(out, args.json)
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    if args.engine == "rllib":  # --- rllib engine (issue 11.6) ---
        from agents.rllib_engine import cmd_train_rllib

        return cmd_train_rllib(args)  # --- end rllib engine ---
    from agents.train import train  # type: ignore[import-not-found]

    path = train(
        algo=args.algo,
        env_id=args.env,
        timesteps=args.timesteps,
        seed=args.seed,
        config_path=args.config,
        out_dir=args.out,
        n_envs=args.n_envs,
        resume=args.resume,
    )
    print(f"saved {path}")
    return 0


def cmd_results(args: argparse.Namespace) -> int:
    from agents.results import backlash_results  # type: ignore[import-not-found]

    res = backlash_results(episodes=args.episodes, seed=args.seed)
    print(res.get("markdown", json.dumps(res, indent=2, default=float)))
    _write_json(res, args.json)
    return 0


def _add_eval_parsers(sub: Any) -> None:
    """``table1`` and ``evaluate``."""
    t = sub.add_parser(
        "table1",
        help="reproduce the paper's Table I (QP servo, timed schedule, psi = 0/33/62/84 deg)",
    )
    t.add_argument("--episodes", type=_positive, default=10, help="episodes per row (default 10)")
    t.add_argument(
        "--convention",
        choices=["full", "half", "both"],
        default="full",
        help="psi as the cone's full aperture or its half-angle",
    )
    t.add_argument(
        "--sampling",
        choices=["cap", "angle"],
        default="cap",
        help="cone sampling: uniform over solid angle, or uniform tilt angle",
    )
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--solver", choices=["proxqp", "daqp", "quadprog"], default="proxqp")
    t.add_argument("--json", metavar="PATH", help="write the table as JSON")
    t.add_argument(
        "--figure", metavar="PNG", help="also write the fig-4-style figure of the psi = 0 run"
    )
    t.set_defaults(func=cmd_table1)

    e = sub.add_parser("evaluate", help="evaluate a policy over seeded episodes")
    e.add_argument("--env", default="OCTScan-v0", help="environment id")
    e.add_argument(
        "--policy",
        default="qp",
        help="qp | random | qp-inverse-backlash | a shipped model name (octscan models) | PATH.agent.zip",
    )
    e.add_argument(
        "--trust-pickle",
        action="store_true",
        help="allow a plain (pickled) SB3 zip: loading it can run arbitrary code",
    )
    e.add_argument(
        "--force", action="store_true", help="evaluate an agent on an env id other than its own"
    )
    e.add_argument("--episodes", type=_positive, default=10)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--solver", choices=["proxqp", "daqp", "quadprog"], default="proxqp")
    e.add_argument(
        "--env-kwarg",
        action="append",
        metavar="KEY=VALUE",
        help="extra gym.make keyword (JSON value), repeatable",
    )
    e.add_argument("--json", metavar="PATH")
    e.set_defaults(func=cmd_evaluate)


def _add_report_parsers(sub: Any) -> None:
    """``figure``, ``bench`` and ``perception``."""
    f = sub.add_parser(
        "figure",
        help="fig-4 style PNG of one QP-servo episode, or fig 6 (timed and gated on one seed)",
    )
    f.add_argument(
        "--out", default=None, help="PNG (default figures/fig4.png, docs/figures/fig6.png)"
    )
    f.add_argument("--kind", choices=["fig4", "fig6"], default="fig4")
    f.add_argument("--env", default="OCTScan-v0")
    f.add_argument("--schedule", choices=["timed", "gated"], default="timed")
    f.add_argument("--psi", type=float, default=0.0)
    f.add_argument("--seed", type=int, default=0)
    f.add_argument("--solver", choices=["proxqp", "daqp", "quadprog"], default="proxqp")
    f.add_argument("--env-kwarg", action="append", metavar="KEY=VALUE")
    f.set_defaults(func=cmd_figure)

    b = sub.add_parser("bench", help="throughput / latency benchmarks (medians of several runs)")
    b.add_argument("--runs", type=_positive, default=5)
    b.add_argument("--steps", type=_positive, default=2000)
    b.add_argument("--vision", action="store_true", help="also run the vision-pipeline benchmark")
    b.add_argument("--vector", action="store_true", help="also the batched env / servo vs N")
    b.add_argument("--vector-plot", metavar="PNG", help="log-log plot of the --vector results")
    b.add_argument("--json", metavar="PATH")
    b.set_defaults(func=cmd_bench)

    pr = sub.add_parser("perception", help="vision-pipeline accuracy report against ground truth")
    pr.add_argument("--episodes", type=_positive, default=3)
    pr.add_argument("--seed", type=int, default=0)
    pr.add_argument(
        "--env",
        choices=["OCTScanVision-v0", "OCTScanBacklashVision-v0"],
        default="OCTScanVision-v0",
        help="vision env id",
    )
    pr.add_argument(
        "--closed-loop",
        action="store_true",
        help="also run the QP servo closed loop on the env",
    )
    pr.add_argument(
        "--surface", choices=["plane", "cylinder"], help="tissue surface (default plane)"
    )
    pr.add_argument(
        "--fig5",
        metavar="PNG",
        help="also write the fig-5 style PNG (camera view, raw and processed B-scan)",
    )
    pr.add_argument("--json", metavar="PATH")
    pr.set_defaults(func=cmd_perception)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG,
        description="octscan: STRAS + OCT path scanning simulator, QP visual servo and RL agents",
    )
    sub = p.add_subparsers(dest="command", required=True)

    _add_eval_parsers(sub)
    mo = sub.add_parser("models", help="list the shipped agents (name, algo, env, held-out score)")
    mo.add_argument("--json", metavar="PATH", help="write the list as JSON")
    mo.set_defaults(func=cmd_models)

    _add_report_parsers(sub)

    tr = sub.add_parser("train", help="train an SB3 agent (residual on the QP servo by default)")
    tr.add_argument("--algo", choices=["sac", "td3", "ppo"], default="sac")
    tr.add_argument("--env", default="OCTScanBacklash-v0")
    tr.add_argument("--timesteps", type=_positive, default=50_000)
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--config", metavar="FILE.yaml", help="hyper-parameters (YAML)")
    tr.add_argument("--out", default="runs", help="output directory")
    tr.add_argument("--n-envs", type=_positive, default=1)
    tr.add_argument("--resume", metavar="CHECKPOINT.zip")
    # --- rllib engine (issue 11.6) ---
    tr.add_argument(
        "--engine",
        choices=["sb3", "rllib"],
        default="sb3",
        help="sb3 (default) or rllib (PPO on Ray env runners; --n-envs = envs per runner)",
    )
    tr.add_argument(
        "--num-env-runners", type=int, default=2, metavar="K", help="rllib: env-runner actors"
    )
    tr.add_argument(
        "--ray-address", metavar="ADDR", help="rllib: Ray cluster address (default: a local Ray)"
    )
    # --- end rllib engine ---
    tr.set_defaults(func=cmd_train)

    r = sub.add_parser(
        "results",
        help="backlash results table (QP, inverse backlash, residual and pure RL) on held-out seeds",
    )
    r.add_argument("--episodes", type=_positive, default=20)
    r.add_argument("--seed", type=int, default=10_000)
    r.add_argument("--json", metavar="PATH")
    r.set_defaults(func=cmd_results)
    from agents.cli_data import add_parsers  # dataset, bc, benchmark

    add_parsers(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
