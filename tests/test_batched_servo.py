"""Batched QP servo == the single servo on batches from the batched env; SB3 on the batched env."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import octscan_env  # noqa: F401  (registers the ids)
from baselines.batched_servo import BatchedQPServo
from baselines.servo import QPVisualServo


@pytest.mark.parametrize("env_id", ["OCTScan-v0", "OCTScanBacklash-v0"])
def test_batched_servo_matches_single_servo(env_id: str) -> None:
    """Same actions as one single servo per env, within the solver's tolerance.

    proxsuite stops at eps_abs = 1e-9 on the residuals; with the servo's ill-conditioned M
    (eigenvalues 1e-6 .. 1e4) the single servo's own warm- and cold-started solutions differ by
    up to ~3e-5 on these batches, so the bound is 5e-5 (median differences are ~4e-6).
    """
    n = 8
    venv = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point")
    servo = QPVisualServo.from_env(venv)
    assert isinstance(servo, BatchedQPServo)
    singles = [QPVisualServo.from_env(venv.unwrapped.template) for _ in range(n)]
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
    assert worst < 5e-5, worst
    assert tracking > 0  # the gate opened: the comparison covers both modes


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
