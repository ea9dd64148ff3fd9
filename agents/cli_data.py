"""``octscan dataset`` / ``octscan bc`` / ``octscan benchmark``: demonstrations, imitation, the suite.

Registered in :func:`agents.cli.build_parser` by :func:`add_parsers`.
"""

from __future__ import annotations

import argparse
import math
import shlex
import sys
from pathlib import Path
from typing import Any

from agents.cli.common import (
    CLIError,
    Formatter,
    check_directory,
    check_output,
    env_kwargs,
    non_negative_int,
    positive_float,
    positive_int,
    seed_int,
    write_json,
)
from agents.cli.policies import POLICY_HELP, add_policy_options

PROG = "octscan"


def _command() -> str:
    return " ".join([PROG, *map(shlex.quote, sys.argv[1:])])


def _check_policy(policy: str) -> None:
    """An unknown policy name or a missing file: ``octscan: error:`` exit."""
    from agents.benchmark import BUILTIN
    from agents.cli.policies import agent_path

    if policy not in BUILTIN:
        agent_path(policy)


def cmd_dataset(args: argparse.Namespace) -> int:
    from agents.cli.policies import policy_factory
    from agents.dataset import collect_dataset

    if args.policy == "inverse_backlash":  # the benchmark's spelling of qp-inverse-backlash
        args.policy = "qp-inverse-backlash"
    # the same checks as evaluate (policy name or file, pickles, the env it fits), before any
    # episode; sets args.env when --env is not given
    make_policy = policy_factory(args)
    try:
        ds = collect_dataset(
            args.env,
            make_policy,
            args.episodes,
            args.name,
            seed=args.seed,
            env_kwargs=env_kwargs(args.env_kwarg),
            algorithm_name=args.policy,
        )
    except ValueError as exc:
        raise SystemExit(f"{PROG}: error: {exc}") from exc
    print(
        f"wrote Minari dataset {args.name}: {ds.total_episodes} episodes, {ds.total_steps} steps "
        f"({args.policy} on {args.env}, seeds {args.seed}..{args.seed + args.episodes - 1})"
    )
    return 0


def _check_local_dataset(name: str) -> None:
    """Exit with a message that says how to make ``name`` when no local Minari dataset has it."""
    import minari
    from minari.storage.datasets_root_dir import get_dataset_path

    if name not in minari.list_local_datasets():
        raise SystemExit(
            f"{PROG}: error: no local Minari dataset {name!r} (looked for {get_dataset_path(name)}"
            "; MINARI_DATASETS_PATH moves the root); write one first with "
            f"'octscan dataset --env OCTScanBacklash-v0 --policy qp --episodes 50 --name {name}'"
        )


DAGGER_EPISODES = 40  # --dagger-episodes default


def check_bc_out(out: str) -> None:
    """``bc --out``: a directory (existing or to create) or a writable ``PATH.agent.zip``, as
    ``train --out`` is checked (before any work; creates nothing)."""
    from agents.agent_file import AGENT_SUFFIX
    from agents.bc import check_agent_output

    try:
        check_agent_output(out)
    except ValueError as exc:
        raise CLIError(str(exc)) from None
    if Path(out).expanduser().name.endswith(AGENT_SUFFIX):
        check_output(out, "--out")
    else:
        check_directory(Path(out).expanduser(), "--out", out)


def cmd_bc(args: argparse.Namespace) -> int:
    from agents.bc import train_bc

    if args.dagger_episodes is not None and not args.dagger_rounds:
        raise CLIError(
            f"--dagger-episodes {args.dagger_episodes} is for DAgger: give --dagger-rounds N "
            "(N >= 1) too, or leave it out"
        )
    check_bc_out(args.out)
    _check_local_dataset(args.dataset)
    if args.dagger_rounds:
        from agents.dagger import train_dagger

        path = train_dagger(
            args.dataset,
            args.out,
            rounds=args.dagger_rounds,
            episodes=args.dagger_episodes or DAGGER_EPISODES,
            epochs=args.epochs,
            seed=args.seed,
            command=_command(),
            batch_size=args.batch_size,
            lr=args.lr,
        )
        print(f"saved {path}")
        return 0
    path = train_bc(
        args.dataset,
        args.out,
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        command=_command(),
    )
    print(f"saved {path}")
    return 0


def _print_benchmark(res: dict[str, Any]) -> None:
    print(f"benchmark of {res['policy']}")
    for t in res["tasks"]:
        head = f"  {t['task']:16s} {t['env_id']:26s} seeds {t['seeds'][0]}-{t['seeds'][1]}"
        if t["status"] != "ok":
            print(f"{head}  {t['reason']}")
            continue
        m = t["metrics"]
        px, cov = m["image_px_mean"], m["coverage"]
        px_s = (
            "no tracking"
            if not math.isfinite(px["mean"])
            else f"{px['mean']:.2f} +- {px['ci95']:.2f} px"
        )
        print(
            f"{head}  image {px_s}  coverage {cov['mean']:.3f} +- {cov['ci95']:.3f}  "
            f"safety {int(m['safety_violations']['total'])}"
        )


