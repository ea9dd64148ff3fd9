"""Residual wrapper, ResidualPolicy / load_policy, training end to end, results table."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import octscan_env  # noqa: F401
from agents.agent_file import AgentFileError, PickleRefusedError
from agents.residual import (
    ResidualFeatures,
    ResidualPolicy,
    ResidualWrapper,
    compose_action,
    load_policy,
)
from baselines.servo import QPVisualServo

pytest.importorskip("stable_baselines3")

MODEL = (
    Path(__file__).resolve().parents[1] / "agents" / "models" / "residual_sac_backlash.agent.zip"
)
DQ_MAX = np.array([0.157, 0.157, 2.0, 2.0, 2.0])


def test_agents_package_imports_no_torch() -> None:
    import subprocess
    import sys

    code = "import sys, agents; assert 'torch' not in sys.modules and 'stable_baselines3' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_wrapper_spaces() -> None:
    env = ResidualWrapper(gym.make("OCTScanBacklash-v0"), scale=0.3)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (5,), np.float32)
    assert isinstance(env.observation_space, gym.spaces.Dict)
    assert "base_action" in env.observation_space.spaces
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    pure = ResidualWrapper(gym.make("OCTScanBacklash-v0"), residual=False)
    assert "base_action" not in pure.observation_space.spaces
    obs, _ = pure.reset(seed=0)
    assert pure.observation_space.contains(obs)


def test_base_action_in_obs_is_the_qp_action() -> None:
    raw = gym.make("OCTScanBacklash-v0")
    env = ResidualWrapper(gym.make("OCTScanBacklash-v0"))
    obs, _ = env.reset(seed=4)
    raw_obs, _ = raw.reset(seed=4)
    qp = QPVisualServo.from_env(raw)
    a, _ = qp.predict(raw_obs)
    np.testing.assert_allclose(obs["base_action"], a / DQ_MAX, atol=1e-5)


def test_zero_residual_is_the_qp_servo() -> None:
    env = ResidualWrapper(gym.make("OCTScanBacklash-v0"))
    raw = gym.make("OCTScanBacklash-v0")
    qp = QPVisualServo.from_env(raw)
    env.reset(seed=2)
    raw_obs, _ = raw.reset(seed=2)
    for _ in range(20):
        env.step(np.zeros(5, dtype=np.float32))
        a, _ = qp.predict(raw_obs)
        raw_obs, *_ = raw.step(a)
        np.testing.assert_allclose(env.unwrapped.state.tip, raw.unwrapped.state.tip, atol=1e-6)


def test_compose_action_scale_and_clipping() -> None:
    q_cmd = np.array([0.0, 0.0, 50.0, 0.0, 0.0])
    q_min, q_max = np.array([-4.71, -2.1, 0.0, -30, -30]), np.array([6.28, 2.1, 100.0, 30, 30])
    base = np.array([0.1, 0.0, 0.0, 0.0, 0.0])
    dq = compose_action(np.array([0.5, 0, 0, 0, 0]), base, 0.2, q_cmd, DQ_MAX, q_min, q_max)
    assert dq[0] == pytest.approx(0.1 + 0.2 * 0.5 * 0.157)
    dq = compose_action(
        np.array([1.0, 1.0, 0, 0, 0]),
        np.array([0.157, 0, 0, 0, 0]),
        0.5,
        q_cmd,
        DQ_MAX,
        q_min,
        q_max,
    )
    assert dq[0] == pytest.approx(0.157)  # velocity limit
    # actions beyond [-1, 1] are clipped first
    dq = compose_action(np.array([0, 0, 0, 5.0, 0]), np.zeros(5), 0.5, q_cmd, DQ_MAX, q_min, q_max)
    assert dq[3] == pytest.approx(1.0)
    # position limit: insertion cannot go below 0
    dq = compose_action(
        np.array([0, 0, -1.0, 0, 0]), None, 1.0, np.array([0, 0, 0.5, 0, 0]), DQ_MAX, q_min, q_max
    )
    assert dq[2] == pytest.approx(-0.5)
    with pytest.raises(ValueError, match="shape"):
        compose_action(np.zeros(4), None, 1.0, q_cmd, DQ_MAX, q_min, q_max)
    with pytest.raises(ValueError, match="finite"):
        compose_action(np.array([np.nan, 0, 0, 0, 0]), None, 1.0, q_cmd, DQ_MAX, q_min, q_max)


def test_wrapper_bad_arguments() -> None:
    with pytest.raises(ValueError, match="scale"):
        ResidualWrapper(gym.make("OCTScanBacklash-v0"), scale=0.0)
    with pytest.raises(ValueError, match="residual_penalty"):
        ResidualWrapper(gym.make("OCTScanBacklash-v0"), residual_penalty=-1.0)
    env = ResidualWrapper(gym.make("OCTScanBacklash-v0"))
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(5))


def test_features_play_state_follows_commands() -> None:
    env = gym.make("OCTScanBacklash-v0")
    feats = ResidualFeatures(env, with_base_action=False)
    obs, _ = env.reset(seed=0)
    f0 = feats(obs)
    np.testing.assert_array_equal(f0["play_state"], 0.0)
    for _ in range(3):
        obs, *_ = env.step(np.array([0.1, 0, 0, 0, 0], dtype=np.float32))
        f = feats(obs)
    assert f["play_state"][0] == pytest.approx(1.0)  # pushed past the reference band: on its edge
    obs, *_ = env.step(np.array([-0.02, 0, 0, 0, 0], dtype=np.float32))
    f = feats(obs)
    assert 0.0 < f["play_state"][0] < 1.0  # reversal: inside the band


class _ConstModel:
    """Stands in for an SB3 model: a fixed residual (the pipeline under test is ours)."""

    def __init__(self, a: np.ndarray) -> None:
        self.a = np.asarray(a, dtype=np.float32)

    def predict(self, obs: dict, deterministic: bool = True) -> tuple[np.ndarray, None]:
        assert "base_action" in obs
        return self.a.copy(), None


def test_residual_policy_on_raw_env_matches_wrapper() -> None:
    a = np.array([0.2, -0.1, 0.0, 0.3, -0.2], dtype=np.float32)
    wrapped = ResidualWrapper(gym.make("OCTScanBacklash-v0"), scale=0.4)
    raw = gym.make("OCTScanBacklash-v0")
    pol = ResidualPolicy(_ConstModel(a), raw, scale=0.4, residual=True)
    wrapped.reset(seed=9)
    r_obs, _ = raw.reset(seed=9)
    pol.reset()
    for _ in range(25):
        *_, w_info = wrapped.step(a)
        dq, _ = pol.predict(r_obs)
        np.testing.assert_allclose(dq, w_info["applied_action"], atol=1e-6)
        r_obs, *_ = raw.step(dq)
    np.testing.assert_allclose(raw.unwrapped.state.tip, wrapped.unwrapped.state.tip, atol=1e-6)


# ----------------------------------------------------------------------------- committed model
def test_committed_model_metadata() -> None:
    from agents.agent_file import read_metadata

    assert MODEL.exists(), f"{MODEL} is missing"
    meta = read_metadata(MODEL)
    assert (
        meta["algo"] == "sac"
        and meta["env_id"] == "OCTScanBacklash-v0"
        and meta["residual"] is True
    )
    for key in ("command", "seed", "timesteps", "wall_time_s", "scale"):
        assert key in meta
    assert MODEL.stat().st_size < 5 * 2**20
    assert MODEL.with_name("residual_sac_backlash_curve.png").exists()


def test_committed_model_loads_and_predicts() -> None:
    env = gym.make("OCTScanBacklash-v0")
    pol = load_policy(MODEL, env)
    obs, _ = env.reset(seed=10_000)
    dq, _ = pol.predict(obs)
    assert dq.shape == (5,) and dq.dtype == np.float32
    assert np.all(np.abs(dq) <= DQ_MAX + 1e-6)
    obs, *_ = env.step(dq)


def test_seeded_evaluation_is_deterministic() -> None:
    """Same seed, same episode, bit for bit: fresh policies, and a policy reused after another episode."""
    from baselines.rollout import run_episode

    env = gym.make("OCTScanBacklash-v0")
    pol = load_policy(MODEL, env)
    a = run_episode(env, pol, 10_003, max_steps=80)
    run_episode(env, pol, 10_004, max_steps=30)
    b = run_episode(env, pol, 10_003, max_steps=80)
    c = run_episode(env, load_policy(MODEL, env), 10_003, max_steps=80)
    assert a.errors["image_px"] == b.errors["image_px"] == c.errors["image_px"]
    assert a.steps == b.steps == c.steps
    d = run_episode(env, pol, 10_005, max_steps=80)
    assert d.errors["image_px"] != a.errors["image_px"]


def test_load_policy_errors(tmp_path: Path) -> None:
    env = gym.make("OCTScanBacklash-v0")
    with pytest.raises(FileNotFoundError, match="no model"):
        load_policy(tmp_path / "none.zip", env)
    (tmp_path / "m.zip").write_bytes(b"")
    with pytest.raises(AgentFileError, match="not a zip"):
        load_policy(tmp_path / "m.zip", env)


# ----------------------------------------------------------------------------- training
def test_train_rejects_bad_arguments(tmp_path: Path) -> None:
    from agents.train import load_config, train

    with pytest.raises(ValueError, match="algo"):
        train("a2c", timesteps=10, out_dir=tmp_path)
    with pytest.raises(ValueError, match="held-out"):
        train("sac", timesteps=10, seed=10_000, out_dir=tmp_path)
    with pytest.raises(ValueError, match="threads must be an int >= 1"):
        train("sac", timesteps=10, out_dir=tmp_path, threads=0)
    assert not any(tmp_path.iterdir())  # nothing written by a refused call
    bad = tmp_path / "bad.yaml"
    bad.write_text("learning_rate: 0.1\n")
    with pytest.raises(ValueError, match="unknown TrainConfig keys"):
        load_config(bad, "sac")


def test_seed_range_wrapper_keeps_training_seeds_below_held_out() -> None:
    from agents.train import SeedRangeWrapper

    env = SeedRangeWrapper(gym.make("OCTScanBacklash-v0"), 0, 9_000, seed=1)
    seeds = []
    for _ in range(5):
        _, info = env.reset()
        seeds.append(info["env_seed"])
    assert all(0 <= s < 9_000 for s in seeds) and len(set(seeds)) == 5
    cyc = SeedRangeWrapper(gym.make("OCTScanBacklash-v0"), 9_000, 10_000, seed=0, cycle=2)
    assert [cyc.reset()[1]["env_seed"] for _ in range(4)] == [9_000, 9_001, 9_000, 9_001]


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["sac", "ppo"])
def test_short_training_end_to_end(tmp_path: Path, algo: str) -> None:
    from agents.train import train

    cfg = tmp_path / "tiny.yaml"
    extra = (
        "  learning_starts: 50\n  batch_size: 32\n"
        if algo == "sac"
        else "  n_steps: 64\n  batch_size: 32\n  n_epochs: 1\n"
    )
    cfg.write_text(
        "policy_kwargs:\n  net_arch: [16, 16]\neval_freq: 100\nn_eval_episodes: 1\ncheckpoint_freq: 100\n"
        "env_kwargs:\n  config:\n    task:\n      schedule: gated\n    path:\n      n_samples: 10\n"
        f"algo_kwargs:\n{extra}"
    )
    path = train(
        algo,
        "OCTScanBacklash-v0",
        200,
        seed=3,
        config_path=cfg,
        out_dir=tmp_path,
        progress_bar=False,
    )
    assert path.exists()
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["timesteps"] >= 200 and meta["algo"] == algo
    assert path.with_name(path.stem + "_curve.png").exists()
    assert list((tmp_path / f"{path.stem}_run" / "checkpoints").glob("*.zip"))
    env = gym.make("OCTScanBacklash-v0", config={"path": {"n_samples": 10}})
    with pytest.raises(PickleRefusedError):
        load_policy(path, env)  # the SB3 checkpoint is pickled
    pol = load_policy(path.with_name(path.stem + ".agent.zip"), env)
    obs, _ = env.reset(seed=10_000)
    dq, _ = pol.predict(obs)
    assert np.all(np.isfinite(dq))
    # resume from the last checkpoint
    ckpt = sorted((tmp_path / f"{path.stem}_run" / "checkpoints").glob("*steps.zip"))[-1]
    path2 = train(
        algo,
        "OCTScanBacklash-v0",
        300,
        seed=3,
        config_path=cfg,
        out_dir=tmp_path / "resumed",
        resume=ckpt,
        progress_bar=False,
        trust_pickle=True,  # our own checkpoint
    )
    assert json.loads(path2.with_suffix(".json").read_text())["timesteps"] >= 300


def test_backlash_results_table() -> None:
    from agents.results import backlash_results

    res = backlash_results(episodes=2, seed=10_000, models={})
    assert set(res["rows"]) == {
        "QP (paper servo, safety=False)",
        "QP (default ServoConfig, safety layer)",
        "QP + inverse backlash (true widths)",
        "QP + adaptive inverse backlash (estimated widths)",
        "QP + adaptive inverse + image filter (classical, no privileged info)",
        "QP + play-aware estimate + inverse (classical, no privileged info)",
        "QP + play-aware estimate + fused image measurement + inverse (classical)",
    }
    assert "| QP (paper servo, safety=False) |" in res["markdown"]
    with pytest.raises(ValueError, match="held out"):
        backlash_results(episodes=2, seed=5)


def test_features_do_not_depend_on_the_gate() -> None:
    """The image-error feature has a fixed 10 px scale: agents trained with one e_i,t see the
    same inputs under another (the default gate moved from 10 to 7.9 px)."""
    from agents.residual import FEATURE_PX

    feats = []
    for gate in (7.9, 10.0, 25.0):
        env = gym.make("OCTScanBacklash-v0", config={"task": {"e_i_threshold": gate}})
        obs, _ = env.reset(seed=7)
        feats.append(ResidualFeatures(env, with_base_action=False)(obs)["image_error"])
    for f in feats[1:]:
        np.testing.assert_array_equal(f, feats[0])
    raw = obs["probe_px"] - obs["target_px"]
    np.testing.assert_allclose(feats[0], raw / FEATURE_PX, rtol=1e-6)


def test_inverse_backlash_corrects_the_camera_only_for_an_encoder_estimate() -> None:
    from baselines.inverse_backlash import AdaptiveInverseBacklashServo, InverseBacklashServo

    board = gym.make("OCTScanBacklash-v0")
    encoders = gym.make("OCTScanBacklash-v0", camera_estimate="commanded")
    assert not InverseBacklashServo.from_env(board).correct_camera
    assert InverseBacklashServo.from_env(encoders).correct_camera
    assert AdaptiveInverseBacklashServo.from_env(board)._n_seen == 5  # camera play observed
    assert AdaptiveInverseBacklashServo.from_env(encoders)._n_seen == 3


def test_relative_features_do_not_see_the_scene() -> None:
    """features="relative": only errors, lags and actions; the same probe error on two scenes
    (default plane, a tilted one) gives the same inputs although q, pixels and normals differ."""
    from agents.residual import RELATIVE_KEYS

    full = ResidualWrapper(gym.make("OCTScanBacklash-v0"))
    rel = ResidualWrapper(gym.make("OCTScanBacklash-v0"), features="relative")
    assert set(rel.observation_space.spaces) == set(RELATIVE_KEYS)
    assert set(rel.observation_space.spaces) < set(full.observation_space.spaces)
    obs, _ = rel.reset(seed=3)
    assert rel.observation_space.contains(obs)
    env = gym.make("OCTScanBacklash-v0")
    raw, _ = env.reset(seed=3)
    feats = ResidualFeatures(env, with_base_action=False, features="relative")
    moved = {**raw, "q": raw["q"] + 0.1, "q_cmd": raw["q_cmd"] + 0.1, "normal": -raw["normal"]}
    moved["tip_px"] = raw["tip_px"] + 50.0
    a, b = feats(raw), ResidualFeatures(env, with_base_action=False, features="relative")(moved)
    for k in ("gap", "image_error", "preview", "contact"):
        np.testing.assert_allclose(a[k], b[k], atol=1e-5)
    with pytest.raises(ValueError, match="features must be one of"):
        ResidualFeatures(env, features="absolute")


def test_an_agent_remembers_its_feature_set(tmp_path: Path) -> None:
    """load_policy builds the features the agent was trained with (metadata "features")."""
    from stable_baselines3 import SAC

    from agents.agent_file import save_agent

    env = gym.make("OCTScanBacklash-v0")
    wrapped = ResidualWrapper(gym.make("OCTScanBacklash-v0"), features="relative")
    model = SAC("MultiInputPolicy", wrapped, policy_kwargs={"net_arch": [8]}, seed=0)
    meta = {"env_id": "OCTScanBacklash-v0", "residual": True, "scale": 0.1, "features": "relative"}
    path = save_agent(model, tmp_path / "rel.agent.zip", meta)
    pol = load_policy(path, env)
    assert pol.features.feature_set == "relative"
    obs, _ = env.reset(seed=0)
    a, _ = pol.predict(obs)
    assert a.shape == (5,) and np.all(np.isfinite(a))


def test_history_features_hold_the_last_image_errors_and_increments() -> None:
    """features="history": the last HISTORY (image error, applied increment) pairs, oldest first,
    the present repeated at an episode's start, cleared by reset."""
    from agents.residual import HISTORY

    env = gym.make("OCTScanBacklash-v0")
    feats = ResidualFeatures(env, with_base_action=False, features="history")
    assert feats.space["image_error_history"].shape == (2 * HISTORY,)
    assert feats.space["action_history"].shape == (5 * HISTORY,)
    obs, _ = env.reset(seed=2)
    seen = []
    first = feats(obs)
    np.testing.assert_allclose(first["image_error_history"], np.tile(first["image_error"], HISTORY))
    seen.append(first)
    rng = np.random.default_rng(0)
    for _ in range(HISTORY + 1):
        obs, *_ = env.step(rng.uniform(-1, 1, 5).astype(np.float32) * DQ_MAX.astype(np.float32))
        seen.append(feats(obs))
    last = seen[-1]
    past = np.concatenate([f["image_error"] for f in seen[-1 - HISTORY : -1]])
    np.testing.assert_allclose(last["image_error_history"], past, atol=1e-6)
    acts = np.concatenate([f["prev_action"] for f in seen[-1 - HISTORY : -1]])
    np.testing.assert_allclose(last["action_history"], acts, atol=1e-6)
    feats.reset()
    again = feats(obs)
    np.testing.assert_allclose(again["image_error_history"], np.tile(again["image_error"], HISTORY))


