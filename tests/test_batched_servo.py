"""Batched QP servo == the single servo on batches from the batched env; SB3 on the batched env."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import octscan_env  # noqa: F401  (registers the ids)
from baselines.batched_servo import BatchedQPServo
from baselines.servo import QPVisualServo, ServoConfig
from octscan_env.errors import ConfigError


@pytest.mark.parametrize("env_id", ["OCTScan-v0", "OCTScanBacklash-v0"])
def test_batched_servo_matches_single_servo(env_id: str) -> None:
    """Same actions as one single paper servo per env (ProxQP both), within 1e-5 (measured ~6e-8).

    The batched servo has no safety layer: ``from_env`` of a batched env is the paper's servo.
    """
    n = 8
    venv = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point")
    servo = QPVisualServo.from_env(venv)
    assert isinstance(servo, BatchedQPServo) and not servo.config.safety
    singles = [QPVisualServo.from_env(venv.unwrapped.template, safety=False) for _ in range(n)]
    obs, _ = venv.reset(seed=5)
    worst, tracking = 0.0, 0
    for _ in range(120):
        act, _ = servo.predict(obs)
        assert act.shape == (n, 5) and act.dtype == np.float32
        for k, single in enumerate(singles):
            ref = single.compute({key: v[k] for key, v in obs.items()})
            worst = max(worst, float(np.abs(ref - act[k]).max()))
            assert servo.mode[k] == single.mode
        tracking += int((servo.mode == "tracking").sum())
        obs, _, term, trunc, _ = venv.step(act)
        for k in np.flatnonzero(term | trunc):  # the next step resets those envs
            singles[k].reset()
        servo.reset(term | trunc)
    assert worst < 1e-5, worst
    assert tracking > 0  # the gate opened: the comparison covers both modes


def test_batched_servo_refuses_the_safety_layer() -> None:
    venv = gym.make_vec("OCTScan-v0", num_envs=2, vectorization_mode="vector_entry_point")
    with pytest.raises(ConfigError):
        QPVisualServo.from_env(venv, config=ServoConfig())  # safety=True: not batched


def _objective(P: np.ndarray, g: np.ndarray, x: np.ndarray) -> np.ndarray:
    return 0.5 * np.einsum("ni,nij,nj->n", x, P, x) + np.einsum("ni,ni->n", g, x)


def test_active_set_solver_is_optimal_and_agrees() -> None:
    """The NumPy active-set solver returns KKT points: feasible, objective <= ProxQP's.

    ProxQP stops at eps_abs = 1e-9 on the residuals; along the weakest direction of the servo's
    M (eigenvalues down to ~1e-5) that leaves up to ~1e-2 in dq on rare steps, so the actions
    agree with the ProxQP servo in the median (1e-5) and the exact solver is never worse.
    """
    from baselines.batched_qp import solve_active_set

    n = 32
    venv = gym.make_vec("OCTScanBacklash-v0", num_envs=n, vectorization_mode="vector_entry_point")
    prox = QPVisualServo.from_env(venv)
    exact = QPVisualServo.from_env(venv, batch_solver="active_set")
    obs, _ = venv.reset(seed=2)
    diffs, n_conv = [], 0
    for _ in range(60):
        p = prox.build_problems(obs)
        G, h = p["C"][:, :4], p["u"][:, :4]
        res = solve_active_set(p["P"], p["g"], G, h, p["lb"], p["ub"], max_iter=30)
        a_p, _ = prox.predict(obs)
        a_e, _ = exact.predict(obs)
        x = res.x[res.converged]
        n_conv += len(x)
        assert np.all(np.einsum("nij,nj->ni", G[res.converged], x) <= h[res.converged] + 1e-7)
        assert np.all((x >= p["lb"][res.converged] - 1e-9) & (x <= p["ub"][res.converged] + 1e-9))

        k = res.converged
        ref = a_p[k].astype(float)
        f_x, f_ref = _objective(p["P"][k], p["g"][k], x), _objective(p["P"][k], p["g"][k], ref)
        assert np.all(f_x <= f_ref + 1e-6 * (1 + np.abs(f_ref)))
        diffs.append(np.abs(a_e - a_p).max(axis=1))
        obs, _, term, trunc, _ = venv.step(a_p)
        prox.reset(term | trunc)
        exact.reset(term | trunc)
    assert n_conv > 0.9 * 60 * n
    assert float(np.median(np.concatenate(diffs))) < 1e-5


def test_sb3_ppo_trains_on_the_batched_env() -> None:
    from stable_baselines3 import PPO

    from agents.vec_adapter import make_sb3_vec_env

    env = make_sb3_vec_env("OCTScanBacklash-v0", 4, max_episode_steps=10)
    model = PPO("MultiInputPolicy", env, n_steps=16, batch_size=32, n_epochs=1, seed=0)
    model.learn(64)
    assert model.num_timesteps == 64
    obs = env.reset()
    act, _ = model.predict(obs, deterministic=True)
    assert act.shape == (4, 5)
