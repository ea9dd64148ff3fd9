"""The command line's contract: help and defaults, version, seeds, videos (``octscan record``)."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import agents.seeds
import octscan_env  # noqa: F401  (registers the ids)
from agents.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    raise AssertionError("no subcommands")


def test_every_option_has_help_and_shows_its_default() -> None:
    subs = _subparsers(build_parser())
    assert {"table1", "evaluate", "models", "record", "train", "figure", "bench"} <= set(subs)
    for name, sub in subs.items():
        assert isinstance(sub.formatter_class, type)
        assert issubclass(sub.formatter_class, argparse.ArgumentDefaultsHelpFormatter), name
        fmt = sub.formatter_class(prog=sub.prog)
        for action in sub._actions:
            assert action.help, f"octscan {name} {action.option_strings}: no help text"
            shown = fmt._get_help_string(action) or ""
            if action.default is None:  # "not given": the text says what happens, no "None"
                assert "(default: None)" not in shown, (name, action.option_strings)
            elif action.option_strings and action.default is not argparse.SUPPRESS:
                assert "default" in shown, (name, action.option_strings)
        assert "(default: None)" not in sub.format_help(), name


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.startswith("octscan ")


def test_seed_constants_agree_with_training() -> None:
    import agents.train

    assert agents.seeds.HELD_OUT_SEED == agents.train.HELD_OUT_SEED
    assert agents.seeds.TRAIN_SEEDS == agents.train.TRAIN_SEEDS
    assert agents.seeds.VALID_SEEDS == agents.train.VALID_SEEDS
    import agents.config

    assert agents.seeds.ALGOS == tuple(sorted(agents.config.ALGO_DEFAULTS))


def test_evaluate_defaults_to_held_out_seeds_and_warns_on_overlap(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = build_parser().parse_args(["evaluate"])
    assert args.seed == agents.seeds.HELD_OUT_SEED
    out = tmp_path / "e.json"
    assert main(["evaluate", "--policy", "random", "--episodes", "1", "--json", str(out)]) == 0
    assert "overlap" not in capsys.readouterr().err
    argv = ["evaluate", "--policy", "random", "--episodes", "2", "--seed", "9999"]
    assert main(argv) == 0
    assert "overlap the training range" in capsys.readouterr().err


def test_evaluate_runs_an_agent_on_its_own_env_without_env(tmp_path: Path) -> None:
    """No --env: a shipped agent runs on the env id it was trained on, a builtin policy on
    OCTScan-v0 (the inverse-backlash ones on OCTScanBacklash-v0); an explicit other --env is
    still refused without --force."""
    import json

    out = tmp_path / "e.json"
    argv = ["evaluate", "--policy", "residual_sac", "--episodes", "1", "--json", str(out)]
    assert main(argv) == 0
    assert json.loads(out.read_text())["env_id"] == "OCTScanBacklash-v0"
    assert main(["evaluate", "--policy", "qp", "--episodes", "1", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["env_id"] == "OCTScan-v0"
    # the backlash compensators default to the backlash robot (on OCTScan-v0 they are refused)
    for name in ("qp-play-estimator", "qp-play-estimator-fused", "qp-play-estimator-safe"):
        argv = ["evaluate", "--policy", name, "--episodes", "1", "--json", str(out)]
        assert main(argv) == 0
        assert json.loads(out.read_text())["env_id"] == "OCTScanBacklash-v0"
    with pytest.raises(SystemExit, match="was trained on OCTScanBacklash-v0, not OCTScan-v0"):
        main(["evaluate", "--policy", "residual_sac", "--env", "OCTScan-v0", "--episodes", "1"])


def test_outputs_are_checked_before_the_work(tmp_path: Path) -> None:
    """A bad --json fails at once (1000 episodes would take minutes)."""
    bad = tmp_path / "file"
    bad.write_text("x")
    with pytest.raises(SystemExit, match="not a directory"):
        main(["evaluate", "--episodes", "1000", "--json", str(bad / "e.json")])


@pytest.mark.parametrize("env_id", ["OCTScan-v0", "OCTScanVision-v0"])
def test_record_writes_a_playable_mp4(tmp_path: Path, env_id: str) -> None:
    from baselines.video import count_frames

    out = tmp_path / "videos" / f"{env_id}.mp4"
    argv = ["record", "--env", env_id, "--out", str(out), "--max-steps", "12", "--seed", "10001"]
    assert main(argv) == 0
    assert count_frames(out) == 13  # the frame after reset + one per step
    assert [p.name for p in out.parent.iterdir()] == [out.name]  # no temporary file left


def test_record_through_the_entry_point(tmp_path: Path) -> None:
    """``python -m agents.cli record`` in a fresh directory, as a user runs it."""
    import imageio.v2 as imageio

    env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}
    cmd = [sys.executable, "-m", "agents.cli", "record", "--out", "ep.mp4", "--max-steps", "5"]
    res = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    frame = imageio.get_reader(str(tmp_path / "ep.mp4"), format="FFMPEG").get_data(0)
    assert frame.shape == (576, 720, 3) and frame.std() > 1.0  # the diagnostic view, not blank


def test_gymnasium_record_video_works_with_the_declared_extra(tmp_path: Path) -> None:
    pytest.importorskip("moviepy")
    from gymnasium.wrappers import RecordVideo

    env = RecordVideo(
        gym.make("OCTScan-v0", render_mode="rgb_array", max_episode_steps=8),
        str(tmp_path / "videos"),
        episode_trigger=lambda i: True,
        disable_logger=True,
    )
    env.reset(seed=0)
    done = False
    while not done:
        _, _, terminated, truncated, _ = env.step(np.zeros(5, dtype=np.float32))
        done = terminated or truncated
    env.close()
    videos = list((tmp_path / "videos").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000
