"""``octscan train``: checks everything it can before training, removes a failed run's files.

Both engines get the same checks first (:func:`preflight`: seed, ``--n-envs``, ``--out``, the
YAML's keys and values, env keywords), and an option of the other engine is refused
(:func:`check_engine_options`) rather than silently ignored.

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
from octscan_env.errors import ConfigError

# options of one engine only: dest -> (engine, the value that means "not given"); the parser's
# default is that value, the engine's own default is filled in later (ENGINE_DEFAULTS)
ENGINE_OPTIONS: dict[str, tuple[str, Any]] = {
    "threads": ("sb3", None),
    "replay_buffer": ("sb3", None),
    "trust_pickle": ("sb3", False),
    "progress_bar": ("sb3", None),
    "num_env_runners": ("rllib", None),
    "ray_address": ("rllib", None),
}
ENGINE_DEFAULTS = {"threads": 1, "progress_bar": True, "num_env_runners": 2}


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
    tr.add_argument(
        "--n-envs",
        type=positive_int,
        default=1,
        help="parallel training envs (rllib: envs per env runner)",
    )
    tr.add_argument(
        "--resume",
        metavar="CHECKPOINT.zip",
        default=None,
        help="sb3: continue from a checkpoint of octscan train (needs --trust-pickle)",
    )
    tr.add_argument(
        "--trust-pickle",
        action="store_true",
        help="sb3: --resume loads the SB3 checkpoint and its replay buffer with pickle (can run "
        "code): allow it for your own files",
    )
    tr.add_argument(
        "--progress-bar",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="sb3: show SB3's progress bar (default: shown)",
    )
    tr.add_argument(
        "--replay-buffer",
        metavar="FILE.pkl",
        default=None,
        help="sb3, with --resume: the replay buffer to load (default: the one saved with the "
        "checkpoint's step count)",
    )
    tr.add_argument(
        "--threads",
        type=positive_int,
        default=None,
        help=f"sb3: torch threads (default: {ENGINE_DEFAULTS['threads']}; small MLPs train "
        "fastest on one, more only contend with the envs)",
    )
    tr.add_argument(
        "--engine",
        choices=["sb3", "rllib"],
        default="sb3",
        help="sb3, or rllib (PPO on Ray env runners; --n-envs = envs per runner)",
    )
    tr.add_argument(
        "--num-env-runners",
        type=positive_int,
        default=None,
        metavar="K",
        help=f"rllib: env runners (default: {ENGINE_DEFAULTS['num_env_runners']})",
    )
    tr.add_argument(
        "--ray-address",
        metavar="ADDR",
        default=None,
        help="rllib: the Ray cluster to join (default: $RAY_ADDRESS, else a local Ray)",
    )
    tr.set_defaults(func=cmd_train, outputs={})


def check_engine_options(args: argparse.Namespace) -> None:
    """Refuse an option the chosen ``--engine`` does not use (it would be silently ignored), then
    fill in the defaults of the engine's own options."""
    for dest, (engine, unset) in ENGINE_OPTIONS.items():
        value = getattr(args, dest, unset)
        if engine != args.engine and value is not unset:
            flag = "--" + dest.replace("_", "-")
            if dest == "progress_bar":
                flag = "--progress-bar" if value else "--no-progress-bar"
            raise CLIError(
                f"{flag} is an option of --engine {engine}; --engine {args.engine} does not use "
                "it: leave it out"
            )
    for dest, default in ENGINE_DEFAULTS.items():
        if getattr(args, dest, None) is None:
            setattr(args, dest, default)


def preflight(args: argparse.Namespace) -> None:
    """Every check that does not need training, for both engines: seed range and ``--n-envs``,
    the YAML (keys, types, ranges, the SB3 values), env keywords, resume, ``--out``."""
    import gymnasium as gym

    from agents.config import validate
    from agents.seeds import TRAIN_SEEDS
    from agents.train import check_resume, check_train_args, load_config, too_many_envs

    if not TRAIN_SEEDS[0] <= args.seed < TRAIN_SEEDS[1]:
        raise CLIError(
            f"--seed {args.seed}: training seeds must be in [{TRAIN_SEEDS[0]}, {TRAIN_SEEDS[1]})"
        )
    too_many = too_many_envs(args.n_envs, args.engine, "--n-envs")  # a typo, not a run
    if too_many:
        raise CLIError(too_many)
    check_train_args(args.algo, args.timesteps, args.n_envs, args.seed, args.engine)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise CLIError(f"--out {args.out}: exists and is not a directory")
    check_directory(out, "--out", args.out)
    try:
        cfg = load_config(check_config_file(args.config), args.algo)  # keys, types, ranges
    except ConfigError as exc:  # its message starts with the file's name
        raise CLIError(f"--config {exc}" if args.config else str(exc)) from exc
    try:
        validate(cfg, args.algo, args.env, n_envs=args.n_envs)  # env, servo, SB3 values
    except ConfigError as exc:
        raise CLIError(f"--config {args.config}: {exc}" if args.config else str(exc)) from exc
    gym.make(args.env, **dict(cfg.env_kwargs)).close()
    try:  # the file, algorithm, step count and trust of a checkpoint, read without unpickling
        check_resume(args.resume, args.replay_buffer, args.algo, args.timesteps, args.trust_pickle)
    except (ValueError, FileNotFoundError) as exc:
        raise CLIError(str(exc)) from exc


def check_config_file(config: str | None) -> str | None:
    """``--config``: an existing regular file (its text is checked by the config loader)."""
    if config is None:
        return None
    p = Path(config)
    if p.is_dir():
        raise CLIError(f"--config {config}: is a directory; give a YAML file")
    if not p.exists():
        raise CLIError(f"--config {config}: no such file")
    if not p.is_file():
        raise CLIError(f"--config {config}: not a regular file; give a YAML file")
    return config


def cmd_train(args: argparse.Namespace) -> int:
    import agents.train as training

    check_engine_options(args)
    if args.engine == "rllib":  # scale-out on Ray (agents.rllib_engine)
        from agents.rllib_engine import check_rllib_args, cmd_train_rllib

        check_rllib_args(args)  # --algo ppo, no --resume
        preflight(args)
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
