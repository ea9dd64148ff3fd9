"""Env contract over every registered id: checkers, determinism, pickling, reward terms, bad input."""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from gymnasium.wrappers import RescaleAction

import octscan_env
from octscan_env.envs.task import weighted_sum
from octscan_env.errors import ConfigError

IDS = list(octscan_env.ENV_IDS)


def _obs_equal(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_check_env(env_id: str) -> None:
    """The raw env passes; its one advisory warning is the [-1, 1] action recommendation, which the
    SPEC's physical-unit action space deliberately declines (RL uses RescaleAction, checked below)."""
    env = gym.make(env_id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(env.unwrapped, skip_render_check=False)
    messages = [str(w.message) for w in caught]
    assert all("symmetric and normalized" in m for m in messages), messages
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_check_env_normalized_actions_without_warnings(env_id: str) -> None:
    """With [-1, 1] actions (as RescaleAction gives) gymnasium's checker has nothing to warn about."""
    env = gym.make(env_id).unwrapped
    high = env.action_space.high
    env.action_space = gym.spaces.Box(
        -np.ones(5, np.float32), np.ones(5, np.float32), dtype=np.float32
    )
    step = env.step
    env.step = lambda a: step(np.asarray(a) * high)  # type: ignore[method-assign]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(env, skip_render_check=False)


@pytest.mark.parametrize("env_id", IDS)
def test_sb3_check_env_without_warnings(env_id: str) -> None:
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        one = np.ones(5, dtype=np.float32)
        env = RescaleAction(
            gym.make(env_id), -one, one
        )  # how RL code uses the physical-unit action space
        sb3_check_env(env, warn=True)


@pytest.mark.parametrize("env_id", IDS)
def test_seeded_determinism_two_envs(env_id: str) -> None:
    a, b = gym.make(env_id), gym.make(env_id)
    oa, _ = a.reset(seed=7)
    ob, _ = b.reset(seed=7)
    assert _obs_equal(oa, ob)
    rng = np.random.default_rng(0)
    for _ in range(60):
        act = (rng.uniform(-1, 1, 5) * a.action_space.high).astype(np.float32)
        ra, rb = a.step(act), b.step(act)
        assert _obs_equal(ra[0], rb[0]) and ra[1] == rb[1] and ra[2:4] == rb[2:4]
        if ra[2] or ra[3]:
            oa, _ = a.reset()
            ob, _ = b.reset()
            assert _obs_equal(oa, ob)
    o1, _ = a.reset(seed=8)
    o2, _ = b.reset(seed=9)
    assert not _obs_equal(o1, o2)


@pytest.mark.parametrize("env_id", IDS)
def test_pickle_round_trip(env_id: str) -> None:
    env = gym.make(env_id)
    env.reset(seed=3)
    act = np.full(5, 0.01, dtype=np.float32)
    env.step(act)
    clone = pickle.loads(pickle.dumps(env))
    r1, r2 = env.step(act), clone.step(act)
    assert _obs_equal(r1[0], r2[0]) and r1[1] == r2[1]


@pytest.mark.parametrize("env_id", IDS)
def test_an_env_made_from_another_envs_config_is_the_same_env(env_id: str) -> None:
    """gym.make(id, config=env.unwrapped.cfg): the resolved config (robot defaults filled in)
    makes the same env, step for step (the vision ids used to refuse their own camera_estimate)."""
    a = gym.make(env_id)
    b = gym.make(env_id, config=a.unwrapped.cfg)
    assert b.unwrapped.cfg == a.unwrapped.cfg
    oa, _ = a.reset(seed=5)
    ob, _ = b.reset(seed=5)
    assert _obs_equal(oa, ob)
    act = np.full(5, 0.01, dtype=np.float32)
    for _ in range(3):
        ra, rb = a.step(act), b.step(act)
        assert _obs_equal(ra[0], rb[0]) and ra[1] == rb[1]


@pytest.mark.parametrize("env_id", IDS)
def test_reward_is_weighted_sum_of_terms(env_id: str) -> None:
    env = gym.make(env_id)
    env.reset(seed=0)
    weights = env.unwrapped.cfg.reward
    rng = np.random.default_rng(1)
    for _ in range(30):
        _, r, term, trunc, info = env.step(
            (rng.uniform(-1, 1, 5) * env.action_space.high).astype(np.float32)
        )
        assert set(info["reward_terms"]) == set(weights.as_dict())
        assert r == pytest.approx(weighted_sum(info["reward_terms"], weights), abs=1e-12)
        assert r == pytest.approx(
            sum(weights.as_dict()[k] * v for k, v in info["reward_terms"].items())
        )
        if term or trunc:
            break


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize(
    "bad",
    [np.zeros(4), np.zeros((5, 1)), np.array([np.nan, 0, 0, 0, 0]), np.array([0, np.inf, 0, 0, 0])],
)
def test_bad_actions_raise(env_id: str, bad: np.ndarray) -> None:
    env = gym.make(env_id, disable_env_checker=True)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must"):
        env.unwrapped.step(bad)


def test_out_of_range_action_is_clipped_and_reported() -> None:
    env = gym.make("OCTScan-v0")
    env.reset(seed=0)
    q0 = env.unwrapped.sim.q_cmd.copy()
    _, _, _, _, info = env.step(np.array([1.0, 0.0, 0.0, -5.0, 0.0], dtype=np.float32))
    assert info["action_clipped"]
    np.testing.assert_allclose(info["action_clip"], [0.157 - 1.0, 0, 0, 5.0 - 2.0, 0], atol=1e-6)
    np.testing.assert_allclose(env.unwrapped.sim.q_cmd - q0, [0.157, 0, 0, -2.0, 0], atol=1e-6)
    _, _, _, _, info = env.step(np.zeros(5, dtype=np.float32))
    assert not info["action_clipped"]


def test_position_limits_are_enforced() -> None:
    env = gym.make("OCTScan-v0")
    env.reset(seed=0)
    for _ in range(80):
        _, _, term, _, _ = env.step(np.array([0.0, 0.0, 0.0, 2.0, 2.0], dtype=np.float32))
        if term:
            break
    q = env.unwrapped.sim.q_cmd
    assert q[3] <= 30.0 + 1e-9 and q[4] <= 30.0 + 1e-9


def test_reset_rejects_options_it_would_ignore() -> None:
    env = gym.make("OCTScan-v0")
    env.reset(seed=0, options={})  # the empty dict gymnasium's checker passes is fine
    with pytest.raises(ConfigError, match="takes no options"):
        env.reset(seed=0, options={"scenario": "random"})
    for bad in (3, "abc", ["scenario"]):  # not a mapping: one message, not a TypeError
        with pytest.raises(ConfigError, match="options must be a dict or None"):
            env.reset(seed=0, options=bad)


def test_step_before_reset() -> None:
    env = octscan_env.envs.OCTScanEnv()
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(5))


def test_info_contents_and_truncation_only_by_time_limit() -> None:
    env = gym.make("OCTScan-v0", schedule="gated", max_episode_steps=25)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    for _ in range(25):
        obs, _, term, trunc, info = env.step(np.zeros(5, dtype=np.float32))
        assert env.observation_space.contains(obs)
        assert not term
    assert trunc
    for key in (
        "errors",
        "reward_terms",
        "action_clipped",
        "target_index",
        "coverage",
        "indentation_mm",
        "safety_violation",
    ):
        assert key in info
    assert set(info["errors"]) >= {"orientation", "image_px", "depth_mm", "position_mm"}


def test_safety_violation_terminates() -> None:
    env = gym.make("OCTScan-v0")
    env.reset(seed=0)
    m = env.unwrapped.task.normals[0]
    terminated = False
    for _ in range(100):
        # push straight into the tissue along -m using the instrument Jacobian
        J = env.unwrapped.kin.jacobians(env.unwrapped.sim.q_cmd)["J_r"]
        dq = np.linalg.lstsq(J, -2.0 * m, rcond=None)[0]
        _, _, terminated, _, info = env.step(dq.astype(np.float32))
        if terminated:
            break
    assert terminated and info["safety_violation"] and info["indentation_mm"] > 3.0
    assert info["reward_terms"]["safety"] == -1.0


def test_render_rgb_array() -> None:
    env = gym.make("OCTScan-v0", render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.zeros(5, dtype=np.float32))
    img = env.render()
    assert img.dtype == np.uint8 and img.shape == (576, 720, 3) and img.std() > 0


@pytest.mark.parametrize("surface", ["plane", "cylinder"])
@pytest.mark.parametrize("path", ["circle", "line", "ellipse"])
def test_paths_and_surfaces_construct(surface: str, path: str) -> None:
    env = gym.make("OCTScan-v0", surface=surface, path=path)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)


