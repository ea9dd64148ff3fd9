"""Actions that are not 5 finite real numbers raise the env's ActionError (a ValueError)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import octscan_env  # noqa: F401  (registers the ids)
from octscan_env.errors import ActionError

BAD_ACTIONS: dict[str, Any] = {
    "complex array": np.zeros(5, dtype=complex),
    "complex list": [1j, 0, 0, 0, 0],
    "list of strings": ["0.1"] * 5,
    "string array": np.array(["a"] * 5),
    "object array": np.array([0.1, "x", 0, 0, 0], dtype=object),
    "ragged list": [[0.1], [0.1, 0.2]],
    "None": None,
    "dict": {"d_alpha": 0.1},
    "bytes": b"abcde",
    "NaN": [np.nan] * 5,
    "inf": [0.0, np.inf, 0.0, 0.0, 0.0],
    "4 numbers": [0.0] * 4,
    "5x1": np.zeros((5, 1)),
}


@pytest.mark.parametrize("env_id", ["OCTScan-v0", "OCTScanBacklash-v0"])
@pytest.mark.parametrize("name", sorted(BAD_ACTIONS))
def test_bad_action_raises_action_error(env_id: str, name: str) -> None:
    env = gym.make(env_id)
    env.reset(seed=0)
    with pytest.raises(ActionError):
        env.unwrapped.step(BAD_ACTIONS[name])
    obs, reward, *_ = env.unwrapped.step(np.zeros(5))  # the env is still usable
    assert np.isfinite(reward) and env.observation_space.contains(obs)
