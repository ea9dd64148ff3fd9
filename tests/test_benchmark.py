"""Demonstration datasets (Minari), behaviour cloning and the benchmark suite."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agents.benchmark import (
    BENCHMARK_SEEDS,
    SEED_SPAN,
    TASKS,
    Task,
    check_seed_plan,
    get_tasks,
    not_applicable,
)
from agents.cli import main

minari = pytest.importorskip("minari")
pytest.importorskip("stable_baselines3")


@pytest.fixture
def minari_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    path = tmp_path / "datasets"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(path))
    return path


@pytest.fixture
def qp_dataset(minari_path: Path) -> str:
    name = "octscan/test-qp-v0"
    argv = ["dataset", "--env", "OCTScanBacklash-v0", "--policy", "qp", "--episodes", "2"]
    assert main([*argv, "--name", name]) == 0
    return name


def test_dataset_round_trip(qp_dataset: str, minari_path: Path) -> None:
    import gymnasium as gym

    from agents.dataset import DEMO_SEED, ERROR_KEYS
    from baselines.rollout import run_episode
    from baselines.servo import QPVisualServo

    assert (minari_path / "octscan" / "test-qp-v0").is_dir()  # honours MINARI_DATASETS_PATH
    ds = minari.load_dataset(qp_dataset)
    assert ds.total_episodes == 2
    env = gym.make("OCTScanBacklash-v0")
    pol = QPVisualServo.from_env(env)
    for i, ep in enumerate(ds.iterate_episodes()):
        rec = run_episode(env, pol, DEMO_SEED + i)  # same seed, same deterministic servo
        t = len(ep.actions)
        assert t == rec.steps == len(ep.rewards) == len(ep.terminations) == len(ep.truncations)
        assert set(ep.observations) == set(env.observation_space.spaces)
        assert all(len(v) == t + 1 for v in ep.observations.values())
        assert bool(ep.terminations[-1] or ep.truncations[-1])
        assert set(ep.infos) == set(ERROR_KEYS)
        img = np.asarray(ep.infos["image_px"], dtype=float)  # (t + 1,): NaN at reset
        assert img.shape == (t + 1,)
        assert np.isnan(img[0])
        np.testing.assert_allclose(img[1:], rec.errors["image_px"])
        np.testing.assert_allclose(np.sum(ep.rewards), rec.reward, rtol=1e-6)


def test_dataset_refuses_held_out_seeds(minari_path: Path) -> None:
    from agents.dataset import check_demo_seeds

    for seed in (8_999, 10_000, 20_000):
        with pytest.raises(ValueError, match="training range"):
            check_demo_seeds(seed, 2)
    with pytest.raises(SystemExit, match="training range"):
        main(["dataset", "--episodes", "1", "--seed", "20000", "--name", "octscan/x-v0"])


@pytest.fixture
def no_rollout(monkeypatch: pytest.MonkeyPatch) -> None:
    """Fail the test if ``octscan dataset`` rolls out an episode."""
    import agents.dataset

    def fail(*args: object, **kwargs: object) -> None:
        raise AssertionError("an episode was rolled out before the id was checked")

    monkeypatch.setattr(agents.dataset, "run_episode", fail)


@pytest.mark.usefixtures("no_rollout")
@pytest.mark.parametrize("name", ["bad", "t/x-v0", "octscan/name-vx", "octscan/na me-v0"])
def test_dataset_refuses_a_bad_id_before_collecting(name: str, minari_path: Path) -> None:
    with pytest.raises(SystemExit, match="not a Minari dataset id"):
        main(["dataset", "--episodes", "1", "--name", name])


def test_dataset_refuses_an_existing_id_before_collecting(
    qp_dataset: str, no_rollout: None
) -> None:
    # (no_rollout after qp_dataset: pytest sets fixtures up in the order they are requested)
    with pytest.raises(SystemExit, match="already exists"):
        main(["dataset", "--episodes", "1", "--name", qp_dataset])


def test_bc_of_a_missing_dataset_says_how_to_write_it(minari_path: Path) -> None:
    with pytest.raises(SystemExit, match=r"no local Minari dataset.*octscan dataset"):
        main(["bc", "--dataset", "octscan/nowhere-v0"])


def test_bc_produces_loadable_agent(qp_dataset: str, tmp_path: Path) -> None:
    import gymnasium as gym

    from agents.agent_file import read_metadata
    from agents.residual import load_policy
    from baselines.rollout import run_episode

    out = tmp_path / "bc"
    assert main(["bc", "--dataset", qp_dataset, "--out", str(out), "--epochs", "2"]) == 0
    (path,) = out.glob("*.agent.zip")
    meta = read_metadata(path)
    assert meta["algo"] == "bc" and meta["policy_algo"] == "ppo"
    assert meta["env_id"] == "OCTScanBacklash-v0" and meta["residual"] is False
    assert meta["dataset"] == qp_dataset and meta["samples"] > 0
    assert np.isfinite(meta["final_mse"])
    env = gym.make("OCTScanBacklash-v0")
    rec = run_episode(env, load_policy(path, env), seed=21_000, max_steps=5)
    assert rec.steps == 5


def test_seed_plan_disjoint_from_training_and_evaluation() -> None:
    from agents.dataset import DEMO_SEED
    from agents.train import HELD_OUT_SEED, TRAIN_SEEDS, VALID_SEEDS

    check_seed_plan()
    evaluation = (HELD_OUT_SEED, 20_000)  # octscan evaluate / results
    assert TRAIN_SEEDS[1] <= VALID_SEEDS[0] and VALID_SEEDS[1] <= HELD_OUT_SEED
    assert BENCHMARK_SEEDS[0] >= evaluation[1]
    spans = [set(range(t.seed, t.seed + SEED_SPAN)) for t in TASKS]
    assert sum(len(s) for s in spans) == len(set().union(*spans))  # pairwise disjoint
    for s in spans:
        assert min(s) >= HELD_OUT_SEED and min(s) >= evaluation[1]
    assert TRAIN_SEEDS[0] <= DEMO_SEED < TRAIN_SEEDS[1]
    with pytest.raises(ValueError, match="overlap"):
        check_seed_plan((*TASKS, Task("x", "OCTScan-v0", TASKS[0].seed + 1, 1)))
    with pytest.raises(ValueError, match="must lie"):
        check_seed_plan((Task("x", "OCTScan-v0", 10_000, 1),))
    with pytest.raises(ValueError, match="episodes"):
        TASKS[0].seeds(SEED_SPAN + 1)


def test_suite_names_and_applicability() -> None:
    names = [t.name for t in get_tasks()]
    assert names[:4] == ["ideal", "backlash", "vision", "backlash-vision"]
    assert "random-scenes" in names
    ideal, backlash = get_tasks(["ideal", "backlash"])
    assert not_applicable("qp", ideal) is None
    assert not_applicable("inverse_backlash", ideal).startswith("n/a")
    assert not_applicable("inverse_backlash", backlash) is None
    assert not_applicable("qp-adaptive-inverse", ideal).startswith("n/a")
    assert not_applicable("qp-adaptive-inverse", backlash) is None
    assert not_applicable("qp-play-estimator", ideal).startswith("n/a")
    assert not_applicable("qp-play-estimator", backlash) is None
    assert not_applicable("qp-play-estimator-fused", backlash) is None
    assert not_applicable("qp-play-estimator-safe", ideal).startswith("n/a")
    assert not_applicable("qp-play-estimator-safe", backlash) is None
    (vision,) = get_tasks(["backlash-vision"])
    assert not_applicable("qp-play-estimator-fused", vision).startswith("n/a")
    assert not_applicable("qp-play-estimator-safe", vision) is None
    assert not_applicable("residual_sac", ideal).startswith("n/a")
    assert not_applicable("residual_sac", ideal, force=True) is None
    assert not_applicable("residual_sac", backlash) is None
    with pytest.raises(ValueError, match="unknown tasks"):
        get_tasks(["nope"])


def test_benchmark_cli_json(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    argv = ["benchmark", "--policy", "qp", "--tasks", "ideal,backlash", "--episodes", "1"]
    assert main([*argv, "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["policy"] == "qp"
    assert [t["task"] for t in res["tasks"]] == ["ideal", "backlash"]
    for t, task in zip(res["tasks"], get_tasks(["ideal", "backlash"]), strict=True):
        assert {"task", "env_id", "seeds", "metrics"} <= set(t)
        assert t["env_id"] == task.env_id and t["status"] == "ok"
        assert t["seeds"] == [task.seed, task.seed]
        m = t["metrics"]
        assert {"image_px_mean", "coverage", "safety_violations"} <= set(m)
        assert set(m["image_px_mean"]) == {"mean", "ci95", "n"} and m["coverage"]["n"] == 1
        assert np.isfinite(m["image_px_mean"]["mean"])


def test_benchmark_cli_skips_inapplicable(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    argv = ["benchmark", "--policy", "residual_sac", "--tasks", "ideal", "--episodes", "1"]
    assert main([*argv, "--json", str(out)]) == 0
    (t,) = json.loads(out.read_text())["tasks"]
    assert t["status"] == "n/a" and t["metrics"] is None and "OCTScanBacklash-v0" in t["reason"]
    with pytest.raises(SystemExit, match="--tasks"):
        main(["benchmark", "--policy", "qp", "--tasks", "nope"])
    with pytest.raises(SystemExit, match="--policy or --leaderboard"):
        main(["benchmark"])
    with pytest.raises(SystemExit, match="shipped model"):
        main(["benchmark", "--policy", "no_such_agent"])
    with pytest.raises(SystemExit, match="shipped model"):
        main(["dataset", "--policy", "no_such_agent", "--name", "octscan/x-v0"])


def test_dagger_adds_expert_labelled_states(qp_dataset: str, tmp_path: Path) -> None:
    from agents.agent_file import read_metadata
    from agents.dagger import DAGGER_SEED

    out = tmp_path / "dagger.agent.zip"
    argv = ["bc", "--dataset", qp_dataset, "--out", str(out), "--epochs", "1"]
    assert main([*argv, "--dagger-rounds", "1", "--dagger-episodes", "1"]) == 0
    meta = read_metadata(out)
    assert meta["algo"] == "bc" and meta["imitation"] == "dagger"
    demo_steps = minari.load_dataset(qp_dataset).total_steps
    assert meta["samples"] > demo_steps  # the clone's own rollout was added, labelled
    assert meta["dagger_seeds"] == [DAGGER_SEED, DAGGER_SEED]


def test_adaptive_inverse_row_runs_on_the_backlash_task(tmp_path: Path) -> None:
    """The classical, non-privileged compensator under the residual agent is a leaderboard row."""
    from agents.leaderboard import leaderboard_rows

    builtin = {
        "qp-adaptive-inverse",
        "qp-play-estimator",
        "qp-play-estimator-fused",
        "qp-play-estimator-safe",
    }
    assert builtin <= {p for _, p in leaderboard_rows()}
    out = tmp_path / "bench.json"
    argv = ["benchmark", "--policy", "qp-adaptive-inverse", "--tasks", "ideal,backlash"]
    assert main([*argv, "--episodes", "1", "--json", str(out)]) == 0
    ideal, backlash = json.loads(out.read_text())["tasks"]
    assert ideal["status"] == "n/a" and backlash["status"] == "ok"
    assert backlash["metrics"]["coverage"]["mean"] > 0.9


def test_vector_bench_pairs_every_run_with_pendulum() -> None:
    """Each timed run of the batched-env benchmark carries its own Pendulum-v1 ratio, and the
    reported ratio is the median of those (not a Pendulum measured once, minutes earlier)."""
    import statistics
    import time

    from baselines.bench_vector import _timed, format_table

    calls: list[float] = []

    def run() -> None:
        calls.append(time.perf_counter())
        time.sleep(0.01)  # ~10 ms for 100 env-steps: ~10,000 env-steps/s

    out = _timed(run, n=10, steps=10, runs=3)
    assert len(calls) == 3 and len(out["x_pendulum_runs"]) == 3
    assert out["x_pendulum_paired"] == statistics.median(out["x_pendulum_runs"])
    # each ratio is its run's rate over the Pendulum-v1 timed right before it (no timing bound)
    for rate, ref, x in zip(out["runs"], out["pendulum_runs"], out["x_pendulum_runs"], strict=True):
        assert ref > 0 and x == rate / ref
    res = {
        "pendulum_v1_unwrapped_steps_per_s": 1.0,  # a stale reference the table must not use
        "pendulum_v1_make_steps_per_s": 1.0,
        "machine": {"load_before": [0.0], "load_after": [0.0]},
        "random": {"OCTScan-v0": [out]},
        "closed_loop": {},
    }
    assert f"{out['x_pendulum_paired']:.2f}" in format_table(res)


def test_scene_bench_times_random_resets() -> None:
    """``octscan bench --scenes``: each timed reset draws a feasible random scene, and the
    Pendulum-v1 equivalent is the reset's seconds times a Pendulum rate measured in the run."""
    from baselines.bench import bench_scenes, format_scenes

    res = bench_scenes(runs=1, resets=2, env_ids=("OCTScan-v0",), seed=5, progress=False)
    v = res["ids"]["OCTScan-v0"]
    assert v["draws_mean"] >= 1.0 and 0.0 < v["reset_s"] == v["reset_s_runs"][0]
    assert v["reset_cpu_s"] > 0.0 and v["pendulum_steps_per_reset"] > 100 * v["reset_s"]
    assert "OCTScan-v0" in format_scenes(res)
    with pytest.raises(ValueError, match="resets must be >= 1"):
        bench_scenes(runs=1, resets=0)


