"""Batched env: kinematics vs the scalar model, sub-env k == single env seeded s + k, API."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import octscan_env  # noqa: F401  (registers the ids)
from octscan_env.config import CameraConfig, EnvConfig, PerceptionConfig, RobotConfig
from octscan_env.envs.vector_env import OCTScanVectorEnv
from octscan_env.errors import ActionError, ConfigError
from octscan_env.perception.model import NOISE_BLOCK, ModelPerception
from octscan_env.sensors.readings import StateReading
from octscan_env.sim.batch_kinematics import BatchKinematics
from octscan_env.sim.kinematics import Kinematics
from octscan_env.sim.simulator import STRASSimulator


def _joints(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = np.column_stack(
        [rng.uniform(-3, 3, n), rng.uniform(-2, 2, n), rng.uniform(20, 90, n)]
    )  # (n, 3)
    q[:4, 1] = [0.0, 1e-4, -5e-4, 2e-3]  # series branch of the bend functions and its edge
    return q


@pytest.mark.parametrize("tilt", [0.0, 0.3])
def test_batch_kinematics_match_scalar(tilt: float) -> None:
    robot, cam = RobotConfig(channel_tilt=tilt), CameraConfig()
    kin, bkin = Kinematics(robot, cam), BatchKinematics(robot, cam)
    q = _joints(40)
    bp = bkin.instrument_pose(q)
    L = bkin.interaction_matrix(bp.tip)
    px = bkin.project(bp.tip)
    line = bkin.centre_line(q, bp).transpose(2, 1, 0)  # (n, 9, 3) collision samples
    for i in range(len(q)):
        p = kin.instrument_pose(q[i])
        np.testing.assert_allclose(line[i], kin.centre_line(q[i], p), atol=1e-12)
        for name in ("tip", "bend_end", "direction", "J_ins", "J_bend", "J_d"):
            np.testing.assert_allclose(getattr(bp, name)[i], getattr(p, name), atol=1e-12)
        np.testing.assert_allclose(L[i], kin.interaction_matrix(p.tip), rtol=1e-13)
        np.testing.assert_allclose(px[i], kin.project_point(p.tip), rtol=1e-13)
    np.testing.assert_allclose(bkin.direction(q), bp.direction, atol=1e-15)


def test_batch_jacobians_finite_differences() -> None:
    bkin = BatchKinematics(RobotConfig(channel_tilt=0.2), CameraConfig())
    q = _joints(30, seed=1)
    bp = bkin.instrument_pose(q)
    h = 1e-6
    for j in range(3):
        dq = np.zeros(3)
        dq[j] = h
        hi, lo = bkin.instrument_pose(q + dq), bkin.instrument_pose(q - dq)
        np.testing.assert_allclose((hi.tip - lo.tip) / (2 * h), bp.J_ins[:, :, j], atol=1e-6)
        np.testing.assert_allclose(
            (hi.bend_end - lo.bend_end) / (2 * h), bp.J_bend[:, :, j], atol=1e-6
        )
        if j < 2:
            fd = (hi.direction - lo.direction) / (2 * h)
            np.testing.assert_allclose(fd, bp.J_d[:, :, j], atol=1e-7)
    p = bp.tip
    L = bkin.interaction_matrix(p)
    for j in range(3):
        dp = np.zeros(3)
        dp[j] = 1e-5
        fd = (bkin.project(p + dp) - bkin.project(p - dp)) / 2e-5
        np.testing.assert_allclose(fd, L[:, :, j], rtol=1e-6, atol=1e-6)


def test_model_perception_draws_noise_in_blocks() -> None:
    """One ``random((B, 5))`` + ``standard_normal((B, 9))`` per B observations, afresh at reset."""
    cfg = EnvConfig(perception=PerceptionConfig(pixel_noise=1.0, q_noise=(0.01,) * 5))
    sim = STRASSimulator(cfg)
    state = sim.reset(np.array([0.3, 0.5, 60.0, 0.0, 0.0]), np.random.default_rng(0))
    perc = ModelPerception(cfg.perception, sim.kin)
    rng, ref = np.random.default_rng(7), np.random.default_rng(7)
    reading = StateReading(state, np.array([0.0, 0.0, -1.0]))
    first = perc.observe(reading, state.q_cmd, 0, rng)
    u, z = ref.random((NOISE_BLOCK, 5)), ref.standard_normal((NOISE_BLOCK, 9))
    np.testing.assert_allclose(first.q - state.q_true, 0.01 * z[0, 4:9], atol=1e-15)
    for _ in range(NOISE_BLOCK - 1):
        perc.observe(reading, state.q_cmd, 0, rng)
    assert rng.random() == ref.random()  # nothing drawn within the block
    perc.reset()
    perc.observe(reading, state.q_cmd, 0, rng)
    ref.random((NOISE_BLOCK, 5)), ref.standard_normal((NOISE_BLOCK, 9))
    assert rng.random() == ref.random() and u.shape == (NOISE_BLOCK, 5)


CASES: list[tuple[str, dict[str, Any]]] = [
    ("OCTScan-v0", {}),
    (
        "OCTScan-v0",
        {
            "surface": "cylinder",
            "psi_deg": 10.0,
            "dropout_prob": 0.3,
            "pixel_noise": 1.0,
            "q_noise": (0.01, 0.01, 0.1, 0.1, 0.1),
            "config": {"perception": {"contact_flip_prob": 0.1, "gap_noise": 0.05}},
        },
    ),
    (
        "OCTScan-v0",
        {
            "schedule": "gated",
            "psi_deg": 8.0,
            "config": {
                "perception": {"psi_sampling": "angle"},
                "contact": {"whole_probe": False},  # the paper's tip-only contact
                # a wider lumen: a 25 mm rigid probe across a concave wall of radius R sits 625 / (2 R) mm
                # deep at its back, and the feasibility sweep rejects more than 0.5 mm
                "surface": {"kind": "cylinder", "convex": False, "radius": 1000.0},
                "path": {"kind": "line"},
            },
        },
    ),
    ("OCTScanBacklash-v0", {}),
    ("OCTScanBacklash-v0", {"backlash": {"sensing_latency": 1}, "dropout_prob": 0.2}),
    ("OCTScanBacklash-v0", {"camera_estimate": "true", "surface": "cylinder"}),
]


def _actions(rng: np.random.Generator, n: int, high: np.ndarray) -> np.ndarray:
    a = rng.uniform(-1, 1, (n, 5)) * high
    a[:, 2] += 1.0 * (np.arange(n) % 2)  # odd envs push in: safety terminations
    return a.astype(np.float32)


@pytest.mark.parametrize(("env_id", "kwargs"), CASES)
def test_sub_env_equals_single_env(env_id: str, kwargs: dict[str, Any]) -> None:
    """Sub-env k reset with seed s == single env reset with s + k, over resets (NEXT_STEP)."""
    n, steps, seed, limit = 4, 250, 11, 70
    venv = gym.make_vec(
        env_id,
        num_envs=n,
        vectorization_mode="vector_entry_point",
        max_episode_steps=limit,
        **kwargs,
    )
    singles = [gym.make(env_id, max_episode_steps=limit, **kwargs) for _ in range(n)]
    obs, _ = venv.reset(seed=seed)
    for k, env in enumerate(singles):
        o, _ = env.reset(seed=seed + k)
        for key in o:
            np.testing.assert_allclose(obs[key][k], o[key], rtol=1e-6, atol=1e-5)
    rng = np.random.default_rng(0)
    done = [False] * n
    ends = {"terminated": 0, "truncated": 0}
    for _ in range(steps):
        a = _actions(rng, n, venv.single_action_space.high)
        obs, r, term, trunc, info = venv.step(a)
        for k, env in enumerate(singles):
            if done[k]:  # NEXT_STEP: this step resets sub-env k, as reset() does the single env
                o, ri = env.reset()
                assert r[k] == 0.0 and not term[k] and not trunc[k] and not info["_errors"][k]
                if "backlash" in ri:  # the reset info of the sub-envs reset in this step
                    assert info["_backlash_widths"][k]
                    np.testing.assert_allclose(
                        info["backlash_widths"][k], ri["backlash"]["widths"], rtol=1e-12
                    )
                done[k] = False
            else:
                o, rk, tk, trk, ik = env.step(a[k])
                assert (tk, trk) == (term[k], trunc[k])
                assert abs(rk - r[k]) < 1e-9
                for name, val in ik["errors"].items():
                    np.testing.assert_allclose(info["errors"][name][k], val, rtol=1e-9, atol=1e-9)
                for name, val in ik["reward_terms"].items():
                    assert abs(info["reward_terms"][name][k] - val) < 1e-9
                done[k] = tk or trk
                ends["terminated"] += int(tk)
                ends["truncated"] += int(trk and not tk)
            for key in o:
                np.testing.assert_allclose(obs[key][k], o[key], rtol=1e-6, atol=1e-5)
    assert ends["terminated"] > 0 and ends["truncated"] > 0, ends


def test_spaces_actions_and_same_step() -> None:
    venv = gym.make_vec("OCTScanBacklash-v0", num_envs=3, vectorization_mode="vector_entry_point")
    single = gym.make("OCTScanBacklash-v0")
    assert isinstance(venv, OCTScanVectorEnv)
    assert venv.single_observation_space == single.observation_space
    assert venv.single_action_space == single.action_space
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, _ = venv.reset(seed=0)
    assert venv.observation_space.contains(obs)
    with pytest.raises(ActionError):
        venv.step(np.zeros((2, 5)))
    with pytest.raises(ActionError):
        venv.step(np.full((3, 5), np.nan))
    with pytest.raises(ConfigError, match="does not render"):
        gym.make_vec(
            "OCTScan-v0",
            num_envs=2,
            vectorization_mode="vector_entry_point",
            render_mode="rgb_array",
        )
    with pytest.raises(ConfigError, match="one entry per env"):
        venv.reset(seed=[1, 2])
    with pytest.raises(ConfigError, match="reset_mask"):
        venv.reset(options={"reset_mask": np.ones(2, dtype=bool)})
    with pytest.raises(ConfigError, match="reset_mask"):
        venv.reset(options={"reset_mask": [1, 0, 1]})
    with pytest.raises(ConfigError, match="only 'reset_mask'"):
        venv.reset(options={"mask": np.ones(3, dtype=bool)})
    # SAME_STEP returns the final observation NEXT_STEP shows before its reset step
    kw = {"num_envs": 3, "vectorization_mode": "vector_entry_point", "max_episode_steps": 5}
    nxt = gym.make_vec("OCTScan-v0", **kw)
    same = gym.make_vec("OCTScan-v0", autoreset_mode=AutoresetMode.SAME_STEP, **kw)
    nxt.reset(seed=4)
    same.reset(seed=4)
    a = np.zeros((3, 5), dtype=np.float32)
    for _ in range(5):
        o_n, _, _, trunc_n, _ = nxt.step(a)
        o_s, _, _, trunc_s, info_s = same.step(a)
    assert trunc_n.all() and trunc_s.all() and info_s["_final_obs"].all()
    assert info_s["final_info"]["errors"]["position_mm"].shape == (3,)
    for key in o_n:
        np.testing.assert_array_equal(info_s["final_obs"][key], o_n[key])
    o_n, *_ = nxt.step(a)  # the reset step
    for key in o_n:
        np.testing.assert_array_equal(o_s[key], o_n[key])
