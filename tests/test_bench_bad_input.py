"""Bad input to the benchmark scripts (benchmarks/*.py): one ``SCRIPT: error: ...`` line from
argparse (exit 2) before any work, no traceback, no NaN, no file left behind; and the ``--help``
texts of the ``octscan`` subcommands without doubled defaults."""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCHMARKS = ROOT / "benchmarks"

# (script, arguments ("{tmp}": an existing directory), the error message)
CASES = [
    ("bench_core.py", ["--runs", "0"], "argument --runs: must be an integer >= 1, got '0'"),
    ("bench_core.py", ["--steps", "0"], "argument --steps: must be an integer >= 1"),
    ("bench_scenes.py", ["--ids", "Foo-v0"], "argument --ids: unknown env 'Foo-v0'"),
    ("bench_scenes.py", ["--resets", "0"], "argument --resets: must be an integer >= 1"),
    ("bench_vision.py", ["--seed", "-1"], "argument --seed: a seed must be an integer"),
    ("bench_vision.py", ["--accuracy", "-1"], "argument --accuracy: must be an integer >= 0"),
    ("bench_servo.py", ["--steps", "0"], "argument --steps: must be an integer >= 1"),
    ("bench_servo.py", ["--repeats", "0"], "argument --repeats: must be an integer >= 1"),
    ("bench_vector.py", ["--runs", "0"], "argument --runs: must be an integer >= 1"),
    ("bench_vector.py", ["--random-ns", "0"], "argument --random-ns: must be an integer >= 1"),
    ("bench_vector.py", ["--json", "{tmp}"], "--json {tmp}: is a directory"),
    ("bench_vector.py", ["--plot", "{tmp}/plot.txt"], "the file name must end in .png"),
    ("vector_random.py", ["--n", "2", "--steps", "0"], "argument --steps: must be an integer"),
    ("vector_random.py", ["--n", "0"], "argument --n: must be an integer >= 1"),
    ("vector_random.py", ["--ids", "OCTScanVision-v0"], "argument --ids: invalid choice"),
    ("backlash_calibration.py", ["--episodes", "0"], "argument --episodes: must be an integer"),
    ("backlash_calibration.py", ["--episodes", "-3"], "must be an integer >= 1, got '-3'"),
    ("backlash_calibration.py", ["--latency", "2"], "argument --latency: invalid choice"),
    ("backlash_calibration.py", ["--pixel-noise", "-1"], "pixel_noise must be in [0, 100] px"),
    ("backlash_calibration.py", ["--scale", "nan"], "argument --scale: must be finite"),
    ("safety_sweep.py", ["--episodes", "0"], "argument --episodes: must be an integer >= 1"),
    ("safety_sweep.py", ["--jobs", "0"], "argument --jobs: must be an integer >= 1, got '0'"),
    ("safety_sweep.py", ["--jobs", "-3"], "argument --jobs: must be an integer >= 1"),
    ("safety_sweep.py", ["--out", "{tmp}"], "--out {tmp}: is a directory"),
    (
        "safety_sweep.py",
        ["--scenarios", "backlash", "--config", '{"surface": {"kind": "blob"}}'],
        "--config (scenario backlash): SurfaceConfig.kind must be",
    ),
    ("scene_sweep.py", ["--env", "Foo-v0"], "argument --env: unknown env 'Foo-v0'"),
    (
        "scene_sweep.py",
        ["--episodes", "0", "--fixed-episodes", "0"],
        "--episodes and --fixed-episodes are both 0: nothing to run",
    ),
    ("scene_sweep.py", ["--episodes", "-1"], "argument --episodes: must be an integer >= 0"),
    ("scene_sweep.py", ["--episodes", "1", "--out", "{tmp}"], "--out {tmp}: is a directory"),
    ("scene_sweep.py", ["--out", "{tmp}/"], "ends with a path separator"),
    ("error_budget.py", ["--episodes", "1", "--out", "{tmp}"], "--out {tmp}: is a directory"),
    ("error_budget.py", ["--episodes", "0"], "argument --episodes: must be an integer >= 1"),
    ("bench_train.py", ["--env", "Foo-v0"], "argument --env: unknown env 'Foo-v0'"),
    ("bench_train.py", ["--steps", "0"], "--timesteps must be >= 1"),
    ("bench_train.py", ["--runs", "-1"], "--timesteps must be >= 1"),
    (
        "bench_train.py",
        ["--config", "{tmp}/missing.yaml"],
        "--config: {tmp}/missing.yaml: cannot read the config",
    ),
    ("vector_ab.py", ["/nonexist", "/nonexist2"], "'/nonexist' is not a commit of the git"),
    ("vector_ab.py", ["HEAD", "HEAD", "--chunks", "0"], "argument --chunks: must be an integer"),
    ("ship_agent.py", ["x.agent.zip", "--name", "../../x"], "--name '../../x': a shipped name"),
    ("ship_agent.py", ["x.agent.zip", "--name", "a/b"], "--name 'a/b': a shipped name"),
    ("ship_agent.py", ["x.agent.zip", "--name", "residual_sac"], "is an alias of"),
    ("ship_agent.py", ["{tmp}/none.agent.zip", "--name", "x"], "no model file"),
    ("ship_agent.py", ["x.agent.zip", "--name", "x", "--seed", "3"], "seeds must be held out"),
    ("ship_agent.py", ["x.agent.zip", "--name", "x", "--episodes", "0"], "must be an integer"),
]


