"""Batched env on random scenes: sub-env k == the single env seeded s + k, scene by scene."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import octscan_env  # noqa: F401  (registers the ids)
from octscan_env.envs.vector_env import OCTScanVectorEnv
from octscan_env.envs.vector_task import SceneBatchTask
from octscan_env.sim.batch_scenes import SceneSurfaces
from octscan_env.sim.batch_sim import BatchSurface, instrument_contact
from octscan_env.sim.oct import oct_gap
from octscan_env.sim.tissue import Cylinder, Plane

ATOL = {"rtol": 1e-6, "atol": 1e-5}  # observations (float32), as tests/test_vector_env.py


def _kind(scene: dict[str, Any]) -> str:
    s = scene["surface"]
    return "plane" if s["kind"] == "plane" else ("convex" if s["convex"] else "concave")


def _check_obs(obs: dict[str, np.ndarray], k: int, o: dict[str, np.ndarray]) -> None:
    for key in o:
        np.testing.assert_allclose(obs[key][k], o[key], **ATOL)


def _check_step(info: dict[str, Any], k: int, ik: dict[str, Any]) -> None:
    for name, val in ik["errors"].items():
        np.testing.assert_allclose(info["errors"][name][k], val, rtol=1e-9, atol=1e-9)
    for name, val in ik["reward_terms"].items():
        assert abs(info["reward_terms"][name][k] - val) < 1e-9, name
    assert info["coverage"][k] == pytest.approx(ik["coverage"], abs=1e-12)
    assert info["next_target_index"][k] == ik["next_target_index"]


@pytest.mark.parametrize(
    ("env_id", "kwargs"),
    [
        ("OCTScan-v0", {"pixel_noise": 1.0, "dropout_prob": 0.2}),
        # a short fixed path: the per-env tables grow when the longer random paths come
        ("OCTScanBacklash-v0", {"path": {"kind": "line", "length": 10.0}}),
        # wide cylinders: concave walls the sweep accepts (it rejects most of radius < 200 mm)
        (
            "OCTScan-v0",
            {
                "scenario": {"kind": "random", "cylinder_radius": (800.0, 1500.0)},
                "schedule": "gated",
                "psi_deg": 5.0,
            },
        ),
    ],
)
def test_random_scenes_sub_env_equals_single_env(env_id: str, kwargs: dict[str, Any]) -> None:
    """NEXT_STEP over resets: each autoreset draws env k's next scene from its own RNG, as the
    single env's reset without a seed; scenes (``info["scene"]``) mix planes and cylinders."""
    n, steps, seed, limit = 4, 200, 2, 45
    kw = {"scenario": "random", "max_episode_steps": limit, **kwargs}
    venv = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kw)
    singles = [gym.make(env_id, **kw) for _ in range(n)]
    obs, vinfo = venv.reset(seed=seed)
    kinds: set[str] = set()
    for k, env in enumerate(singles):
        o, ri = env.reset(seed=seed + k)
        _check_obs(obs, k, o)
        assert vinfo["_scene"][k] and vinfo["scene"][k] == ri["scene"]
        assert vinfo["surface_kind"][k] == _kind(ri["scene"])
        kinds.add(_kind(ri["scene"]))
    rng = np.random.default_rng(0)
    done, resets, ends = [False] * n, 0, 0
    high = venv.single_action_space.high
    for _ in range(steps):
        a = (rng.uniform(-1, 1, (n, 5)) * high).astype(np.float32)
        a[1::2, 2] += 1.0  # odd envs push in: safety terminations
        obs, r, term, trunc, info = venv.step(a)
        for k, env in enumerate(singles):
            if done[k]:  # NEXT_STEP: this step resets sub-env k (a new scene)
                o, ri = env.reset()
                assert r[k] == 0.0 and not term[k] and not trunc[k] and not info["_errors"][k]
                assert info["_scene"][k] and info["scene"][k] == ri["scene"]
                kinds.add(_kind(ri["scene"]))
                done[k], resets = False, resets + 1
            else:
                o, rk, tk, trk, ik = env.step(a[k])
                assert (tk, trk) == (term[k], trunc[k]) and abs(rk - r[k]) < 1e-9
                _check_step(info, k, ik)
                done[k] = tk or trk
                ends += int(tk or trk)
            _check_obs(obs, k, o)
    if "cylinder_radius" in str(kwargs):
        assert kinds == {"plane", "convex", "concave"}, kinds
    paths = {int(s.unwrapped.task.n) for s in singles}
    assert isinstance(venv, OCTScanVectorEnv)
    assert venv.task.t_max >= venv.task.n.max() and venv.task.t_max > 11  # (grown)
    assert resets >= n and ends > n, (resets, ends)
    assert "plane" in kinds and kinds & {"convex", "concave"}, kinds  # a mixed batch
    assert len(paths) > 1, paths  # paths of different lengths side by side


def test_random_scenes_same_step_and_spaces() -> None:
    """SAME_STEP autoreset on random scenes: final and reset observations as the single env."""
    n, limit, seed = 3, 12, 5
    kw = {"scenario": "random", "max_episode_steps": limit}
    venv = gym.make_vec(
        "OCTScan-v0", num_envs=n, vectorization_mode="vector_entry_point",
        autoreset_mode=AutoresetMode.SAME_STEP, **kw,
    )  # fmt: skip
    assert isinstance(venv, OCTScanVectorEnv) and venv.scenes is not None
    singles = [gym.make("OCTScan-v0", **kw) for _ in range(n)]
    obs, _ = venv.reset(seed=seed)
    assert venv.observation_space.contains(obs)
    for k, env in enumerate(singles):
        env.reset(seed=seed + k)
    a = np.zeros((n, 5), dtype=np.float32)
    for _ in range(2 * limit):
        obs, r, term, trunc, info = venv.step(a)
        assert venv.observation_space.contains(obs)
        for k, env in enumerate(singles):
            o, rk, tk, trk, _ = env.step(a[k])
            assert (tk, trk) == (term[k], trunc[k]) and abs(rk - r[k]) < 1e-9
            if tk or trk:
                _check_obs(info["final_obs"], k, o)
                o, ri = env.reset()
                assert info["scene"][k] == ri["scene"]
            _check_obs(obs, k, o)


