"""Bad command lines, run as a user would (``python -m agents.cli`` in a fresh directory).

Each one must exit non-zero (2 for usage errors, 1 for runtime errors) with exactly one
``octscan: error:`` line, print no traceback and leave no file behind.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
USAGE, RUNTIME = 2, 1

# (argv, expected exit status)
BAD: list[tuple[list[str], int]] = [
    # the command itself
    ([], USAGE),
    (["nosuch"], USAGE),
    (["--bogus"], USAGE),
    # table1
    (["table1", "--episodes", "0"], USAGE),
    (["table1", "--episodes", "-3"], USAGE),
    (["table1", "--episodes", "2.5"], USAGE),
    (["table1", "--seed", "-1"], USAGE),
    (["table1", "--seed", "abc"], USAGE),
    (["table1", "--convention", "quarter"], USAGE),
    (["table1", "--solver", "gurobi"], USAGE),
    (["table1", "--json", "/dev/null/t1.json"], RUNTIME),
    (["table1", "--json", "."], RUNTIME),
    (["table1", "--json", ""], RUNTIME),
    (["table1", "--json", "afile/t1.json"], RUNTIME),
    (["table1", "--figure", "fig.txt"], RUNTIME),
    (["table1", "--figure", "/proc/fig.png"], RUNTIME),
    # evaluate
    (["evaluate", "--policy", "nonsense"], RUNTIME),
    # the inverse-backlash servos on a robot without backlash
    (["evaluate", "--policy", "qp-inverse-backlash", "--env", "OCTScan-v0"], RUNTIME),
    (["evaluate", "--policy", "qp-adaptive-inverse", "--env", "OCTScanVision-v0"], RUNTIME),
    (["evaluate", "--policy", "qp-play-estimator", "--env", "OCTScan-v0"], RUNTIME),
    # the play estimator needs the camera measured, not the encoders' estimate
    (
        ["evaluate", "--policy", "qp-play-estimator", "--env-kwarg", "camera_estimate=commanded"],
        RUNTIME,
    ),
    (["evaluate", "--env", "NoSuchEnv-v0"], USAGE),
    (["evaluate", "--policy", "missing.agent.zip"], RUNTIME),
    (["evaluate", "--policy", "corrupt.zip"], RUNTIME),
    (["evaluate", "--policy", "corrupt.zip", "--trust-pickle"], RUNTIME),
    (["evaluate", "--policy", "corrupt.agent.zip"], RUNTIME),
    (["evaluate", "--policy", "empty.zip"], RUNTIME),
    (["evaluate", "--seed", "-1"], USAGE),
    (["evaluate", "--seed", "1e3"], USAGE),
    (["evaluate", "--episodes", "0"], USAGE),
    (["evaluate", "--env-kwarg", "novalue"], RUNTIME),
    (["evaluate", "--env-kwarg", "=3"], RUNTIME),
    (["evaluate", "--env-kwarg", "psi_deg=abc"], RUNTIME),
    (["evaluate", "--env-kwarg", "psi_deg=1e999"], RUNTIME),
    (["evaluate", "--env-kwarg", "psi_deg=400"], RUNTIME),
    (["evaluate", "--env-kwarg", "bogus=1"], RUNTIME),
    (["evaluate", "--env-kwarg", "config=x"], RUNTIME),
    (["evaluate", "--env-kwarg", 'config={"path": {"n_samples": 100000000}}'], RUNTIME),
    (["evaluate", "--env-kwarg", 'config={"path": {"kind": "line", "length": 1e9}}'], RUNTIME),
    (["evaluate", "--env-kwarg", 'config={"path": {"kind": "line", "spacing": 1e-9}}'], RUNTIME),
    (["evaluate", "--env-kwarg", 'config={"contact": {"k_tissue": 1e999}}'], RUNTIME),
    (["evaluate", "--env-kwarg", 'config={"task": {"start_noise": [1]}}'], RUNTIME),
    (["evaluate", "--env-kwarg", "render_mode=human"], RUNTIME),
    (["evaluate", "--json", "/dev/null/ev.json"], RUNTIME),
    (["evaluate", "--policy", "residual_sac", "--env", "OCTScan-v0"], RUNTIME),
    (["evaluate", "--solver", "xx"], USAGE),
    # models
    (["models", "--json", "/dev/null/m.json"], RUNTIME),
    (["models", "--bogus"], USAGE),
    # figure
    (["figure", "--out", "/dev/null/f.png"], RUNTIME),
    (["figure", "--out", "fig.xyz"], RUNTIME),
    (["figure", "--psi", "nan"], USAGE),
    (["figure", "--psi", "inf"], USAGE),
    (["figure", "--psi", "400"], USAGE),  # the flag's range, said by argparse
    (["figure", "--kind", "fig9"], USAGE),
    (["figure", "--env-kwarg", "schedule=sometimes"], RUNTIME),
    # bench
    (["bench", "--runs", "0"], USAGE),
    (["bench", "--steps", "x"], USAGE),
    (["bench", "--json", "/dev/null/b.json"], RUNTIME),
    # perception
    (["perception", "--episodes", "0"], USAGE),
    (["perception", "--surface", "sphere"], USAGE),
    (["perception", "--fig5", "/dev/null/f5.png"], RUNTIME),
    # record
    (["record", "--out", "video.avi"], RUNTIME),
    (["record", "--out", "/dev/null/v.mp4"], RUNTIME),
    (["record", "--policy", "nonsense"], RUNTIME),
    (["record", "--max-steps", "0"], USAGE),
    (["record", "--env", "NoSuch-v0"], USAGE),
    (["record", "--env-kwarg", "psi_deg=-1"], RUNTIME),
    # train (all refused before any training starts)
    (["train", "--algo", "dqn"], USAGE),
    (["train", "--timesteps", "0"], USAGE),
    (["train", "--n-envs", "0"], USAGE),
    (["train", "--seed", "20000"], RUNTIME),
    (["train", "--env", "NoSuch-v0"], USAGE),
    (["train", "--config", "missing.yaml"], RUNTIME),
    (["train", "--config", "bad.yaml"], RUNTIME),
    (["train", "--config", "list.yaml"], RUNTIME),
    (["train", "--config", "unknown.yaml"], RUNTIME),
    (["train", "--config", "badenv.yaml"], RUNTIME),
    (["train", "--resume", "missing.zip"], RUNTIME),
    (["train", "--resume", "corrupt.zip"], RUNTIME),
    (["train", "--out", "/dev/null/runs"], RUNTIME),
    (["train", "--out", "afile"], RUNTIME),
    # results
    (["results", "--episodes", "0"], USAGE),
    (["results", "--json", "/dev/null/r.json"], RUNTIME),
]

FIXTURES = {
    "afile": "a plain file\n",
    "corrupt.zip": "PK\x03\x04 this is not a zip archive",
    "corrupt.agent.zip": "not a zip either",
    "bad.yaml": "scale: [1, 2\nresidual: {",
    "list.yaml": "- 1\n- 2\n",
    "unknown.yaml": "learning_rate_typo: 0.1\n",
    "badenv.yaml": "env_kwargs: {psi_deg: -5}\n",
}


def _workdir(tmp_path: Path) -> Path:
    for name, text in FIXTURES.items():
        (tmp_path / name).write_text(text)
    (tmp_path / "empty.zip").write_bytes(b"PK\x05\x06" + b"\0" * 18)  # an empty, valid zip
    return tmp_path


def _listing(d: Path) -> dict[str, int]:
    return {str(p.relative_to(d)): p.stat().st_size for p in sorted(d.rglob("*"))}


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env.pop("OCTSCAN_DEBUG", None)
    return env


def _run(argv: list[str], cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "agents.cli", *argv],
        cwd=cwd,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_at_least_40_bad_command_lines() -> None:
    assert len(BAD) >= 40
    assert len({tuple(a) for a, _ in BAD}) == len(BAD)


def _ids(cases: list[tuple[list[str], int]]) -> list[str]:
    return [" ".join(a) or "<none>" for a, _ in cases]


def _check_subprocess(tmp_path: Path, argv: list[str], status: int) -> None:
    work = _workdir(tmp_path)
    before = _listing(work)
    res = _run(argv, work)
    out = res.stdout + res.stderr
    assert "Traceback" not in out, out
    assert res.returncode == status, out
    errors = [line for line in res.stderr.splitlines() if line.startswith("octscan: error:")]
    assert len(errors) == 1, res.stderr
    assert _listing(work) == before, "files left behind"


# every 8th case as a real process in the default suite; all of them with -m slow (each process
# imports the package: seconds on a loaded machine)
QUICK = BAD[::8]


@pytest.mark.parametrize(("argv", "status"), QUICK, ids=_ids(QUICK))
def test_bad_command_line_process(tmp_path: Path, argv: list[str], status: int) -> None:
    _check_subprocess(tmp_path, argv, status)


@pytest.mark.slow
@pytest.mark.parametrize(("argv", "status"), BAD, ids=_ids(BAD))
def test_bad_command_line_process_all(tmp_path: Path, argv: list[str], status: int) -> None:
    _check_subprocess(tmp_path, argv, status)


@pytest.mark.parametrize(("argv", "status"), BAD, ids=_ids(BAD))
def test_bad_command_line_in_process(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    argv: list[str],
    status: int,
) -> None:
    """The same list through :func:`agents.cli.main` (fast): a SystemExit, never another error."""
    from agents.cli import main

    work = _workdir(tmp_path)
    monkeypatch.chdir(work)
    before = _listing(work)
    with pytest.raises(SystemExit) as exc:
        main(argv)
    code = exc.value.code
    err = capsys.readouterr().err
    if isinstance(code, str):  # printed by the interpreter at exit, status 1
        err, code = err + code + "\n", 1
    assert code == status, err
    assert len([x for x in err.splitlines() if x.startswith("octscan: error:")]) == 1, err
    assert _listing(work) == before, "files left behind"


def test_failed_training_leaves_nothing(tmp_path: Path) -> None:
    """SB3 rejects the hyper-parameters after train() made its run folders: they are removed."""
    work = _workdir(tmp_path)
    (work / "sb3.yaml").write_text("algo_kwargs: {no_such_sb3_option: 1}\n")
    before = _listing(work)
    res = _run(["train", "--config", "sb3.yaml", "--timesteps", "10", "--out", "runs"], work)
    assert res.returncode == RUNTIME and "Traceback" not in res.stderr, res.stderr
    assert "no_such_sb3_option" in res.stderr
    assert _listing(work) == before


def test_a_closed_pipe_is_quiet_and_141(tmp_path: Path) -> None:
    """`octscan models | head -0`: the reader is gone before the first line; no error line."""
    read_end, write_end = os.pipe()
    os.close(read_end)  # writes now fail with EPIPE (Python ignores SIGPIPE: BrokenPipeError)
    proc = subprocess.run(
        [sys.executable, "-m", "agents.cli", "models"],
        cwd=_workdir(tmp_path),
        env=_env(),
        stdout=write_end,
        stderr=subprocess.PIPE,
        text=True,
        timeout=120,
    )
    os.close(write_end)
    assert proc.returncode == 141, proc.stderr
    assert proc.stderr == ""


def test_sigint_is_one_line_and_130(tmp_path: Path, child_sigint: Callable[[], None]) -> None:
    work = _workdir(tmp_path)
    proc = subprocess.Popen(
        [sys.executable, "-m", "agents.cli", "evaluate", "--episodes", "1000", "--json", "e.json"],
        cwd=work,
        env=_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=child_sigint,
    )
    time.sleep(8.0)  # imports done, episodes running
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    assert "Traceback" not in out + err
    assert err.strip().splitlines()[-1] == "octscan: interrupted"
    assert not (work / "e.json").exists()
    assert not [p for p in work.iterdir() if p.name.startswith(".e.json")]


@pytest.mark.slow
def test_sigint_during_training_is_one_line_and_130(
    tmp_path: Path, child_sigint: Callable[[], None]
) -> None:
    """Tiny settings; whatever train saves on the way out, the CLI prints one line, exits 130."""
    work = _workdir(tmp_path)
    (work / "tiny.yaml").write_text(
        "n_eval_episodes: 1\neval_freq: 100000\ncheckpoint_freq: 100000\n"
        "algo_kwargs: {learning_starts: 50, batch_size: 32, buffer_size: 2000}\n"
    )
    argv = ["train", "--config", "tiny.yaml", "--timesteps", "100000", "--no-progress-bar"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "agents.cli", *argv],
        cwd=work,
        env=_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=child_sigint,
    )
    time.sleep(40.0)  # imports and a few hundred training steps
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in out + err
    assert err.strip().splitlines()[-1].startswith("octscan: ")
