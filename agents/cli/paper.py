"""The paper's numbers and figures: ``table1``, ``figure``, ``perception``, ``results``, ``bench``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from agents.cli.common import (
    FIGURE_SUFFIXES,
    SOLVERS,
    CLIError,
    Formatter,
    add_env_kwarg,
    add_json,
    atomic_output,
    check_output,
    env_id,
    env_kwargs,
    positive_int,
    psi_deg,
    seed_int,
    write_json,
)


class _Given(argparse.Action):
    """Store the value and note the option in ``namespace.given`` (given on the command line,
    not left at its default)."""

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        setattr(namespace, self.dest, values)
        namespace.given = (*getattr(namespace, "given", ()), self.dest)


def _parser(sub: Any, name: str, help_text: str) -> argparse.ArgumentParser:
    return sub.add_parser(name, help=help_text, description=help_text, formatter_class=Formatter)


def _seed(p: argparse.ArgumentParser, default: int = 0) -> None:
    p.add_argument("--seed", type=seed_int, default=default, help="first env seed")


# ----------------------------------------------------------------------------- table1
def add_table1(sub: Any) -> None:
    t = _parser(sub, "table1", "reproduce the paper's Table I (QP servo, timed, psi = 0/33/62/84)")
    t.add_argument("--episodes", type=positive_int, default=10, help="episodes per row")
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
    _seed(t)
    t.add_argument("--solver", choices=SOLVERS, default="proxqp", help="QP solver of the servo")
    add_json(t, "the table")
    t.add_argument(
        "--figure", metavar="PNG", default=None, help="also write a fig-4 figure of the psi=0 run"
    )
    t.set_defaults(func=cmd_table1, outputs={"json": (), "figure": FIGURE_SUFFIXES})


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
        print(format_table1(res) + "\n")
        results.append(res)
    write_json(results[0] if len(results) == 1 else {"tables": results}, args.json)
    if args.figure:
        figure_of_episode(args.figure, "OCTScan-v0", {"schedule": "timed"}, args.seed, args.solver)
    return 0


# ----------------------------------------------------------------------------- figure
def add_figure(sub: Any) -> None:
    f = _parser(sub, "figure", "write a fig-4 (or fig-6) style figure of one QP-servo episode")
    f.add_argument(
        "--out",
        default=None,
        help="output image; if not given, figures/fig4.png (fig4) or docs/figures/fig6.png (fig6)",
    )
    f.add_argument(
        "--kind",
        choices=["fig4", "fig6"],
        default="fig4",
        help="fig4: one episode; fig6: the experiment, timed and gated on one seed",
    )
    f.add_argument("--env", type=env_id, default="OCTScan-v0", help="environment id")
    f.add_argument(
        "--schedule",
        action=_Given,
        choices=["timed", "gated"],
        default="timed",
        help="target schedule (fig4 only: fig6 runs both)",
    )
    f.add_argument(
        "--psi",
        action=_Given,
        type=psi_deg,
        default=0.0,
        help="normal disturbance cone psi [deg]",
    )
    _seed(f)
    f.add_argument("--solver", choices=SOLVERS, default="proxqp", help="QP solver of the servo")
    add_env_kwarg(f)
    f.set_defaults(func=cmd_figure, outputs={"out": FIGURE_SUFFIXES}, given=())


def figure_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """``gym.make`` keywords of ``octscan figure``: ``--env-kwarg`` pairs merged with
    ``--schedule`` / ``--psi``; refuses the two disagreeing, and ``--schedule`` with fig6."""
    kwargs = env_kwargs(args.env_kwarg)
    for dest, key in (("schedule", "schedule"), ("psi", "psi_deg")):
        value = getattr(args, dest)
        if dest in args.given and key in kwargs and kwargs[key] != value:
            raise CLIError(
                f"--{dest} {value} and --env-kwarg {key}={kwargs[key]} conflict; give only one"
            )
    if args.kind == "fig6" and ("schedule" in args.given or "schedule" in kwargs):
        what = "--schedule" if "schedule" in args.given else "--env-kwarg schedule"
        raise CLIError(f"--kind fig6 runs both schedules (timed and gated): drop {what}")
    return {"schedule": args.schedule, "psi_deg": args.psi, **kwargs}


def cmd_figure(args: argparse.Namespace) -> int:
    kwargs = figure_kwargs(args)
    if args.kind == "fig6":  # both schedules on the same seed (baselines.experiment)
        from baselines.experiment import fig6_experiment

        out = args.out or "docs/figures/fig6.png"
        check_output(out, "--out", FIGURE_SUFFIXES)
        del kwargs["schedule"]
        psi = kwargs.pop("psi_deg")
        with atomic_output(out) as tmp:
            fig6_experiment(str(tmp), args.env, args.seed, psi, args.solver, kwargs)
        print(f"wrote {out}")
        return 0
    out = args.out or "figures/fig4.png"
    check_output(out, "--out", FIGURE_SUFFIXES)  # the default too, before the episode
    figure_of_episode(out, args.env, kwargs, args.seed, args.solver)
    return 0


def figure_of_episode(
    path: str,
    env: str,
    kwargs: dict[str, Any],
    seed: int,
    solver: str,
) -> None:
    """Run one QP-servo episode and write its fig-4 / fig-6 style figure to ``path`` atomically."""
    import gymnasium as gym

    from baselines.figures import figure4
    from baselines.rollout import run_episode
    from baselines.servo import QPVisualServo

    e = gym.make(env, **kwargs)
    rec = run_episode(e, QPVisualServo.from_env(e, solver=solver), seed=seed, record=True)
    cfg = e.unwrapped.cfg
    title = (
        f"{env}, QP servo, {cfg.task.schedule} schedule, psi={cfg.perception.psi_deg:g} deg, "
        f"seed {seed}"
    )
    with atomic_output(path) as tmp:
        figure4(e, rec, str(tmp), title=title)
    print(f"wrote {path}")


# ----------------------------------------------------------------------------- perception
def add_perception(sub: Any) -> None:
    pr = _parser(sub, "perception", "vision-pipeline accuracy report against ground truth")
    pr.add_argument(
        "--env",
        choices=["OCTScanVision-v0", "OCTScanBacklashVision-v0"],
        default="OCTScanVision-v0",
        help="vision env id",
    )
    pr.add_argument("--episodes", type=positive_int, default=3, help="number of episodes")
    _seed(pr)
    pr.add_argument(
        "--closed-loop",
        action="store_true",
        help="also run the QP servo closed loop on the env",
    )
    pr.add_argument(
        "--surface", choices=["plane", "cylinder"], default="plane", help="tissue surface"
    )
    pr.add_argument(
        "--fig5",
        metavar="PNG",
        default=None,
        help="also write the fig-5 style figure (camera view, raw and processed B-scan)",
    )
    add_json(pr, "the report")
    pr.set_defaults(func=cmd_perception, outputs={"json": (), "fig5": FIGURE_SUFFIXES})


def cmd_perception(args: argparse.Namespace) -> int:
    if args.fig5 and args.surface != "plane":  # figure_fig5 makes its env without keywords
        raise CLIError(
            f"--fig5 is drawn on the plane surface only, not --surface {args.surface}: drop "
            "--fig5, or write it in a run with --surface plane"
        )
    from baselines.perception_report import figure_fig5, perception_report, vision_closed_loop

    kw = {"surface": args.surface}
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
        with atomic_output(args.fig5) as tmp:
            figure_fig5(str(tmp), seed=args.seed, env_id=args.env)
        print(f"wrote {args.fig5}")
    write_json(out, args.json)
    return 0


# ----------------------------------------------------------------------------- results
def add_results(sub: Any) -> None:
    from agents.seeds import HELD_OUT_SEED

    r = _parser(sub, "results", "backlash results table (QP, inverse backlash, residual, pure RL)")
    r.add_argument("--episodes", type=positive_int, default=20, help="held-out episodes per row")
    _seed(r, HELD_OUT_SEED)
    add_json(r, "the table")
    r.set_defaults(func=cmd_results, outputs={"json": ()})


def cmd_results(args: argparse.Namespace) -> int:
    from agents.results import backlash_results

    res = backlash_results(episodes=args.episodes, seed=args.seed)
    print(res.get("markdown", json.dumps(res, indent=2, default=float)))
    write_json(res, args.json)
    return 0


# ----------------------------------------------------------------------------- bench
def add_bench(sub: Any) -> None:
    b = _parser(
        sub,
        "bench",
        "throughput / latency benchmarks: medians of several runs, each beside Pendulum-v1 timed "
        "right before it (the ratio is what carries across machines)",
    )
    b.add_argument("--runs", type=positive_int, default=5, help="runs (medians are reported)")
    b.add_argument("--steps", type=positive_int, default=2000, help="env steps per run")
    b.add_argument("--vision", action="store_true", help="also run the vision-pipeline benchmark")
    b.add_argument("--vector", action="store_true", help="also the batched env / servo vs N")
    b.add_argument(
        "--scenes",
        action="store_true",
        help="also the cost of a random-scene reset (scene draws + feasibility sweeps) per id",
    )
    b.add_argument(
        "--vector-plot",
        metavar="PNG",
        default=None,
        help="plot of the --vector run (needs --vector)",
    )
    add_json(b, "the measurements")
    b.set_defaults(func=cmd_bench, outputs={"json": (), "vector_plot": FIGURE_SUFFIXES})


def cmd_bench(args: argparse.Namespace) -> int:
    if args.vector_plot and not args.vector:
        raise CLIError("--vector-plot needs --vector (it plots the batched-env run)")
    from baselines.bench import bench_core, format_bench
    from baselines.bench_vision import bench_vision

    res: dict[str, Any] = {"core": bench_core(runs=args.runs, steps=args.steps)}
    print(format_bench(res["core"]))
    if args.vision:
        res["vision"] = {s: bench_vision(runs=args.runs, surface=s) for s in ("plane", "cylinder")}
        print(json.dumps(res["vision"], indent=2, default=float))
    if args.scenes:  # random-scene resets: the scene draws and their feasibility sweeps
        from baselines.bench import bench_scenes, format_scenes

        res["scenes"] = bench_scenes(runs=min(args.runs, 3))
        print(format_scenes(res["scenes"]))
    if args.vector:  # batched env and batched servo against N
        from baselines.bench_vector import bench_vector, format_table, plot

        res["vector"] = bench_vector(runs=min(args.runs, 3))
        print(format_table(res["vector"]))
        if args.vector_plot:
            with atomic_output(args.vector_plot) as tmp:
                plot(res["vector"], Path(tmp))
    write_json(res, args.json)
    return 0
