"""``octscan record``: one episode of a policy as an mp4 (:func:`baselines.video.record_episode`)."""

from __future__ import annotations

import argparse
from typing import Any

from agents.cli.common import (
    CLIError,
    Formatter,
    atomic_output,
    env_kwargs,
    positive_int,
    seed_int,
)
from agents.cli.policies import add_policy_options, policy_factory

FPS_RANGE = (1, 240)  # frame rates players and ffmpeg's mp4 muxer handle


def fps(value: str) -> int:
    """A video frame rate: an integer in :data:`FPS_RANGE`."""
    v = positive_int(value)
    lo, hi = FPS_RANGE
    if not lo <= v <= hi:
        raise argparse.ArgumentTypeError(f"must be an integer in [{lo}, {hi}], got {value!r}")
    return v


def add_record(sub: Any) -> None:
    from agents.seeds import HELD_OUT_SEED

    help_text = (
        "write an mp4 of one episode (diagnostic view for model ids, endoscopic view with "
        "overlays and B-scan inset for vision ids)"
    )
    r = sub.add_parser("record", help=help_text, description=help_text, formatter_class=Formatter)
    add_policy_options(r, "OCTScan-v0")
    r.add_argument("--out", default="episode.mp4", help="output video (.mp4)")
    r.add_argument("--seed", type=seed_int, default=HELD_OUT_SEED, help="env seed of the episode")
    r.add_argument(
        "--max-steps",
        type=positive_int,
        default=None,
        help="stop after this many steps; if not given, at the episode's end",
    )
    r.add_argument(
        "--fps",
        type=fps,
        default=None,
        help=f"frame rate, {FPS_RANGE[0]}-{FPS_RANGE[1]}; if not given, the env's render_fps",
    )
    r.set_defaults(func=cmd_record, outputs={"out": (".mp4",)})


def cmd_record(args: argparse.Namespace) -> int:
    import gymnasium as gym

    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError as exc:
        raise CLIError("recording needs the video extra: pip install 'octscan[video]'") from exc
    from baselines.video import record_episode

    kwargs = env_kwargs(args.env_kwarg)
    make_policy = policy_factory(args)
    env = gym.make(args.env, render_mode="rgb_array", **kwargs)
    policy = make_policy(env)
    with atomic_output(args.out) as tmp:
        frames, rec = record_episode(
            env,
            policy,
            tmp,
            seed=args.seed,
            max_steps=args.max_steps,
            fps=args.fps,
            desc=f"recording {args.out}",
        )
    env.close()
    print(
        f"wrote {args.out}: {frames} frames, {rec.steps} steps, coverage {100 * rec.coverage:.1f}%"
    )
    return 0
