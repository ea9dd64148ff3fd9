"""The registered ids: presets of the one composed :class:`~octscan_env.envs.octscan.OCTScanEnv`."""

from __future__ import annotations

from typing import Any

from gymnasium.envs.registration import register, registry

MAX_EPISODE_STEPS = 600
ENTRY_POINT = "octscan_env.envs.octscan:OCTScanEnv"

# id -> gym.make kwargs of the preset
PRESETS: dict[str, dict[str, Any]] = {
    "OCTScan-v0": {"robot": "ideal", "sensing": "model"},
    "OCTScanVision-v0": {"robot": "ideal", "sensing": "vision"},
    "OCTScanBacklash-v0": {"robot": "backlash", "sensing": "model"},
    "OCTScanBacklashVision-v0": {"robot": "backlash", "sensing": "vision"},
}
ENV_IDS: tuple[str, ...] = tuple(PRESETS)
# native batched envs (gym.make_vec(..., vectorization_mode="vector_entry_point")), model sensing
VECTOR_ENTRY_POINTS: dict[str, str] = {
    "OCTScan-v0": "octscan_env.envs.vector_env:OCTScanVectorEnv",
    "OCTScanBacklash-v0": "octscan_env.envs.vector_env:OCTScanBacklashVectorEnv",
}


def register_envs() -> None:
    """Register every preset once (importing :mod:`octscan_env` does it)."""
    for env_id, kwargs in PRESETS.items():
        if env_id not in registry:
            register(
                id=env_id,
                entry_point=ENTRY_POINT,
                vector_entry_point=VECTOR_ENTRY_POINTS.get(env_id),
                max_episode_steps=MAX_EPISODE_STEPS,
                # gymnasium 1.4's PassiveEnvChecker sets its "checked" flags before the call it
                # checks: after a first reset that raised (a bad seed, an option, a random scene
                # with no feasible draw) every later step raised a TypeError, even after a good
                # reset. The env checks its own actions, options and observations, and the tests
                # run gymnasium's and SB3's check_env; gym.make(ID, disable_env_checker=False)
                # still wraps it.
                disable_env_checker=True,
                kwargs=dict(kwargs),
            )