@pytest.mark.parametrize("features", ["full", "relative", "history"])
def test_flat_features_are_the_dict_features_flattened(features: str) -> None:
    """flat=True: the same numbers as gymnasium's flatten of the Dict features, step by step."""
    env = gym.make("OCTScanBacklash-v0")
    d = ResidualFeatures(env, features=features)
    f = ResidualFeatures(env, features=features, flat=True)
    assert f.space == gym.spaces.flatten_space(d.space)
    assert f.keys == tuple(d.space.spaces)
    obs, _ = env.reset(seed=4)
    rng = np.random.default_rng(1)
    for _ in range(30):
        base = rng.uniform(-1, 1, 5) * DQ_MAX
        flat = f(obs, base)
        assert flat.dtype == np.float32 and f.space.contains(flat)
        np.testing.assert_array_equal(flat, gym.spaces.flatten(d.space, d(obs, base)))
        obs, *_ = env.step(base.astype(np.float32))


def test_flat_feature_agent_trains_saves_and_loads(tmp_path: Path) -> None:
    """flat_features: true trains an MlpPolicy, records it, and load_policy rebuilds flat inputs
    that give the wrapper's actions on the raw env."""
    from agents.agent_file import read_metadata
    from agents.train import load_config, make_wrapped_env, train

    cfg = tmp_path / "flat.yaml"
    cfg.write_text(
        "flat_features: true\npolicy_kwargs:\n  net_arch: [16, 16]\neval_freq: 100\n"
        "n_eval_episodes: 1\ncheckpoint_freq: 100\nenv_kwargs:\n  config:\n    path:\n"
        "      n_samples: 10\nalgo_kwargs:\n  learning_starts: 50\n  batch_size: 32\n"
    )
    path = train("sac", "OCTScanBacklash-v0", 150, seed=1, config_path=cfg, out_dir=tmp_path)
    agent = path.with_name(path.stem + ".agent.zip")
    meta = read_metadata(agent)
    assert meta["flat_features"] is True and meta["policy_class"] == "MlpPolicy"
    assert meta["observation_space"]["type"] == "Box"
    assert meta["feature_keys"][0] == "base_action"  # the flat layout's order, recorded
    env = gym.make("OCTScanBacklash-v0", config={"path": {"n_samples": 10}})
    pol = load_policy(agent, env)
    assert pol.features.flat
    wrapped = make_wrapped_env("OCTScanBacklash-v0", load_config(cfg, "sac"))
    w_obs, _ = wrapped.reset(seed=10_000)
    obs, _ = env.reset(seed=10_000)
    for _ in range(5):
        dq, _ = pol.predict(obs)
        a, _ = pol.model.predict(w_obs, deterministic=True)
        w_obs, _, _, _, info = wrapped.step(a)
        np.testing.assert_allclose(info["applied_action"], dq, rtol=1e-6, atol=1e-7)
        obs, *_ = env.step(dq)