def cmd_benchmark(args: argparse.Namespace) -> int:
    from agents.benchmark import BUILTIN, TASK_NAMES, run_benchmark

    tasks = None if args.tasks is None else [t.strip() for t in args.tasks.split(",")]
    if tasks is not None and not all(tasks):
        raise SystemExit(
            f"{PROG}: error: --tasks {args.tasks!r} names an empty task; give a comma-separated "
            f"subset of {','.join(TASK_NAMES)}, or leave --tasks out to run them all"
        )
    if args.leaderboard or args.policy not in BUILTIN:
        import torch

        torch.set_num_threads(args.threads)  # small MLPs: extra threads only contend
    if tasks is not None and not set(tasks) <= set(TASK_NAMES):
        raise SystemExit(f"{PROG}: error: --tasks must be among {','.join(TASK_NAMES)}")
    if args.leaderboard:
        from agents.leaderboard import leaderboard

        # every leaderboard row is a fixed policy, run on its own tasks; its JSON is PATH.json
        given = [f for f, v in (("--policy", args.policy), ("--json", args.json)) if v is not None]
        given += ["--force"] if args.force else []
        if given:
            raise CLIError(
                f"--leaderboard runs every row (its own policies, each on its own env) and writes "
                f"{Path(args.leaderboard).with_suffix('.json')}: leave out {', '.join(given)}"
            )
        check_output(str(Path(args.leaderboard).with_suffix(".json")), "--leaderboard's JSON")

        board = leaderboard(args.leaderboard, tasks, args.episodes)
        print(board["markdown"])
        print(f"wrote {args.leaderboard} and {Path(args.leaderboard).with_suffix('.json')}")
        return 0
    if args.policy is None:
        raise SystemExit(f"{PROG}: error: benchmark needs --policy or --leaderboard")
    _check_policy(args.policy)
    try:
        res = run_benchmark(args.policy, tasks, args.episodes, force=args.force)
    except (ValueError, FileNotFoundError) as exc:
        raise SystemExit(f"{PROG}: error: {exc}") from exc
    _print_benchmark(res)
    write_json(res, args.json)
    return 0


# over 60 lines: the three sub-commands' options, listed in full so `--help` reads like the code
def add_parsers(sub: Any) -> None:
    """Add the ``dataset``, ``bc`` and ``benchmark`` sub-commands to ``sub``."""
    from agents.dataset import DEMO_SEED

    def parser(name: str, help_text: str) -> Any:
        return sub.add_parser(
            name, help=help_text, description=help_text, formatter_class=Formatter
        )

    d = parser("dataset", "write a policy's episodes as a Minari dataset")
    add_policy_options(d, "OCTScanBacklash-v0")  # --env, --policy, --trust-pickle, --force, ...
    d.add_argument("--episodes", type=positive_int, default=100, help="episodes to record")
    d.add_argument("--name", required=True, help="Minari dataset id NAMESPACE/NAME-vN")
    d.add_argument(
        "--seed",
        type=seed_int,
        default=DEMO_SEED,
        help="first env seed (inside the training range)",
    )
    d.set_defaults(func=cmd_dataset, outputs={})

    b = parser("bc", "behaviour cloning of a Minari dataset into an .agent.zip")
    b.add_argument("--dataset", required=True, help="Minari dataset id")
    b.add_argument("--out", default="runs/bc", help="output directory or PATH.agent.zip")
    b.add_argument("--epochs", type=positive_int, default=30, help="passes over the dataset")
    b.add_argument("--batch-size", type=positive_int, default=256, help="minibatch size")
    b.add_argument("--lr", type=positive_float, default=1e-3, help="Adam learning rate")
    b.add_argument("--seed", type=seed_int, default=0, help="torch and rollout seed")
    b.add_argument(
        "--dagger-rounds",
        type=non_negative_int,
        default=0,
        help="after BC, DAgger rounds (clone rolled out, states labelled by the QP servo)",
    )
    b.add_argument(
        "--dagger-episodes",
        type=positive_int,
        default=None,
        help=f"with --dagger-rounds: rollouts per round (default: {DAGGER_EPISODES})",
    )
    b.set_defaults(func=cmd_bc, outputs={})

    from agents.benchmark import TASK_NAMES

    k = parser("benchmark", "the fixed benchmark suite on held-out seeds (or the leaderboard)")
    k.add_argument("--policy", default=None, help=f"{POLICY_HELP} (or --leaderboard)")
    k.add_argument(
        "--episodes",
        type=positive_int,
        default=None,
        help="episodes per task (default: 20 per model-mode task, 10 per vision task)",
    )
    k.add_argument(
        "--tasks", default=None, help=f"comma-separated subset of {','.join(TASK_NAMES)} (all)"
    )
    k.add_argument(
        "--force", action="store_true", help="with --policy: run an agent on tasks of other env ids"
    )
    k.add_argument(
        "--threads", type=positive_int, default=1, help="torch threads of agent policies"
    )
    k.add_argument(
        "--json", metavar="PATH", default=None, help="write the results as JSON (with --policy)"
    )
    k.add_argument(
        "--leaderboard",
        metavar="PATH.md",
        default=None,
        help="run every leaderboard row; write the markdown table and PATH.json",
    )
    k.set_defaults(func=cmd_benchmark, outputs={"json": (), "leaderboard": (".md",)})


__all__ = ["add_parsers", "cmd_bc", "cmd_benchmark", "cmd_dataset"]
