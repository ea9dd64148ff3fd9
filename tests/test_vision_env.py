"""OCTScanVision-v0: env checkers, image observations, determinism, pickling, render, closed loop."""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from gymnasium.wrappers import RescaleAction

import octscan_env
from baselines.servo import QPVisualServo
from octscan_env.errors import ConfigError

ENV_ID = "OCTScanVision-v0"


def _obs_equal(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_registered() -> None:
    assert ENV_ID in octscan_env.ENV_IDS
    env = gym.make(ENV_ID)
    assert env.spec is not None and env.spec.max_episode_steps == octscan_env.MAX_EPISODE_STEPS
    assert env.unwrapped.cfg.task.schedule == "gated"  # default schedule of this id
    assert gym.make(ENV_ID, schedule="timed").unwrapped.cfg.task.schedule == "timed"


def test_gymnasium_check_env() -> None:
    env = gym.make(ENV_ID, render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(env.unwrapped, skip_render_check=False)
    # the only advisory is the [-1, 1] action recommendation (physical units by design; see SPEC §8)
    assert all("symmetric and normalized" in str(w.message) for w in caught), [
        str(w.message) for w in caught
    ]


def test_sb3_check_env_without_warnings() -> None:
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        one = np.ones(5, dtype=np.float32)
        env = RescaleAction(gym.make(ENV_ID), -one, one)
        sb3_check_env(env, warn=True)


def test_image_observations() -> None:
    env = gym.make(ENV_ID, image_size=(72, 90))
    obs, _ = env.reset(seed=0)
    space = env.observation_space
    assert space["camera"].shape == (72, 90, 3) and space["camera"].dtype == np.uint8
    assert obs["camera"].shape == (72, 90, 3) and obs["camera"].dtype == np.uint8
    assert obs["oct"].shape == space["oct"].shape and obs["oct"].shape[2] == 1
    assert space.contains(obs)
    assert obs["camera"].std() > 10  # a real picture, not a blank
    with pytest.raises(ConfigError, match="image_size"):
        gym.make(ENV_ID, image_size=(20, 20))
    with pytest.raises(ConfigError, match="unknown"):
        gym.make(ENV_ID, vision={"not_a_key": 1})
    env2 = gym.make(ENV_ID, vision={"charuco_every": 5, "bscan": {"rows": 64}})
    assert env2.observation_space["oct"].shape == (64, 96, 1)


def test_seeded_determinism() -> None:
    envs = [gym.make(ENV_ID) for _ in range(2)]
    pols = [QPVisualServo.from_env(e) for e in envs]
    obs = [e.reset(seed=11)[0] for e in envs]
    assert _obs_equal(obs[0], obs[1])
    for _ in range(12):
        out = []
        for e, p, o in zip(envs, pols, obs, strict=True):
            a, _ = p.predict(o)
            out.append(e.step(a))
        obs = [out[0][0], out[1][0]]
        assert _obs_equal(obs[0], obs[1])
        assert out[0][1] == out[1][1]
    other = gym.make(ENV_ID).reset(seed=12)[0]
    assert not np.array_equal(other["oct"], envs[0].reset(seed=11)[0]["oct"])


def test_pickling_preserves_the_episode() -> None:
    env = gym.make(ENV_ID)
    pol = QPVisualServo.from_env(env)
    obs, _ = env.reset(seed=5)
    for _ in range(3):
        obs, *_ = env.step(pol.predict(obs)[0])
    clone = pickle.loads(pickle.dumps(env))
    a = pol.predict(obs)[0]
    o1 = env.step(a)[0]
    o2 = clone.step(a)[0]
    assert _obs_equal(o1, o2)


def test_render_overlay() -> None:
    env = gym.make(ENV_ID, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (576, 720, 3) and frame.dtype == np.uint8
    raw = env.unwrapped.sensing.last_reading.camera
    assert not np.array_equal(frame, raw)  # overlays drawn on a copy
    assert np.array_equal(raw, env.unwrapped.sensing.last_reading.camera)
    plain = gym.make(ENV_ID)
    plain.reset(seed=0)
    assert plain.render() is None


def test_features_come_from_the_images() -> None:
    """Vision features track the truth closely but are not the truth."""
    env = gym.make(ENV_ID)
    pol = QPVisualServo.from_env(env)
    obs, _ = env.reset(seed=2)
    base = env.unwrapped
    diffs = []
    for _ in range(30):
        obs, *_ = env.step(pol.predict(obs)[0])
        diffs.append(np.abs(base.features.q[:3] - base.state.q_true[:3]))
    d = np.array(diffs)
    assert d.max() > 0  # estimated, not copied
    assert d[:, 0].max() < 0.05 and d[:, 1].max() < 0.1 and d[:, 2].max() < 1.5


def test_closed_loop_circle_meets_targets() -> None:
    from baselines.perception_report import vision_closed_loop

    row = vision_closed_loop(episodes=2, seed=0)
    assert row["coverage"]["min"] >= 0.99
    assert row["safety_violations"] == 0
    assert row["image_px"]["avg"] <= 2.0 and row["image_px"]["max"] <= 10.0


def test_reset_reproduces_noisy_renders() -> None:
    """Sensor noise and specular spots come from the episode RNG: same seed, same frames."""
    kw = {"vision": {"render": {"noise_std": 2.0, "n_specular": 3}}}
    env = gym.make(ENV_ID, **kw)
    first = env.reset(seed=21)[0]
    env.step(np.zeros(5, dtype=np.float32))
    again = env.reset(seed=21)[0]
    fresh = gym.make(ENV_ID, **kw).reset(seed=21)[0]
    assert _obs_equal(first, again) and _obs_equal(first, fresh)
    assert not np.array_equal(first["camera"], env.reset(seed=22)[0]["camera"])


def test_perception_report_meets_targets() -> None:
    from baselines.perception_report import perception_report

    rep = perception_report(episodes=1, seed=0)
    assert rep["contact_accuracy"] >= 0.99
    assert rep["normal_deg"]["median"] <= 1.0
    assert rep["marker_px_raw"]["p95"] <= 1.0
    occ = rep["occlusion"]
    assert occ["frames"] == 10 and occ["tip_detections_missed"] == 10
    assert occ["max_kalman_error_px"] < 5.0
    confusion = np.array(rep["contact_confusion"])
    assert confusion.sum() == rep["marker_px_filtered"]["n"] // 2


@pytest.mark.slow
def test_bench_vision_reports_speed_and_the_accuracy_it_must_keep() -> None:
    from baselines.bench_vision import bench_vision

    out = bench_vision(runs=1, steps=20, pin=False, accuracy_episodes=1)
    assert out["closed_loop_steps_per_cpu_s"] > 0 and "tracking" in out["stage_latency_ms"]
    assert out["closed_loop_steps_per_s_no_image"] > 0 and out["closed_loop_x_pendulum"] > 0
    acc = out["accuracy"]
    assert acc["image_px_mean"] < 1.0 and acc["contact_accuracy"] > 0.95  # README: 0.28 px, 99 %
    # the same loop on the fastest solver: timed, and its accuracy the default's (same QPs)
    assert out["fast_solver"] == "daqp" and out["closed_loop_fast_solver_x_pendulum"] > 0
    fast = out["accuracy_fast_solver"]
    assert abs(fast["image_px_mean"] - acc["image_px_mean"]) < 0.1, (fast, acc)


def test_bench_vision_rejects_an_unknown_fast_solver() -> None:
    from baselines.bench_vision import bench_vision

    with pytest.raises(ValueError, match="fast_solver must be one of"):
        bench_vision(runs=1, steps=1, pin=False, fast_solver="osqp")


@pytest.mark.parametrize("env_id", ["OCTScanVision-v0", "OCTScanBacklashVision-v0"])
def test_an_observation_without_the_image_has_the_same_episode(env_id: str) -> None:
    """``vision.image_observation=False`` drops the ``camera`` key and nothing else: the same
    features, B-scans, rewards and renders as the default env, step for step."""
    kw = {"config": {"vision": {"image_observation": False}}}
    full, lean = (
        gym.make(env_id, render_mode="rgb_array"),
        gym.make(env_id, render_mode="rgb_array", **kw),
    )
    assert "camera" in full.observation_space.spaces
    assert set(lean.observation_space.spaces) == set(full.observation_space.spaces) - {"camera"}
    pol = QPVisualServo.from_env(full)
    o_full, _ = full.reset(seed=3)
    o_lean, _ = lean.reset(seed=3)
    for step in range(25):
        assert lean.observation_space.contains(o_lean)
        assert all(np.array_equal(o_lean[k], o_full[k]) for k in o_lean), step
        a, _ = pol.predict(o_full)
        o_full, r_full, *_ = full.step(a)
        o_lean, r_lean, *_ = lean.step(a)
        assert r_lean == r_full
    assert np.array_equal(full.render(), lean.render())


def test_the_env_checkers_pass_without_the_image() -> None:
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    kw = {"config": {"vision": {"image_observation": False}}}
    env = gym.make(ENV_ID, render_mode="rgb_array", **kw)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(env.unwrapped, skip_render_check=False)
    assert all("symmetric and normalized" in str(w.message) for w in caught), [
        str(w.message) for w in caught
    ]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        one = np.ones(5, dtype=np.float32)
        sb3_check_env(RescaleAction(gym.make(ENV_ID, **kw), -one, one), warn=True)


@pytest.mark.parametrize("env_id", ["OCTScanVision-v0", "OCTScanBacklashVision-v0"])
@pytest.mark.parametrize(
    "kwargs",
    [
        {"dropout_prob": 0.5},
        {"psi_deg": 62.0},
        {"pixel_noise": 2.0},
        {"q_noise": [0.01, 0.01, 0.1, 0.1, 0.1]},
        {"camera_estimate": "commanded"},
        {"config": {"perception": {"gap_noise": 0.1, "contact_flip_prob": 0.1}}},
    ],
)
def test_vision_refuses_the_model_sensing_disturbances(env_id: str, kwargs: dict) -> None:
    """The perception model's disturbances do not reach the vision pipeline (it measures the
    rendered images): set on a vision id they raise, naming the field and what to use instead,
    rather than being ignored (dropout_prob=0.5 used to keep every detection)."""
    field = next(iter(kwargs.get("config", {}).get("perception", kwargs)))
    with pytest.raises(ConfigError, match=rf"{field}=.*model-sensing disturbances.*noise_std"):
        gym.make(env_id, **kwargs)


@pytest.mark.parametrize("env_id", ["OCTScan-v0", "OCTScanBacklash-v0"])
@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"image_size": (72, 90)}, "image_size"),
        ({"config": {"vision": {"render": {"noise_std": 3.0}}}}, r"render\.noise_std"),
        ({"config": {"vision": {"charuco_every": 5}}}, "charuco_every"),
        ({"config": {"vision": {"charuco_motion": 2.0}}}, "charuco_motion"),
    ],
)
def test_model_sensing_refuses_the_vision_pipelines_settings(
    env_id: str, kwargs: dict, field: str
) -> None:
    """The reverse: model sensing renders no image, so a ``vision`` setting raises, naming the
    field, rather than being ignored; the robot's own resolved ``charuco_motion`` and
    ``image_observation`` (no image either way) are accepted."""
    with pytest.raises(ConfigError, match=rf"vision {field}=.*sensing='vision'"):
        gym.make(env_id, **kwargs)
    own = gym.make(env_id).unwrapped.cfg.vision.charuco_motion
    env = gym.make(env_id, config={"vision": {"charuco_motion": own, "image_observation": False}})
    assert "camera" not in env.observation_space.spaces
    env.close()


def test_vision_accepts_its_own_disturbances_and_the_unset_model_ones() -> None:
    """psi_deg=0 (unset) and the rendered image's own noise are fine on a vision id."""
    env = gym.make(
        "OCTScanVision-v0", psi_deg=0.0, config={"vision": {"render": {"noise_std": 3.0}}}
    )
    obs, _ = env.reset(seed=0)
    assert obs["camera"].shape == (144, 180, 3)
    env.close()
