"""Table I and evaluate: the paper's psi = 0 row reproduced, JSON schemas, CLI input checks."""

from __future__ import annotations

import json

import pytest

from agents.cli import main
from baselines.table1 import PAPER_TABLE1, table1


def test_table1_no_error_row_at_or_below_paper() -> None:
    res = table1(episodes=5, psis=(0,), progress=False)
    row = res["rows"][0]
    for k, (avg, mx) in PAPER_TABLE1[0].items():
        # the paper prints two decimals: compare at that precision
        assert round(row[k]["avg"], 2) <= avg, (k, row[k])
        assert round(row[k]["max_all"], 2) <= mx, (k, row[k])
    assert row["coverage"] == 1.0


@pytest.mark.slow
@pytest.mark.parametrize(
    "psi",
    [
        33,
        62,
        pytest.param(
            84,
            marks=pytest.mark.xfail(
                strict=True,
                reason="the known Table I miss (README): 3D 0.872 mm avg (bar 0.870) and 4.06 mm "
                "max (bar 3.99) at psi = 84",
            ),
        ),
    ],
)
def test_table1_disturbed_rows_within_1_5x_of_paper(psi: int) -> None:
    (row,) = table1(episodes=10, psis=(psi,), progress=False)["rows"]
    for k, (avg, mx) in PAPER_TABLE1[psi].items():
        assert row[k]["avg"] <= 1.5 * avg, (psi, k, row[k])
        assert row[k]["max"] <= 1.5 * mx, (psi, k, row[k])


def test_table1_cli_json_schema(tmp_path, capsys) -> None:
    out = tmp_path / "t1.json"
    assert main(["table1", "--episodes", "1", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["convention"] == "full"
    assert [r["psi_deg"] for r in data["rows"]] == [0, 33, 62, 84]
    for r in data["rows"]:
        for k in ("orientation", "image_px", "depth_mm", "position_mm"):
            assert set(r[k]) >= {"avg", "max"}
        assert 0.0 <= r["coverage"] <= 1.0
    assert "paper" in capsys.readouterr().out


def test_evaluate_cli_json_schema(tmp_path) -> None:
    out = tmp_path / "ev.json"
    assert (
        main(
            [
                "evaluate",
                "--env",
                "OCTScan-v0",
                "--policy",
                "qp",
                "--episodes",
                "2",
                "--seed",
                "3",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    data = json.loads(out.read_text())
    assert data["env_id"] == "OCTScan-v0" and data["policy"] == "qp" and data["episodes"] == 2
    m = data["metrics"]
    for k in ("image_px", "orientation", "depth_mm", "position_mm"):
        assert set(m[k]) >= {"avg", "max"}
    assert "avg" in m["coverage"] and 0.0 <= m["success_rate"] <= 1.0
    assert len(data["per_episode"]) == 2 and data["per_episode"][0]["seed"] == 3


def test_evaluate_is_deterministic(tmp_path) -> None:
    outs = []
    for i in range(2):
        p = tmp_path / f"r{i}.json"
        main(["evaluate", "--policy", "random", "--episodes", "2", "--seed", "5", "--json", str(p)])
        outs.append(json.loads(p.read_text())["metrics"])
    assert outs[0] == outs[1]


@pytest.mark.parametrize(
    "argv",
    [
        ["table1", "--episodes", "0"],
        ["evaluate", "--policy", "nonsense"],
        ["evaluate", "--env", "NoSuchEnv-v0"],
        ["evaluate", "--policy", "missing_model.zip"],
        ["table1", "--convention", "quarter"],
    ],
)
def test_cli_bad_input(argv: list[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code != 0


def test_figure_cli(tmp_path) -> None:
    out = tmp_path / "fig4.png"
    assert main(["figure", "--out", str(out)]) == 0
    assert out.stat().st_size > 10_000


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"psis": "84"}, "psis must be a non-empty sequence"),
        ({"psis": ()}, "psis must be a non-empty sequence"),
        ({"psis": 5}, "psis must be a non-empty sequence"),
        ({"psis": ("84",)}, "psis must hold numbers"),
        ({"episodes": "2"}, "episodes must be an integer"),
        ({"episodes": 1.5}, "episodes must be an integer"),
        ({"seed": -1}, "seed must be >= 0"),
        ({"seed": None}, "seed must be an integer"),
    ],
)
def test_table1_refuses_bad_arguments(kwargs: dict, match: str) -> None:
    from octscan_env.errors import ConfigError

    with pytest.raises(ConfigError, match=match):
        table1(**{"episodes": 1, "psis": (0,), "progress": False, **kwargs})


def test_random_policy_follows_the_batch() -> None:
    import gymnasium as gym
    import numpy as np

    from baselines.rollout import RandomPolicy

    v = gym.make_vec("OCTScan-v0", num_envs=2, vectorization_mode="vector_entry_point")
    obs, _ = v.reset(seed=0)
    a, _ = RandomPolicy(v.single_action_space, seed=0).predict(obs)
    assert a.shape == (2, 5) and np.all(np.abs(a) <= v.single_action_space.high)