def _surfaces() -> list[Plane | Cylinder]:
    m = np.array([0.2, -0.1, -1.0])
    p = np.array([1.0, 2.0, 60.0])
    ax = np.array([1.0, 0.3, 0.0])
    return [
        Plane(p, m),
        Cylinder(p, m, ax, 80.0, True),
        Cylinder(p, m, ax, 150.0, False),
        Plane(p + 5.0, np.array([0.0, 0.0, -1.0])),
    ]


def test_row_surfaces_match_the_shared_surface() -> None:
    """Per-env planes and cylinders (one batch) == each surface's BatchSurface and scalar code."""
    rng = np.random.default_rng(3)
    surfaces = _surfaces()
    n = len(surfaces)
    rows = SceneSurfaces(n, surfaces[0])
    for k, s in enumerate(surfaces):
        rows.set(k, s)
    tip = np.array([0.0, 0.0, 55.0]) + rng.normal(0, 3, (n, 3))  # (n, 3) near the surfaces
    d = rng.normal(size=(n, 3))
    d -= (d @ np.array([0.0, 0.0, 1.0]))[:, None] * 0.9 * np.array([0.0, 0.0, 1.0])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    xyz = tip.T[:, None, :] + rng.normal(0, 4, (3, 9, n))  # (3, M, n) centre lines
    mixed = rows.rows(slice(None))
    c = instrument_contact(mixed, xyz, tip, 1.0, 0.3, True)
    gaps = mixed.oct_gap(tip, d, 1.0, 64)
    for k, s in enumerate(surfaces):
        one = BatchSurface(s)
        ck = instrument_contact(one, xyz[:, :, k : k + 1], tip[k : k + 1], 1.0, 0.3, True)
        for name, v in ck.items():
            np.testing.assert_allclose(c[name][k], v[0], rtol=1e-12, atol=1e-12)
        assert gaps[k] == pytest.approx(oct_gap(s, tip[k], d[k], 1.0, 64), rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(mixed.normal_at(tip)[k], s.normal_at(tip[k]), atol=1e-15)
        assert mixed.signed_distance(tip)[k] == pytest.approx(s.signed_distance(tip[k]), abs=1e-12)


def test_scene_tables_grow_mid_episode() -> None:
    """A longer path for env 0 re-pads the tables; env 1's rows and coverage stay as they were."""
    short = gym.make("OCTScan-v0", path={"kind": "line", "length": 10.0}).unwrapped.task
    long = gym.make("OCTScan-v0").unwrapped.task
    task = SceneBatchTask(short, 2)
    task.reset(np.arange(2))
    task.index[:] = [3, 5]
    task.record(task.index, np.zeros(2), np.full(2, 2), np.ones(2, dtype=bool))
    before = task.targets_of(task.index)[1].copy(), task.by_index()[1].copy()
    task.set_path(0, long)
    assert task.t_max == long.n > short.n and task.n.tolist() == [long.n, short.n]
    rows = task.targets_of(task.index)  # (2, 8)
    np.testing.assert_array_equal(rows[1], before[0])
    np.testing.assert_array_equal(task.by_index()[1], before[1])
    np.testing.assert_array_equal(rows[0, :3], long.targets[3])
    np.testing.assert_array_equal(task.covered[1, : short.n], np.arange(short.n) == 5)
    assert task.n_covered.tolist() == [1, 1]
    task.index[:] = [long.n - 1, short.n - 1]  # last targets: the padding never shows
    np.testing.assert_array_equal(task.targets_of(task.index)[1, 6:], short.target_px[-1])
    assert task.by_index()[:, -1].tolist() == [1.0, 1.0]  # progress at the ends


def test_batched_servo_tracks_random_scenes() -> None:
    """The batched QP servo reads its targets from the observation: on a random-scene batch
    (planes and a cylinder, different paths) it tracks every env's own path."""
    from baselines.servo import QPVisualServo

    venv = gym.make_vec(
        "OCTScan-v0", num_envs=3, vectorization_mode="vector_entry_point", scenario="random"
    )
    servo = QPVisualServo.from_env(venv)
    obs, info = venv.reset(seed=2)
    assert set(info["surface_kind"]) >= {"plane", "convex"}
    best, errors, finished = np.zeros(3), [], np.zeros(3, dtype=bool)
    for _ in range(100):
        act, _ = servo.predict(obs)
        obs, _, term, trunc, info = venv.step(act)
        servo.reset(term | trunc)
        best = np.maximum(best, np.where(info["_coverage"], info["coverage"], 0.0))
        finished |= info["path_finished"] & info["_path_finished"]
        errors.append(np.where(info["tracking"], info["errors"]["image_px"], np.nan))
    assert (best > 0.15).all(), best  # every env covers its own path
    assert finished.any()  # a path finished (and its env autoreset to a new scene)
    assert np.nanmedian(np.array(errors)) < 1.0  # [px] on its own targets