def _listing(d: Path) -> list[str]:
    return sorted(str(p.relative_to(d)) for p in d.rglob("*"))


@pytest.mark.parametrize(
    ("script", "args", "message"), CASES, ids=[f"{c[0]} {' '.join(c[1])}" for c in CASES]
)
def test_bad_input_is_one_error_line(
    script: str, args: list[str], message: str, tmp_path: Path
) -> None:
    """Every bad value is refused by argparse's ``error`` before any work (no output at all,
    nothing written), from any working directory."""
    out = tmp_path / "out"
    out.mkdir()
    cwd = tmp_path / "cwd"  # not the repository: nothing may depend on the working directory
    cwd.mkdir()
    argv = [a.replace("{tmp}", str(out)) for a in args]
    r = subprocess.run(
        [sys.executable, str(BENCHMARKS / script), *argv],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=cwd,
    )
    err_lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    assert err_lines[-1].startswith(f"{script}: error: "), r.stderr
    assert message.replace("{tmp}", str(out)) in err_lines[-1]
    assert r.stdout == ""
    assert _listing(out) == [] and _listing(cwd) == []


def _load(script: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(
        f"_bench_{Path(script).stem}", BENCHMARKS / script
    )
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_bench_train_default_config_does_not_depend_on_the_cwd(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """bench_train.py's default ``--config`` is the agents package's own YAML, not a path
    relative to the working directory."""
    monkeypatch.chdir(tmp_path)
    args = _load("bench_train.py").build_parser().parse_args([])
    (config,) = args.config
    assert Path(config).is_absolute() and Path(config).is_file()
    assert Path(config) == ROOT / "agents" / "configs" / "residual_sac_play.yaml"


def test_ship_agent_names() -> None:
    """ship_agent.py --name: a file stem of its own in agents/models, never a path."""
    check = _load("ship_agent.py").check_name
    check("residual_sac_backlash_v2")
    for bad in ("../../x", "a/b", "a\\b", ".hidden", "x.agent", "", "-x", "residual_sac"):
        with pytest.raises(ValueError, match="--name"):
            check(bad)


def test_library_benchmarks_refuse_empty_runs() -> None:
    """The library functions behind the scripts check their sizes before any measurement
    (zero runs gave a table of NaN and invalid JSON)."""
    from baselines.bench import bench_core
    from baselines.bench_vector import bench_vector

    with pytest.raises(ValueError, match="runs and steps must be >= 1"):
        bench_core(runs=0, progress=False)
    with pytest.raises(ValueError, match="runs and steps must be >= 1"):
        bench_core(steps=0, progress=False)
    with pytest.raises(ValueError, match="solvers"):
        bench_core(solvers=(), progress=False)
    with pytest.raises(ValueError, match="runs must be >= 1"):
        bench_vector(runs=0)
    with pytest.raises(ValueError, match="numbers of envs >= 1"):
        bench_vector(random_ns=(0,))
    with pytest.raises(ValueError, match="at least one"):
        bench_vector(random_ns=(), servo_ns=())


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    from agents.cli import build_parser

    p = build_parser()
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


# the subcommands of agents/cli/paper.py, policies.py and record.py
COMMANDS = ("table1", "evaluate", "models", "record", "figure", "bench", "perception", "results")


@pytest.mark.parametrize("command", COMMANDS)
def test_help_has_a_description_and_no_doubled_default(command: str) -> None:
    """``octscan COMMAND --help``: a description line under the usage, and no option help that
    states its default while the formatter appends ``(default: ...)`` too."""
    parser = _subparsers()[command]
    assert parser.description, f"octscan {command} --help has no description"
    text = parser.format_help()
    assert f"\n\n{parser.description.splitlines()[0][:30]}" in text
    for action in parser._actions:
        h = action.help or ""
        if h is argparse.SUPPRESS or "%(default)" in h:
            continue
        assert "default" not in h.lower(), (command, action.option_strings, h)
