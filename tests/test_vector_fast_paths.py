"""Batched env fast paths: SAME_STEP resets, array shortcuts, block clipping, heap reuse."""

from __future__ import annotations

import subprocess
import sys
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import octscan_env  # noqa: F401  (registers the ids)
from octscan_env.sim.batch_sim import contact_state, norm2, play_operator


@pytest.mark.parametrize(
    ("env_id", "kwargs"),
    [("OCTScan-v0", {}), ("OCTScanBacklash-v0", {"backlash": {"sensing_latency": 1}})],
)
def test_same_step_sub_env_equals_single_env(env_id: str, kwargs: dict[str, Any]) -> None:
    """SAME_STEP: sub-env k == single env seeded s + k, its final obs and its reset obs."""
    n, limit, seed = 4, 40, 11
    venv = gym.make_vec(
        env_id,
        num_envs=n,
        vectorization_mode="vector_entry_point",
        max_episode_steps=limit,
        autoreset_mode="SameStep",
        **kwargs,
    )
    singles = [gym.make(env_id, max_episode_steps=limit, **kwargs) for _ in range(n)]
    venv.reset(seed=seed)
    for k, env in enumerate(singles):
        env.reset(seed=seed + k)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(120):
        a = (rng.uniform(-1, 1, (n, 5)) * venv.single_action_space.high).astype(np.float32)
        a[1::2, 2] += 1.0  # odd envs push in: safety terminations
        obs, r, term, trunc, info = venv.step(a)
        for k, env in enumerate(singles):
            o, rk, tk, trk, _ = env.step(a[k])
            assert (tk, trk) == (term[k], trunc[k]) and abs(rk - r[k]) < 1e-9
            if tk or trk:
                ends += 1
                for key in o:
                    np.testing.assert_allclose(
                        info["final_obs"][key][k], o[key], rtol=1e-6, atol=1e-5
                    )
                o, _ = env.reset()
            for key in o:
                np.testing.assert_allclose(obs[key][k], o[key], rtol=1e-6, atol=1e-5)
    assert ends > n


def test_array_shortcuts_match_their_definitions() -> None:
    rng = np.random.default_rng(0)
    a, b = rng.normal(0, 300, 1000), rng.normal(0, 300, 1000)
    np.testing.assert_allclose(norm2(a, b), np.hypot(a, b), rtol=4e-16)
    gap = np.concatenate([rng.uniform(-1, 4, 1000), [np.inf, np.nan, 0.2, 2.0]])
    ref = np.where(gap <= 0.2, 2, np.where(gap <= 2.0, 1, 0))
    np.testing.assert_array_equal(contact_state(gap, 2.0, 0.2), ref)
    np.testing.assert_array_equal(
        contact_state(gap, 0.1, 0.2), np.where(gap <= 0.2, 2, np.where(gap <= 0.1, 1, 0))
    )
    x, y, w = rng.normal(size=(3, 50, 5))
    w = np.abs(w)
    np.testing.assert_array_equal(
        play_operator(x, y, 0.5 * w), np.minimum(np.maximum(y, x - 0.5 * w), x + 0.5 * w)
    )


def test_clipped_mask_matches_the_row_test() -> None:
    """The clipped mask from the nonzero clips equals the single env's test on every entry."""
    from octscan_env.envs.vector_step import _clip_actions

    venv = gym.make_vec("OCTScan-v0", num_envs=64, vectorization_mode="vector_entry_point")
    venv.reset(seed=0)
    rng = np.random.default_rng(1)
    high = venv.single_action_space.high
    for scale in (0.5, 1.0, 3.0):  # none, some and many entries clipped
        a = rng.uniform(-scale, scale, (64, 5)) * high
        dq, clip, clipped = _clip_actions(venv, a)
        tol = 1e-6 * (1.0 + np.abs(a) + np.abs(venv.q_cmd))
        np.testing.assert_array_equal(clipped, np.any(np.abs(clip) > tol, axis=1))
        np.testing.assert_array_equal(clip, dq - a)
        venv.step(a)


_FAULTS = """
import resource, sys
import gymnasium as gym, numpy as np
import octscan_env
n = 4096
v = gym.make_vec("OCTScan-v0", num_envs=n, vectorization_mode="vector_entry_point",
                 keep_heap=sys.argv[1] == "1")
high = v.single_action_space.high
a = (np.random.default_rng(0).uniform(-1, 1, (4, n, 5)) * high).astype(np.float32)
v.reset(seed=0)
for i in range(10):
    v.step(a[i % 4])
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for i in range(20):
    v.step(a[i % 4])
print((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 20)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc mallopt")
def test_keep_heap_stops_the_page_faults() -> None:
    """keep_heap: a step reuses the heap memory the last one freed (fresh processes, as it is
    process-wide): ~470 page faults per step at N=4096 without, ~1 with."""
    faults = {}
    for flag in ("0", "1"):
        out = subprocess.run(
            [sys.executable, "-c", _FAULTS, flag], capture_output=True, text=True, check=True
        )
        faults[flag] = float(out.stdout.split()[-1])
    assert faults["1"] < 0.1 * faults["0"], faults


def test_observation_clipping_blocks_and_remainder() -> None:
    """Clipping in 64-row blocks plus a remainder: sub-envs on both sides equal the single env."""
    n, seed, picks = 70, 4, (0, 63, 64, 69)
    venv = gym.make_vec("OCTScanBacklash-v0", num_envs=n, vectorization_mode="vector_entry_point")
    singles = {k: gym.make("OCTScanBacklash-v0") for k in picks}
    obs, _ = venv.reset(seed=seed)
    for k, env in singles.items():
        env.reset(seed=seed + k)
    rng = np.random.default_rng(2)
    live = set(picks)
    for _ in range(30):
        a = (rng.uniform(-1, 1, (n, 5)) * venv.single_action_space.high).astype(np.float32)
        obs = venv.step(a)[0]
        for k in sorted(live):
            o, _, tk, trk, _ = singles[k].step(a[k])
            for key in o:
                np.testing.assert_allclose(obs[key][k], o[key], rtol=1e-6, atol=1e-5)
            if tk or trk:
                live.discard(k)
    assert live  # some compared over all steps


def test_noise_free_gate_reuses_the_true_errors() -> None:
    """Without feature noise the gate reads the errors' terms: equal to the features' own."""
    venv = gym.make_vec("OCTScan-v0", num_envs=32, vectorization_mode="vector_entry_point")
    assert venv._exact_gate
    venv.reset(seed=1)
    rng, high, tc = np.random.default_rng(3), venv.single_action_space.high, venv.cfg.task
    for _ in range(60):
        a = (rng.uniform(-1, 1, (32, 5)) * high).astype(np.float32)
        _, _, _, _, info = venv.step(a)
        f, live = venv.feats, info["_gate"]
        pd = venv.task.target_px[info["target_index"]]
        e_o = np.abs(np.sum(f["probe_dir"] * f["normal"], axis=1))
        e_i = np.hypot(*(f["probe_px"] - pd).T)
        ref = (e_o < tc.e_o_threshold) & (e_i < tc.e_i_threshold) & (f["contact"] == 2)
        np.testing.assert_array_equal(info["gate"][live], ref[live])
        np.testing.assert_allclose(info["errors"]["orientation"][live], e_o[live], rtol=1e-12)
    assert not gym.make_vec(
        "OCTScanBacklash-v0", num_envs=2, vectorization_mode="vector_entry_point"
    )._exact_gate