def _scene_sweep(args: list[str], tmp_path: Path) -> tuple[subprocess.CompletedProcess, Path]:
    """Run benchmarks/scene_sweep.py with ``args`` (and ``--out`` in ``tmp_path``)."""
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "scene_sweep.py"
    out = tmp_path / "sweep.json"
    argv = [sys.executable, str(script), *args, "--out", str(out)]
    return subprocess.run(argv, capture_output=True, text=True, timeout=300), out


@pytest.mark.parametrize(
    ("policy", "message"),
    [
        ("nosuch", "unknown model 'nosuch'"),
        ("qp-play-estimator-safe", "compensates tendon backlash"),  # on the ideal robot
    ],
)
def test_scene_sweep_refuses_a_policy_it_cannot_run(
    policy: str, message: str, tmp_path: Path
) -> None:
    """benchmarks/scene_sweep.py --policy resolves like `octscan evaluate`: a one-line error
    before any work, no traceback, no output file."""
    r, out = _scene_sweep(["--policy", policy, "--episodes", "1"], tmp_path)
    assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()


@pytest.mark.parametrize(
    ("kwarg", "message"),
    [
        ("psi_dg=3", "unknown keyword 'psi_dg'"),
        ("psi_deg=abc", "psi_deg must be a real number"),
        ("schedule=timed", "set by the sweep itself"),
        ("psi_deg", "expects KEY=VALUE"),
    ],
)
def test_scene_sweep_refuses_a_bad_env_kwarg(kwarg: str, message: str, tmp_path: Path) -> None:
    """benchmarks/scene_sweep.py --env-kwarg: a one-line error before any episode, no file."""
    r, out = _scene_sweep(["--env-kwarg", kwarg, "--episodes", "1"], tmp_path)
    assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()


def test_scene_sweep_passes_env_kwargs_to_every_episode(tmp_path: Path) -> None:
    """--env-kwarg psi_deg=62 reaches the episodes' env and is recorded in the JSON."""
    args = ["--env-kwarg", "psi_deg=62", "--episodes", "1", "--fixed-episodes", "0"]
    r, out = _scene_sweep([*args, "--seed", "88001"], tmp_path)
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    assert data["env_kwargs"] == {"psi_deg": 62}
    assert data["random"]["summary"]["episodes"] == 1
