"""Batched env: bad constructor, reset and step inputs raise the single env's typed errors."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import octscan_env  # noqa: F401  (registers the ids)
from octscan_env.envs import vector_env
from octscan_env.envs.vector_env import OCTScanBacklashVectorEnv, OCTScanVectorEnv
from octscan_env.errors import ActionError, ConfigError

IDS = ("OCTScan-v0", "OCTScanBacklash-v0")


def _make(env_id: str = "OCTScan-v0", num_envs: Any = 3, **kwargs: Any) -> OCTScanVectorEnv:
    venv = gym.make_vec(
        env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs
    )
    assert isinstance(venv, OCTScanVectorEnv)
    return venv


@pytest.fixture(scope="module")
def venv() -> OCTScanVectorEnv:
    v = _make()
    v.reset(seed=0)
    return v


# ---------------------------------------------------------------- robot / sensing
@pytest.mark.parametrize(
    ("env_id", "robot"), [("OCTScanBacklash-v0", "ideal"), ("OCTScan-v0", "backlash")]
)
def test_robot_keyword_overrides_the_preset(env_id: str, robot: str) -> None:
    v = _make(env_id, 2, robot=robot)
    single = gym.make(env_id, robot=robot).unwrapped
    assert v.robot == v.cfg.robot_model == single.cfg.robot_model == robot
    assert v.cfg == single.cfg  # same robot defaults (schedule, noise, camera estimate)
    obs, info = v.reset(seed=4)
    assert ("backlash_widths" in info) == (robot == "backlash")
    ref, _ = single.reset(seed=4)
    for key, value in ref.items():
        np.testing.assert_allclose(obs[key][0], value, rtol=1e-6, atol=1e-5)


def test_robot_default_and_none_as_the_single_env() -> None:
    assert _make("OCTScanBacklash-v0", 2).cfg.robot_model == "backlash"
    assert OCTScanBacklashVectorEnv(2).robot == "backlash"
    single = gym.make("OCTScanBacklash-v0", robot=None).unwrapped
    assert _make("OCTScanBacklash-v0", 2, robot=None).robot == single.cfg.robot_model


@pytest.mark.parametrize("env_id", IDS)
def test_invalid_robot_raises_the_single_env_error(env_id: str) -> None:
    with pytest.raises(ConfigError, match=r"robot must be one of \['backlash', 'ideal'\]") as err:
        _make(env_id, 2, robot="nope")
    with pytest.raises(ConfigError) as ref:
        gym.make(env_id, robot="nope")
    assert str(err.value) == str(ref.value)


def test_config_robot_conflicting_with_the_id_as_the_single_env() -> None:
    kw = {"config": {"robot_model": "ideal"}}
    with pytest.raises(ConfigError, match="conflicts with robot='backlash'") as err:
        _make("OCTScanBacklash-v0", 2, **kw)
    with pytest.raises(ConfigError) as ref:
        gym.make("OCTScanBacklash-v0", **kw)
    assert str(err.value) == str(ref.value)
    assert _make("OCTScanBacklash-v0", 2, robot=None, **kw).robot == "ideal"


@pytest.mark.parametrize("env_id", IDS)
def test_sensing_errors(env_id: str) -> None:
    with pytest.raises(ConfigError, match=r"model sensing; use gym\.make for vision"):
        _make(env_id, 2, sensing="vision")
    with pytest.raises(ConfigError, match=r"model sensing; use gym\.make for vision"):
        _make(env_id, 2, config={"sensing": "vision"}, sensing=None)
    with pytest.raises(ConfigError, match=r"sensing must be one of \['model', 'vision'\]"):
        _make(env_id, 2, sensing="nope")


# ---------------------------------------------------------------- num_envs
@pytest.mark.parametrize("n", [1.5, True, False, "2", 0, -1, None, np.bool_(True), np.float64(2)])
def test_num_envs_must_be_a_positive_integer(n: Any) -> None:
    with pytest.raises(ConfigError, match="num_envs must be an integer >= 1, got"):
        _make(num_envs=n)


def test_absurd_num_envs_is_refused_before_allocating(monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(ConfigError, match="num_envs must be at most MAX_NUM_ENVS"):
        _make(num_envs=10**7)
    monkeypatch.setattr(vector_env, "_physical_memory", lambda: 10**9)  # a 1 GB machine
    with pytest.raises(ConfigError, match=r"num_envs=131072 needs about 1\.57 GB .* use fewer"):
        _make(num_envs=2**17)


@pytest.mark.parametrize("n", [np.int64(2), np.int32(2), np.uint8(2)])
def test_numpy_integer_num_envs(n: Any) -> None:
    v = _make(num_envs=n)
    assert v.num_envs == 2 and type(v.num_envs) is int
    obs, _ = v.reset(seed=0)
    assert v.observation_space.contains(obs)


# ---------------------------------------------------------------- actions
BAD_ACTIONS: list[Any] = [
    np.full((3, 5), "a"),
    np.full((3, 5), "1"),  # numeric strings are not numbers either (as for the single env)
    np.zeros((3, 5), dtype=complex),
    np.zeros((3, 5), dtype=object),
    np.full((3, 5), None),
    None,
    "a",
    [[0.0] * 5, [0.0] * 4, [0.0] * 5],  # ragged
    [[0.0] * 5] * 2,  # wrong shape
    [0.0] * 5,
    np.zeros(15),
]


@pytest.mark.parametrize("action", BAD_ACTIONS)
def test_bad_actions_raise_action_error(venv: OCTScanVectorEnv, action: Any) -> None:
    with pytest.raises(ActionError, match=r"actions must (be a \(3, 5\) array|have shape)"):
        venv.step(action)


def test_valid_action_types_step_identically() -> None:
    a = np.random.default_rng(0).uniform(-0.1, 0.1, (3, 5))
    a32 = a.astype(np.float32)
    pairs = [(a, a.tolist()), (a32.astype(float), a32), (np.ones((3, 5)), np.ones((3, 5), int))]
    for ref_action, action in pairs:
        ref, v = _make(), _make()
        ref.reset(seed=7)
        v.reset(seed=7)
        for x, y in zip(v.step(action)[:4], ref.step(ref_action)[:4], strict=True):
            for key in x if isinstance(x, dict) else [None]:
                np.testing.assert_array_equal(*((x[key], y[key]) if key else (x, y)))


# ---------------------------------------------------------------- seeds and options
@pytest.mark.parametrize(
    ("seed", "match"),
    [
        ("a", "Seed must be a python integer"),
        (1.5, "Seed must be a python integer"),
        (np.int64(1), "Seed must be a python integer"),
        (np.arange(3), "Seed must be a python integer"),
        (-1, "Seed must be greater or equal to zero"),
        ([1, 2, "x"], r"Seed must be a python integer.*seed\[2\]"),
        ([1, -2, 3], r"greater or equal to zero, actual value: -2 \(seed\[1\]"),
        ([1, 2], "one entry per env"),
    ],
)
def test_bad_seeds(venv: OCTScanVectorEnv, seed: Any, match: str) -> None:
    rngs = list(venv.rngs)
    with pytest.raises(ConfigError, match=match) as err:
        venv.reset(seed=seed)
    assert isinstance(err.value, gym.error.Error)  # as the single env's (gymnasium's) error
    assert all(a is b for a, b in zip(venv.rngs, rngs, strict=True))  # nothing reseeded


@pytest.mark.parametrize("options", [3, "reset_mask", [("reset_mask", None)], np.ones(3, bool)])
def test_bad_options(venv: OCTScanVectorEnv, options: Any) -> None:
    with pytest.raises(ConfigError, match=r"options must be a dict or None"):
        venv.reset(options=options)


def test_valid_seeds_and_options() -> None:
    v = _make()
    first, _ = v.reset(seed=5)
    for seed in ([5, 6, 7], (5, 6, 7), range(5, 8)):
        obs, _ = v.reset(seed=seed, options={})
        for key in obs:
            np.testing.assert_array_equal(obs[key], first[key])
    obs, _ = v.reset(seed=[None, 6, None], options=None)
    np.testing.assert_array_equal(obs["q"][1], first["q"][1])
    mask = np.array([False, True, False])
    obs, info = v.reset(seed=[0, 6, 0], options={"reset_mask": mask})
    np.testing.assert_array_equal(info["_target_index"], mask)
    np.testing.assert_array_equal(obs["q"][1], first["q"][1])


def test_step_before_reset_and_a_bad_autoreset_mode_are_the_single_envs_errors() -> None:
    v = gym.make_vec("OCTScan-v0", num_envs=2, vectorization_mode="vector_entry_point")
    with pytest.raises(gym.error.ResetNeeded, match="call reset"):
        v.step(np.zeros((2, 5)))
    with pytest.raises(ConfigError, match="autoreset_mode must be NEXT_STEP or SAME_STEP"):
        gym.make_vec(
            "OCTScan-v0", num_envs=2, vectorization_mode="vector_entry_point", autoreset_mode="x"
        )
