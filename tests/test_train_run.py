"""Training as users run it: defaults, resumes that never truncate, failures that leave nothing,
Ctrl-C that saves a checkpoint, replay buffers only of the checkpoint's own step count."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

TINY = textwrap.dedent(
    """\
    policy_kwargs:
      net_arch: [16, 16]
    eval_freq: 100
    n_eval_episodes: 1
    checkpoint_freq: 100000
    env_kwargs:
      config:
        path:
          n_samples: 10
    algo_kwargs:
      learning_starts: 50
      batch_size: 32
    """
)


@pytest.fixture
def tiny(tmp_path: Path) -> Path:
    p = tmp_path / "tiny.yaml"
    p.write_text(TINY)
    return p


def _files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def test_cli_train_with_defaults_and_progress_bar(tmp_path: Path) -> None:
    """`octscan train` as a user types it (default algo/config, progress bar on), 300 steps."""
    out = tmp_path / "runs"
    code = "from agents.cli import main; raise SystemExit(main())"
    r = subprocess.run(
        [sys.executable, "-c", code, "train", "--timesteps", "300", "--out", str(out)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert "Traceback" not in r.stderr
    name = "residual_sac_octscanbacklash"
    assert (out / f"{name}.agent.zip").is_file()
    meta = json.loads((out / f"{name}.json").read_text())
    assert meta["timesteps"] >= 300
    # the end state is resumable with the defaults (checkpoint_freq 10000 > 300 steps)
    ckpts = sorted((out / f"{name}_run" / "checkpoints").glob("*_steps.zip"))
    assert ckpts and (out / f"{name}_run" / "checkpoints").glob("*replay_buffer*.pkl")


def test_resume_appends_a_new_run_and_keeps_old_logs(tmp_path: Path, tiny: Path) -> None:
    from agents.train import train

    out = tmp_path / "out"
    train("sac", timesteps=200, seed=1, config_path=tiny, out_dir=out, progress_bar=False)
    run1 = out / "residual_sac_octscanbacklash_run"
    monitor1 = sorted((run1 / "monitor").glob("*.csv"))
    before = {p: p.read_bytes() for p in monitor1}
    evals1 = (run1 / "eval" / "evaluations.npz").read_bytes()
    ckpt = sorted((run1 / "checkpoints").glob("*_steps.zip"))[-1]
    train(
        "sac",
        timesteps=400,
        seed=1,
        config_path=tiny,
        out_dir=out,
        resume=ckpt,
        progress_bar=False,
        trust_pickle=True,  # our own checkpoint
    )
    assert (out / "residual_sac_octscanbacklash_run2" / "monitor").is_dir()
    assert all(p.read_bytes() == b for p, b in before.items()), "resume truncated old logs"
    assert (run1 / "eval" / "evaluations.npz").read_bytes() == evals1
    meta = json.loads((out / "residual_sac_octscanbacklash.json").read_text())
    assert meta["timesteps"] >= 400 and meta["resumed_from"] == str(ckpt)


def test_replay_buffer_only_of_the_same_step_count(tmp_path: Path) -> None:
    from agents.train import replay_buffer_for

    d = tmp_path
    (d / "m_200_steps.zip").write_bytes(b"x")
    (d / "m_replay_buffer_100_steps.pkl").write_bytes(b"x")
    assert replay_buffer_for(d / "m_200_steps.zip") is None
    (d / "m_replay_buffer_200_steps.pkl").write_bytes(b"x")
    assert replay_buffer_for(d / "m_200_steps.zip") == d / "m_replay_buffer_200_steps.pkl"
    with pytest.raises(FileNotFoundError):
        replay_buffer_for(d / "m_200_steps.zip", d / "other.pkl")


def test_failed_run_leaves_nothing(
    tmp_path: Path, tiny: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from agents import train_run
    from agents.train import train

    def boom(self: object, timesteps: int) -> float:
        raise RuntimeError("simulated failure")

    monkeypatch.setattr(train_run.TrainRun, "learn", boom)
    out = tmp_path / "fresh"
    with pytest.raises(RuntimeError, match="simulated"):
        train("sac", timesteps=100, config_path=tiny, out_dir=out, progress_bar=False)
    assert not out.exists()
    keep = tmp_path / "kept"
    keep.mkdir()
    (keep / "mine.txt").write_text("user file")
    with pytest.raises(RuntimeError):
        train("sac", timesteps=100, config_path=tiny, out_dir=keep, progress_bar=False)
    assert _files(keep) == {"mine.txt"}


def test_bad_config_fails_before_any_file(tmp_path: Path) -> None:
    from agents.train import train

    bad = tmp_path / "bad.yaml"
    bad.write_text("algo_kwargs:\n  learning_rat: 0.1\n")
    with pytest.raises(ValueError, match="learning_rat"):
        train("sac", timesteps=100, config_path=bad, out_dir=tmp_path / "o")
    bad.write_text("env_kwargs:\n  config:\n    task:\n      schedul: timed\n")
    with pytest.raises(ValueError, match="schedul"):
        train("sac", timesteps=100, config_path=bad, out_dir=tmp_path / "o")
    bad.write_text("scale: [1, 2\n")
    with pytest.raises(ValueError, match="YAML"):
        train("sac", timesteps=100, config_path=bad, out_dir=tmp_path / "o")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_sigint_saves_a_resumable_checkpoint(
    tmp_path: Path, tiny: Path, child_sigint: Callable[[], None], signum: int
) -> None:
    """Ctrl-C, or a SIGTERM (`kill`, a job scheduler), saves a checkpoint that loads."""
    script = textwrap.dedent(
        f"""
        import sys
        from agents.train import train, TrainingInterrupted
        try:
            train("sac", timesteps=10**6, config_path={str(tiny)!r}, out_dir={str(tmp_path / "o")!r},
                  progress_bar=False)
        except TrainingInterrupted as e:
            print(e.checkpoint)
            sys.exit(130)
        """
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", script],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=child_sigint,
    )
    monitor = tmp_path / "o" / "residual_sac_octscanbacklash_run" / "monitor"
    deadline = time.time() + 300

    def episodes_logged() -> int:  # Monitor rows: learning has started
        return sum(max(0, len(f.read_text().splitlines()) - 2) for f in monitor.glob("*.csv"))

    while time.time() < deadline and episodes_logged() < 2:
        time.sleep(0.5)
    proc.send_signal(signum)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err[-2000:]
    ckpt = Path(out.strip().splitlines()[-1])
    assert ckpt.is_file() and ckpt.with_name(ckpt.stem + ".agent.zip").is_file()
    import gymnasium as gym

    from agents.residual import load_policy

    env = gym.make("OCTScanBacklash-v0", config={"path": {"n_samples": 10}})
    pol = load_policy(ckpt.with_name(ckpt.stem + ".agent.zip"), env)
    obs, _ = env.reset(seed=10_000)
    assert np.all(np.isfinite(pol.predict(obs)[0]))


def test_an_error_mid_run_keeps_a_resumable_checkpoint(
    tmp_path: Path, tiny: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An env error after learning started (a training run hit a scene-draw bug 17 min in)
    keeps the run folder with a checkpoint, and says where it is."""
    from agents.train import TrainingFailed, train
    from octscan_env.envs.octscan import OCTScanEnv

    calls = {"n": 0}
    step = OCTScanEnv.step

    def failing_step(self, action):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        if calls["n"] > 150:
            raise RuntimeError("simulated env failure")
        return step(self, action)

    monkeypatch.setattr(OCTScanEnv, "step", failing_step)
    with pytest.raises(TrainingFailed, match="simulated env failure") as info:
        train("sac", timesteps=10_000, config_path=tiny, out_dir=tmp_path / "o", progress_bar=False)
    ckpt = info.value.checkpoint
    assert ckpt.is_file() and ckpt.with_name(ckpt.stem + ".agent.zip").is_file()
    assert "--resume" in str(info.value) and isinstance(info.value.error, RuntimeError)


