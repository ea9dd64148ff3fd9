"""`train --resume` unpickles nothing the user did not mark as trusted, and refuses what cannot
resume (another algorithm, a step count already reached, a replay buffer without a checkpoint)."""

from __future__ import annotations

import base64
import json
import os
import pickle
import zipfile
from pathlib import Path

import pytest

from agents.cli import main


def _fails(args: list[str]) -> str:
    """The one-line error of a refused command (``main`` exits with its message)."""
    with pytest.raises(SystemExit) as exc:
        main(args)
    msg = str(exc.value.code)
    assert msg.startswith("octscan: error: ") and "\n" not in msg, msg
    return msg


class _Payload:
    """Unpickling it creates the file ``path``: proof that something was unpickled."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (os.mkdir, (self.path,))


def _sb3_zip(path: Path, payload: _Payload, data: dict | None = None) -> Path:
    """An SB3-like SAC checkpoint zip whose ``data`` carries a pickled payload."""
    serialized = base64.b64encode(pickle.dumps(payload)).decode()
    data = {
        "target_entropy": -5.0,  # marks SAC (agents.sb3_zip.ALGO_MARKERS)
        "num_timesteps": 100,
        "observation_space": {":type:": "x", ":serialized:": serialized},
        **(data or {}),
    }
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("data", json.dumps(data))
        zf.writestr("policy.pth", b"not a real state dict")
    return path


@pytest.fixture
def evil(tmp_path: Path) -> tuple[Path, Path]:
    """A checkpoint named like ours and a replay buffer beside it, both unpickling a payload."""
    marker = tmp_path / "PWNED"
    ckpt = _sb3_zip(tmp_path / "residual_sac_x_100_steps.zip", _Payload(marker))
    buffer = tmp_path / "residual_sac_x_replay_buffer_100_steps.pkl"
    buffer.write_bytes(pickle.dumps(_Payload(marker)))
    return ckpt, marker


def test_cli_resume_refuses_an_untrusted_checkpoint_and_unpickles_nothing(
    evil: tuple[Path, Path], tmp_path: Path
) -> None:
    ckpt, marker = evil
    out = tmp_path / "runs"
    err = _fails(["train", "--resume", str(ckpt), "--timesteps", "200", "--out", str(out)])
    assert "--trust-pickle" in err and "arbitrary code" in err
    assert not marker.exists(), "the checkpoint or its replay buffer was unpickled"
    assert not out.exists(), "a refused resume wrote files"


def test_library_resume_refuses_without_trust_pickle(
    evil: tuple[Path, Path], tmp_path: Path
) -> None:
    from agents.errors import PickleRefusedError
    from agents.train import train

    ckpt, marker = evil
    with pytest.raises(PickleRefusedError, match="trust_pickle=True"):
        train("sac", timesteps=200, resume=ckpt, out_dir=tmp_path / "o", progress_bar=False)
    assert not marker.exists() and not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        (["--algo", "ppo", "--timesteps", "200"], "a SAC checkpoint; resume it with --algo sac"),
        (["--timesteps", "100"], "already at 100 steps"),
        (["--timesteps", "50"], "already at 100 steps"),
    ],
)
def test_cli_resume_refuses_what_cannot_resume(
    evil: tuple[Path, Path], tmp_path: Path, extra: list[str], match: str
) -> None:
    """Checked from the checkpoint's JSON before anything is unpickled, even when trusted."""
    ckpt, marker = evil
    out = tmp_path / "r"
    assert match in _fails(
        ["train", "--resume", str(ckpt), "--trust-pickle", "--out", str(out), *extra]
    )
    assert not marker.exists() and not out.exists()


def test_cli_replay_buffer_needs_resume(tmp_path: Path) -> None:
    buf = tmp_path / "b.pkl"
    buf.write_bytes(b"x")
    out = tmp_path / "runs"
    err = _fails(["train", "--replay-buffer", str(buf), "--timesteps", "10", "--out", str(out)])
    assert "--replay-buffer is for --resume" in err
    assert not out.exists()


def test_n_envs_has_an_upper_bound(tmp_path: Path) -> None:
    out = tmp_path / "runs"
    err = _fails(["train", "--n-envs", "100000", "--timesteps", "8", "--out", str(out)])
    assert "at most 1024 in-process envs" in err
    assert not out.exists()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"timesteps": "10"}, "timesteps must be an integer"),
        ({"n_envs": "2"}, "n_envs must be an integer"),
        ({"seed": None}, "seed must be an integer"),
        ({"timesteps": True}, "timesteps must be an integer"),
        ({"env_id": "Pendulum-v1"}, "env_id must be one of the OCTScan ids"),
        ({"threads": 0}, "threads must be an int >= 1"),
    ],
)
def test_train_refuses_bad_arguments_before_any_file(
    tmp_path: Path, kwargs: dict, match: str
) -> None:
    from agents.train import train
    from octscan_env.errors import ConfigError

    out = tmp_path / "o"
    with pytest.raises(ConfigError, match=match):
        train(**{"timesteps": 100, "out_dir": out, "progress_bar": False, **kwargs})
    assert not out.exists()


def test_train_refuses_a_file_as_out_dir(tmp_path: Path) -> None:
    from agents.train import train
    from octscan_env.errors import ConfigError

    f = tmp_path / "afile"
    f.write_text("x")
    with pytest.raises(ConfigError, match="exists and is not a directory"):
        train(timesteps=100, out_dir=f, progress_bar=False)