def test_registered_via_module_prefix() -> None:
    env = gym.make("octscan_env:OCTScan-v0")
    assert env.spec.max_episode_steps == octscan_env.MAX_EPISODE_STEPS


def test_success_needs_the_path_covered_not_only_finished() -> None:
    """On the timed schedule the targets run to the path's end whatever the probe does: a random
    policy 'finishes' every path, but a success needs ``success_coverage`` of it scanned."""
    env = gym.make("OCTScan-v0", config={"path": {"n_samples": 10}})
    env.action_space.seed(0)
    env.reset(seed=0)
    while True:
        _, _, term, trunc, info = env.step(env.action_space.sample() * 0.0)
        if term or trunc:
            break
    assert info["path_finished"] and info["coverage"] < 0.95
    assert not info["is_success"]
    from baselines.rollout import run_episode
    from baselines.servo import QPVisualServo

    env = gym.make("OCTScan-v0")
    rec = run_episode(env, QPVisualServo.from_env(env), seed=0)
    assert rec.finished and rec.coverage >= 0.95 and rec.success


def test_a_path_longer_than_the_episode_warns_at_construction() -> None:
    """943 samples on the timed schedule need 973 steps, more than the registered 600."""
    path = {"kind": "circle", "radius": 30.0, "start_xy": [-30, 0], "spacing": 0.2}
    with pytest.warns(UserWarning, match="needs at least 973 steps, more than the registered 600"):
        gym.make("OCTScan-v0", path=path)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym.make("OCTScan-v0")  # the default path fits


def test_a_start_noise_that_lands_on_the_joint_limits_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"start_noise\[1\].*must be <= 1.0 rad"):
        gym.make("OCTScan-v0", config={"task": {"start_noise": [2.0, 3.0]}})


@pytest.mark.parametrize("bad", [{"seed": -1}, {"options": {"x": 1}}])
@pytest.mark.parametrize("env_id", IDS)
def test_a_failed_first_reset_leaves_a_usable_env(env_id: str, bad: dict) -> None:
    """gym.make's env: a first reset that raised, then a good one, then steps. Under gymnasium
    1.4's passive env checker every step after that raised a TypeError for good (the ids are
    registered without it; the env checks its own input, check_env is run above)."""
    env = gym.make(env_id)
    with pytest.raises((gym.error.Error, ValueError)):
        env.reset(**bad)
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        obs, *_ = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs)
    env.close()
