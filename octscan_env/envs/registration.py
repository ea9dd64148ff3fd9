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


def register_envs() -> None:
    """Register every preset once (importing :mod:`octscan_env` does it)."""
    for env_id, kwargs in PRESETS.items():
        if env_id not in registry:
            register(
                id=env_id,
                entry_point=ENTRY_POINT,
                max_episode_steps=MAX_EPISODE_STEPS,
                kwargs=dict(kwargs),
            )
