"""Stable-Baselines3 ``VecEnv`` over the native batched env (no per-env Python objects).

SB3 resets finished envs inside ``step`` and puts the last observation in
``infos[i]["terminal_observation"]``: that is gymnasium's ``SAME_STEP`` autoreset, so the adapter
drives an :class:`octscan_env.vector_env.OCTScanVectorEnv` built with that mode.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

from octscan_env.envs.vector_env import OCTScanVectorEnv
from octscan_env.errors import ConfigError

_INFO_KEYS = ("is_success", "coverage", "safety_violation", "path_finished")


class OCTScanSB3VecEnv(VecEnv):
    """SB3 view of an ``OCTScanVectorEnv`` in ``SAME_STEP`` autoreset mode."""

    def __init__(self, venv: OCTScanVectorEnv) -> None:
        if venv.metadata["autoreset_mode"] != AutoresetMode.SAME_STEP:
            raise ConfigError(
                "the SB3 adapter needs autoreset_mode=SAME_STEP; build the env with "
                "make_sb3_vec_env() or pass autoreset_mode=gymnasium.vector.AutoresetMode.SAME_STEP"
            )
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self._actions: np.ndarray | None = None

    def reset(self) -> VecEnvObs:
        seeds = self._seeds
        seed: list[int | None] | None = None if all(s is None for s in seeds) else list(seeds)
        obs, _ = self.venv.reset(seed=seed)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return {k: v.copy() for k, v in obs.items()}

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions).reshape(self.num_envs, -1)

    def step_wait(self) -> VecEnvStepReturn:
        assert self._actions is not None, "step_async() first"
        obs, reward, terminated, truncated, info = self.venv.step(self._actions)
        dones = terminated | truncated
        infos: list[dict[str, Any]] = [
            {k: info[k][i] for k in _INFO_KEYS} for i in range(self.num_envs)
        ]
        final = info.get("final_obs")
        for i in np.flatnonzero(dones):
            assert final is not None
            infos[i]["terminal_observation"] = {k: v[i] for k, v in final.items()}
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        obs_c = {k: v.copy() for k, v in obs.items()}
        return obs_c, reward.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def _indices(self, indices: VecEnvIndices) -> Sequence[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The batched env's attribute, once per requested index (shared by all sub-envs)."""
        value = getattr(self.venv, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **kwargs: Any
    ) -> list[Any]:
        out = getattr(self.venv, method_name)(*method_args, **kwargs)
        return [out for _ in self._indices(indices)]

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        return [False for _ in self._indices(indices)]


def make_sb3_vec_env(env_id: str, num_envs: int, **kwargs: Any) -> OCTScanSB3VecEnv:
    """``gym.make_vec(env_id, num_envs, vector_entry_point, SAME_STEP)`` wrapped for SB3."""
    venv = gym.make_vec(
        env_id,
        num_envs=num_envs,
        vectorization_mode="vector_entry_point",
        autoreset_mode=AutoresetMode.SAME_STEP,
        **kwargs,
    )
    assert isinstance(venv, OCTScanVectorEnv)
    return OCTScanSB3VecEnv(venv)


__all__ = ["OCTScanSB3VecEnv", "make_sb3_vec_env"]
