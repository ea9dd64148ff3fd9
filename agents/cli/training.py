"""``octscan train``: checks everything it can before training, removes a failed run's files.

Ctrl-C: the files are kept (``agents.train.train`` may save a checkpoint on the way out; if the
``KeyboardInterrupt`` it re-raises carries a ``checkpoint`` attribute, its path is printed) and
the command exits with status 130 and one line.
"""

from __future__ import annotations

import argparse
import contextlib
import shutil
from pathlib import Path
from typing import Any

from agents.cli.common import (
    CLIError,
    Formatter,
    check_directory,
    env_id,
    positive_int,
    seed_int,
)


def add_train(sub: Any) -> None:
    from agents.seeds import ALGOS, TRAIN_SEEDS

    help_text = "train an SB3 agent (residual on the QP servo by default)"
    tr = sub.add_parser("train", help=help_text, description=help_text, formatter_class=Formatter)
    tr.add_argument("--algo", choices=ALGOS, default="sac", help="SB3 algorithm")
    tr.add_argument("--env", type=env_id, default="OCTScanBacklash-v0", help="environment id")
    tr.add_argument(
        "--timesteps", type=positive_int, default=50_000, help="total env steps to reach"
    )
    tr.add_argument(
        "--seed",
        type=seed_int,
        default=0,
        help=f"training seed, in [0, {TRAIN_SEEDS[1]}) (evaluation uses held-out seeds)",
    )
    tr.add_argument(
        "--config", metavar="FILE.yaml", default=None, help="hyper-parameters (YAML mapping)"
    )
    tr.add_argument("--out", default="runs", help="output directory")
    tr.add_argument("--n-envs", type=positive_int, default=1, help="parallel training envs")
    tr.add_argument(
        "--resume",
        metavar="CHECKPOINT.zip",
        default=None,
        help="continue from a checkpoint of octscan train (needs --trust-pickle)",
    )
    tr.add_argument(
        "--trust-pickle",
        action="store_true",
        help="--resume loads the SB3 checkpoint and its replay buffer with pickle (can run code): "
        "allow it for your own files",
    )
    tr.add_argument(
        "--progress-bar",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="show SB3's progress bar",
    )
    tr.add_argument(
        "--replay-buffer",
        metavar="FILE.pkl",
        default=None,
        help="with --resume: the replay buffer to load (default: the checkpoint's own step count)",
    )
    tr.add_argument(
        "--threads",
        type=positive_int,
        default=1,
        help="torch threads (small MLPs train fastest on one; more only contend with the envs)",
    )
    tr.add_argument(
        "--engine",
        choices=["sb3", "rllib"],
        default="sb3",
        help="sb3, or rllib (PPO on Ray env runners; --n-envs = envs per runner)",
    )
    tr.add_argument(
        "--num-env-runners", type=positive_int, default=2, metavar="K", help="rllib: env runners"
    )
    tr.add_argument(
        "--ray-address", metavar="ADDR", default=None, help="rllib: Ray cluster (default: local)"
    )
    tr.set_defaults(func=cmd_train, outputs={})


def preflight(args: argparse.Namespace) -> None:
    """Every check that does not need training: seed range, YAML, env keywords, resume, --out."""
    import gymnasium as gym

    from agents.seeds import TRAIN_SEEDS
    from agents.train import check_resume, load_config

    if not TRAIN_SEEDS[0] <= args.seed < TRAIN_SEEDS[1]:
        raise CLIError(
            f"--seed {args.seed}: training seeds must be in [{TRAIN_SEEDS[0]}, {TRAIN_SEEDS[1]})"
        )
    if args.config is not None and not Path(args.config).is_file():
        raise CLIError(f"--config {args.config}: no such file")
    cfg = load_config(args.config, args.algo)  # validated: unknown keys, types, ranges
    gym.make(args.env, **dict(cfg.env_kwargs)).close()
    try:  # the file, algorithm, step count and trust of a checkpoint, read without unpickling
        check_resume(args.resume, args.replay_buffer, args.algo, args.timesteps, args.trust_pickle)
    except (ValueError, FileNotFoundError) as exc:
        raise CLIError(str(exc)) from exc
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise CLIError(f"--out {args.out}: exists and is not a directory")
    check_directory(out, "--out", args.out)


def cmd_train(args: argparse.Namespace) -> int:
    import agents.train as training

    if args.engine == "rllib":  # scale-out on Ray (agents.rllib_engine)
        from agents.rllib_engine import cmd_train_rllib

        return cmd_train_rllib(args)
    preflight(args)
    out = Path(args.out)
    before = set(out.iterdir()) if out.is_dir() else None
    try:
        path = training.train(
            algo=args.algo,
            env_id=args.env,
            timesteps=args.timesteps,
            seed=args.seed,
            config_path=args.config,
            out_dir=args.out,
            n_envs=args.n_envs,
            resume=args.resume,
            progress_bar=args.progress_bar,
            replay_buffer=args.replay_buffer,
            threads=args.threads,
            trust_pickle=args.trust_pickle,
        )
    except KeyboardInterrupt as exc:  # the checkpoint (if train saved one) is kept
        checkpoint = getattr(exc, "checkpoint", None)
        exc.args = (
            (f"training interrupted; checkpoint saved to {checkpoint}",) if checkpoint else ()
        )
        raise
    except training.TrainingFailed:  # the run folder and its checkpoint are kept
        raise
    except BaseException:
        remove_new_entries(out, before)
        raise
    print(f"saved {path}")
    return 0


def remove_new_entries(out: Path, before: set[Path] | None) -> None:
    """Delete what a failed run created in ``out`` (the whole ``out`` if it did not exist)."""
    if not out.exists():
        return
    if before is None:
        shutil.rmtree(out, ignore_errors=True)
        return
    for entry in set(out.iterdir()) - before:
        with contextlib.suppress(OSError):
            shutil.rmtree(entry) if entry.is_dir() else entry.unlink()