def test_bench_train_times_configs_in_turn(tiny: Path, tmp_path: Path) -> None:
    """benchmarks/bench_train.py: per-config cost per env step, relative to the first config,
    with Pendulum-v1 beside it; a flat-feature config runs through the same TrainRun."""
    flat = tmp_path / "flat.yaml"
    flat.write_text("flat_features: true\n" + TINY)
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_train.py"
    args = ["--config", str(tiny), str(flat), "--steps", "40", "--runs", "1", "--json"]
    out = subprocess.run(
        [sys.executable, str(script), *args], capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout.strip().splitlines()[-1])
    a, b = res["configs"]
    assert a["config"] == str(tiny) and b["config"] == str(flat)
    assert a["relative_cost"] == 1.0 and b["relative_cost"] > 0
    for r in (a, b):
        assert r["ms_per_env_step"] > 0 and r["pendulum_steps_per_s"] > 1000
        # the projection is from the unrounded cost: equal to within the rounding of both
        assert abs(r["projected_wall_s"] - r["ms_per_env_step"] * 1e-3 * 250_000) <= 1.0
    bad = subprocess.run(
        [sys.executable, str(script), "--steps", "0"], capture_output=True, text=True, timeout=60
    )
    assert bad.returncode == 2 and "must be >= 1" in bad.stderr
