"""Bad input the fuzzing of the command line found: each is one accurate ``octscan: error:`` line
(exit 1, or 2 for argparse usage errors), found before any work, with no file left behind."""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from cli_helpers import USAGE, fails, listing

from agents.cli import build_parser, main


def _fails_cleanly(argv: list[str], d: Path, capsys: pytest.CaptureFixture[str], **kw: Any) -> str:
    before = listing(d)
    line = fails(argv, capsys, **kw)
    assert listing(d) == before, "files left behind"
    return line


# ----------------------------------------------------------------------------- 1: dataset policies
def test_dataset_refuses_a_policy_on_an_env_it_does_not_fit(
    work: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The same checks as evaluate: inverse backlash needs the backlash robot, an agent its own
    env id (not a puzzling error of its base policy), the fused estimator model sensing."""
    base = ["dataset", "--name", "tt/bb-v0", "--episodes", "1"]
    line = _fails_cleanly(
        [*base, "--policy", "qp-inverse-backlash", "--env", "OCTScan-v0"], work, capsys
    )
    assert "compensates tendon backlash" in line and "OCTScanBacklash-v0" in line
    argv = [*base, "--policy", "residual_sac", "--env", "OCTScanVision-v0"]
    line = _fails_cleanly(argv, work, capsys)
    assert "was trained on OCTScanBacklash-v0, not OCTScanVision-v0" in line
    assert "--force" in line
    for cmd in (base, ["evaluate", "--episodes", "1"]):
        argv = [*cmd, "--policy", "qp-play-estimator-fused", "--env", "OCTScanBacklashVision-v0"]
        assert "model sensing" in _fails_cleanly(argv, work, capsys)
    assert not (tmp_path / "datasets" / "tt").exists()


# ----------------------------------------------------------------------------- 2: policy files
def _zip(path: Path, members: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return path


def test_dataset_has_trust_pickle_and_the_refusal_names_it(
    work: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sb3 = _zip(work / "sb3.zip", {"data": b"{}", "policy.pth": b"x"})
    args = build_parser().parse_args(["dataset", "--name", "a/b-v0", "--trust-pickle"])
    assert args.trust_pickle is True
    line = _fails_cleanly(["dataset", "--name", "tt/p-v0", "--policy", str(sb3)], work, capsys)
    assert "plain SB3 zip" in line and "--trust-pickle" in line


@pytest.mark.parametrize("command", ["evaluate", "dataset"])
def test_a_zip_that_is_no_model_is_not_called_an_sb3_zip(
    work: Path, command: str, capsys: pytest.CaptureFixture[str]
) -> None:
    _zip(work / "notagent.zip", {"hello.txt": b"hi"})
    _zip(work / "empty.zip", {})
    _zip(work / "dataonly.zip", {"data": b"{}"})
    for name in ("notagent.zip", "empty.zip", "dataonly.zip"):
        argv = [command, "--policy", name, "--episodes", "1"]
        if command == "dataset":
            argv += ["--name", "tt/n-v0"]
        line = _fails_cleanly(argv, work, capsys)
        assert "neither an .agent.zip archive nor an SB3 model zip" in line, line
        assert "--trust-pickle" not in line


def test_a_policy_directory_is_called_a_directory(
    work: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (work / "adir").mkdir()
    for policy in ("adir", "adir/", str(work / "adir")):
        line = _fails_cleanly(["evaluate", "--policy", policy, "--episodes", "1"], work, capsys)
        assert "is a directory" in line and "does not exist" not in line


# ----------------------------------------------------------------------------- 3: NaN in JSON
def _strict(text: str) -> Any:
    def refuse(const: str) -> None:
        raise AssertionError(f"{const} is not JSON")

    return json.loads(text, parse_constant=refuse)


def test_write_json_writes_null_for_non_finite(work: Path) -> None:
    from agents.cli.common import write_json

    data = {"a": math.nan, "b": [math.inf, -math.inf, 1.5], "c": np.float32("nan"), "d": 3}
    write_json({"x": data, "t": (np.float64(2.0), True)}, "out.json")
    got = _strict((work / "out.json").read_text())
    assert got == {"x": {"a": None, "b": [None, None, 1.5], "c": None, "d": 3}, "t": [2.0, True]}


def test_evaluate_json_is_strict_and_the_summary_counts_episodes(
    work: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Random episodes often end before tracking starts: null in JSON, "n of N" when printed."""
    argv = ["evaluate", "--policy", "random", "--episodes", "3", "--json", "rnd.json"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    res = _strict((work / "rnd.json").read_text())
    n = res["metrics"]["image_px"]["n"]
    rows = res["per_episode"]
    assert n == sum(r["image_px"]["avg"] is not None for r in rows)
    if n < 3:
        assert f"over {n} of 3 episodes" in out or "no tracking steps" in out, out
    assert "+- 0.000 (95% CI" not in out or n > 1


def test_tracking_stats_say_how_many_episodes() -> None:
    from agents.cli.policies import _tracking_stats

    m = {"avg": 1.0, "max": 2.0, "ci95": 0.0}
    assert "over 1 of 3 episodes" in _tracking_stats({**m, "n": 1}, 3)
    assert "CI" in _tracking_stats({**m, "n": 1}, 3) and "+-" not in _tracking_stats(
        {**m, "n": 1}, 3
    )
    assert "+- 0.000 (95% CI over 2 of 3 episodes)" in _tracking_stats({**m, "n": 2}, 3)
    assert "(95% CI over 3 episodes)" in _tracking_stats({**m, "n": 3}, 3)
    nan = {"avg": math.nan, "max": math.nan, "ci95": 0.0, "n": 0}
    assert "no tracking steps" in _tracking_stats(nan, 3)


# ----------------------------------------------------------------------------- 4: ignored flags
@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["figure", "--kind", "fig6", "--schedule", "gated"], "drop --schedule"),
        (["figure", "--kind", "fig6", "--env-kwarg", "schedule=gated"], "drop --env-kwarg"),
        (["figure", "--env-kwarg", "schedule=gated", "--schedule", "timed"], "conflict"),
        (["figure", "--env-kwarg", "psi_deg=33", "--psi", "0"], "conflict"),
        (["figure", "--kind", "fig6", "--env-kwarg", "psi_deg=33", "--psi", "0"], "conflict"),
        (["bench", "--vector-plot", "vp.png"], "--vector-plot needs --vector"),
        (
            ["perception", "--env", "OCTScanBacklashVision-v0", "--surface", "cylinder", "--fig5"],
            "plane surface only",
        ),
        (["benchmark", "--policy", "qp", "--tasks", ""], "empty task"),
        (["benchmark", "--policy", "qp", "--tasks", "ideal,"], "empty task"),
        (
            [
                "evaluate",
                "--episodes",
                "1",
                "--env-kwarg",
                "psi_deg=10",
                "--env-kwarg",
                "psi_deg=20",
            ],
            "psi_deg given twice",
        ),
    ],
    ids=lambda v: " ".join(v) if isinstance(v, list) else None,
)
def test_flags_that_would_be_ignored_are_refused(
    work: Path, argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    # an output file the refused run must not write (perception's --fig5 PNG ends its argv)
    argv = [*argv, *{"figure": ["--out", "f.png"], "perception": ["p.png"]}.get(argv[0], [])]
    assert needle in _fails_cleanly(argv, work, capsys)


def test_figure_accepts_agreeing_values() -> None:
    from agents.cli.paper import figure_kwargs

    p = build_parser()
    args = p.parse_args(["figure", "--schedule", "gated", "--env-kwarg", "schedule=gated"])
    assert figure_kwargs(args)["schedule"] == "gated"
    args = p.parse_args(["figure", "--env-kwarg", "psi_deg=33"])  # no --psi: the kwarg counts
    assert figure_kwargs(args)["psi_deg"] == 33
    args = p.parse_args(["figure", "--kind", "fig6", "--psi", "33", "--env-kwarg", "psi_deg=33"])
    assert figure_kwargs(args)["psi_deg"] == 33


# ----------------------------------------------------------------------------- 5: record
def test_record_bounds_fps(work: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for fps in ("100000", "241", "0"):
        line = _fails_cleanly(["record", "--fps", fps], work, capsys, status=USAGE)
        assert "--fps" in line
    assert build_parser().parse_args(["record", "--fps", "240"]).fps == 240


@pytest.mark.parametrize("out", ["rdir.mp4/", "sub/rdir.mp4/"])
def test_record_refuses_an_output_path_ending_in_a_separator(
    work: Path, out: str, capsys: pytest.CaptureFixture[str]
) -> None:
    line = _fails_cleanly(["record", "--out", out, "--max-steps", "2"], work, capsys)
    assert "ends with a path separator" in line


@pytest.mark.parametrize("psi", ["400", "-1", "360"])
def test_figure_psi_out_of_range_names_the_flag(
    psi: str, work: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The range of PerceptionConfig.psi_deg, said of the flag the user typed."""
    line = fails(["figure", "--psi", psi], capsys, status=USAGE)
    assert "argument --psi: must be in [0, 360) deg" in line
    assert listing(work) == {}


def test_figure_checks_its_default_output_before_the_episode(
    work: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (work / "figures").write_text("a file where the default figures/ directory goes")
    line = fails(["figure"], capsys)
    assert "--out" in line and "figures" in line
    assert listing(work) == {"figures": 48}
