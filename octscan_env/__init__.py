"""octscan_env: STRAS + OCT probe simulator and Gymnasium environments.

Importing the package registers the environment ids listed in :data:`ENV_IDS`.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from octscan_env.config import EnvConfig, from_dict
from octscan_env.errors import ActionError, ConfigError, OctscanError, SolverError, UnreachableError

__version__ = "0.1.0"

MAX_EPISODE_STEPS = 600

ENV_IDS: tuple[str, ...] = (
    "OCTScan-v0",
    "OCTScanVision-v0",
    "OCTScanBacklash-v0",
    "OCTScanBacklashVision-v0",
)

_ENTRY_POINTS = {
    "OCTScan-v0": "octscan_env.env:OCTScanEnv",
    "OCTScanVision-v0": "octscan_env.vision_env:OCTScanVisionEnv",
    "OCTScanBacklash-v0": "octscan_env.backlash_env:OCTScanBacklashEnv",
    "OCTScanBacklashVision-v0": "octscan_env.backlash_vision_env:OCTScanBacklashVisionEnv",
}

# native batched envs (gym.make_vec(..., vectorization_mode="vector_entry_point"))
_VECTOR_ENTRY_POINTS = {
    "OCTScan-v0": "octscan_env.vector_env:OCTScanVectorEnv",
    "OCTScanBacklash-v0": "octscan_env.vector_env:OCTScanBacklashVectorEnv",
}

for _id in ENV_IDS:
    if _id not in registry:
        register(
            id=_id,
            entry_point=_ENTRY_POINTS[_id],
            vector_entry_point=_VECTOR_ENTRY_POINTS.get(_id),
            max_episode_steps=MAX_EPISODE_STEPS,
        )

__all__ = [
    "ENV_IDS",
    "MAX_EPISODE_STEPS",
    "ActionError",
    "ConfigError",
    "EnvConfig",
    "OctscanError",
    "SolverError",
    "UnreachableError",
    "from_dict",
]
