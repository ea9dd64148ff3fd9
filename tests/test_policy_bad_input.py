"""Policies refuse a non-finite or misshapen observation with ObservationError, and one bad
observation does not freeze them for the rest of the episode."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import octscan_env  # noqa: F401  (registers the ids)
from baselines.servo import QPVisualServo, ServoConfig
from octscan_env.errors import ObservationError


def _spoiled(obs: dict[str, np.ndarray], key: str, value: Any, index: Any = 0) -> dict:
    out = {k: np.array(v, dtype=float, copy=True) for k, v in obs.items()}
    out[key][index] = value
    return out


@pytest.mark.parametrize("paper", [False, True])
@pytest.mark.parametrize(
    ("key", "value"), [("normal", np.nan), ("q", np.inf), ("target_px", np.nan), ("q", np.nan)]
)
def test_a_non_finite_observation_is_refused_and_does_not_freeze_the_servo(
    paper: bool, key: str, value: float
) -> None:
    env = gym.make("OCTScan-v0", psi_deg=30.0)
    pol = QPVisualServo.from_env(env, config=ServoConfig.paper() if paper else None)
    obs, _ = env.reset(seed=0)
    with pytest.raises(ObservationError, match=f"observation\\['{key}'\\]"):
        pol.predict(_spoiled(obs, key, value))
    moved = 0.0
    for _ in range(10):  # the clean observations that follow: the servo moves again
        a, _ = pol.predict(obs)
        assert np.all(np.isfinite(a)) and not pol.last_info["solver_failed"]
        moved += float(np.abs(a).sum())
        obs, *_ = env.step(a)
    assert moved > 0


@pytest.mark.parametrize("name", ["qp", "qp-paper", "qp-play-estimator-safe", "batched"])
@pytest.mark.parametrize(
    "contact", [[np.nan] * 3, [0.0, 0.0, 0.0], [5.0, -3.0, 0.0], [0.5, 0.5, 0.0], [1.0, 1.0, 0.0]]
)
def test_a_contact_that_is_not_one_hot_is_refused(name: str, contact: list[float]) -> None:
    """argmax reads a NaN or all-zero contact as state I ("no tissue"), for which the servo
    approaches at full speed: in contact it drove the probe 1.9 mm in instead of 0.3 mm out."""
    from agents.benchmark import policy_factory

    if name == "batched":
        env = gym.make_vec("OCTScan-v0", num_envs=2, vectorization_mode="vector_entry_point")
        pol = QPVisualServo.from_env(env)
        index: Any = (1, slice(None))
    else:
        env = gym.make("OCTScanBacklash-v0" if "play" in name else "OCTScan-v0")
        pol = (
            QPVisualServo.from_env(env, config=ServoConfig.paper())
            if name == "qp-paper"
            else policy_factory(name)(env)
        )
        index = slice(None)
    obs, _ = env.reset(seed=0)
    with pytest.raises(ObservationError, match=r"observation\['contact'\].*(one-hot|non-finite)"):
        pol.predict(_spoiled(obs, "contact", contact, index))
    a, _ = pol.predict(obs)
    assert np.all(np.isfinite(a))


@pytest.mark.parametrize("gap", [np.nan, np.inf, -np.inf])
def test_a_non_finite_oct_gap_is_refused_by_the_safe_servo(gap: float) -> None:
    """The safety layer reads the gap for its indentation bound; the env caps a missing reading
    at GAP_CAP (10 mm), never NaN."""
    env = gym.make("OCTScan-v0")
    pol = QPVisualServo.from_env(env)
    obs, _ = env.reset(seed=0)
    with pytest.raises(
        ObservationError, match=r"observation\['oct_gap'\].*(must be finite|non-finite)"
    ):
        pol.predict(_spoiled(obs, "oct_gap", gap))
    assert np.all(np.isfinite(pol.predict(obs)[0]))


def test_the_servo_takes_robot_and_camera_configs() -> None:
    from octscan_env.config import CameraConfig
    from octscan_env.errors import ConfigError

    with pytest.raises(ConfigError, match=r"RobotConfig and a CameraConfig.*from_env"):
        QPVisualServo(None, CameraConfig())  # type: ignore[arg-type]


def test_a_zero_normal_is_refused() -> None:
    env = gym.make("OCTScan-v0")
    obs, _ = env.reset(seed=0)
    o = {k: np.array(v, dtype=float) for k, v in obs.items()}
    o["normal"][:] = 0.0
    with pytest.raises(ObservationError, match="finite, non-zero vector"):
        QPVisualServo.from_env(env).predict(o)


def test_the_single_servo_honours_episode_start() -> None:
    env = gym.make("OCTScan-v0")
    pol = QPVisualServo.from_env(env)
    obs, _ = env.reset(seed=0)
    first = pol.predict(obs)[0]
    for _ in range(5):
        obs, *_ = env.step(pol.predict(obs)[0])
    obs0, _ = env.reset(seed=0)
    again = pol.predict(obs0, episode_start=np.array([True]))[0]  # SB3's protocol
    assert np.array_equal(first, again)


def test_the_batched_servo_refuses_bad_rows_shapes_and_episode_starts() -> None:
    v = gym.make_vec("OCTScan-v0", num_envs=3, vectorization_mode="vector_entry_point")
    pol = QPVisualServo.from_env(v)
    obs, _ = v.reset(seed=0)
    clean = pol.predict(obs)[0]
    with pytest.raises(ObservationError, match="target_px"):
        pol.predict(_spoiled(obs, "target_px", np.inf, (2, 0)))
    pol.reset()
    assert np.array_equal(pol.predict(obs)[0], clean)  # no NaN left in a warm start
    single = {k: x[0] for k, x in obs.items()}
    with pytest.raises(ObservationError, match="batched servo of 3 envs"):
        pol.predict(single)
    with pytest.raises(ObservationError, match="batched servo of 3 envs"):
        pol.predict({k: x[:2] for k, x in obs.items()})
    with pytest.raises(ObservationError, match="must have shape"):
        pol.predict({**obs, "q": np.zeros((3, 4))})
    with pytest.raises(ObservationError, match="episode_start must be 3 booleans"):
        pol.predict(obs, episode_start=np.array([True]))


@pytest.mark.parametrize(
    "name",
    ["qp-inverse-backlash", "qp-adaptive-inverse", "qp-play-estimator", "qp-play-estimator-safe"],
)
def test_the_backlash_policies_check_their_input(name: str) -> None:
    from agents.benchmark import policy_factory

    env = gym.make("OCTScanBacklash-v0")
    pol = policy_factory(name)(env)
    obs, _ = env.reset(seed=0)
    with pytest.raises(ObservationError, match="q_cmd"):
        pol.predict(_spoiled(obs, "q_cmd", np.nan))
    with pytest.raises(ObservationError, match="lacks"):
        pol.predict({k: v for k, v in obs.items() if k != "q"})
    with pytest.raises(ObservationError):
        pol.predict(None)  # type: ignore[arg-type]
    with pytest.raises(ObservationError, match="single"):
        pol.predict({k: np.stack([v, v]) for k, v in obs.items()})
    a, _ = pol.predict(obs)  # the state was not touched: it acts as on a fresh start
    assert np.all(np.isfinite(a))


def test_a_trained_agent_refuses_a_non_finite_observation() -> None:
    from agents.residual import load_policy

    env = gym.make("OCTScanBacklash-v0")
    pol = load_policy("residual_sac", env)
    obs, _ = env.reset(seed=10_000)
    with pytest.raises(ObservationError, match="probe_px"):
        pol.predict(_spoiled(obs, "probe_px", np.nan))
    with pytest.raises(ObservationError, match="lacks"):
        pol.predict({k: v for k, v in obs.items() if k != "progress"})
    assert np.all(np.isfinite(pol.predict(obs)[0]))


def test_load_policy_refuses_another_env_id_unless_forced() -> None:
    from agents.errors import AgentMismatchError
    from agents.residual import load_policy

    with pytest.raises(AgentMismatchError, match="trained on OCTScanBacklash-v0, not OCTScan-v0"):
        load_policy("residual_sac", gym.make("OCTScan-v0"))  # the CLI's --force, as force=True
    assert load_policy("residual_sac", gym.make("OCTScan-v0"), force=True) is not None
    with pytest.raises(TypeError, match="path must be an agent name or a file path"):
        load_policy(None, gym.make("OCTScan-v0"))  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="env must be a gymnasium env"):
        load_policy("residual_sac", None)  # type: ignore[arg-type]


@pytest.mark.parametrize("env_id", ["OCTScan-v0", "Pendulum-v1"])
def test_the_backlash_compensators_refuse_an_env_without_backlash(env_id: str) -> None:
    from baselines.inverse_backlash import AdaptiveInverseBacklashServo, InverseBacklashServo
    from octscan_env.errors import ConfigError

    for cls in (InverseBacklashServo, AdaptiveInverseBacklashServo):
        with pytest.raises(ConfigError, match=r"compensates tendon backlash|needs one OCTScan env"):
            cls.from_env(gym.make(env_id))
