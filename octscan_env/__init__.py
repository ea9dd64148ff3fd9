"""octscan_env: STRAS + OCT probe simulator and Gymnasium environments.

Layers (each imports only the ones above it; only ``envs`` imports gymnasium):

- :mod:`octscan_env.config`: one tree of frozen, validated configuration dataclasses;
- :mod:`octscan_env.sim`: kinematics, tissue, OCT geometry, contact, actuation, model errors;
- :mod:`octscan_env.sensors`: camera rendering, the ChArUco board model, B-scan synthesis;
- :mod:`octscan_env.perception`: model mode and the vision pipeline (sensor data -> features);
- :mod:`octscan_env.envs`: the one composed Gymnasium env and the registered ids.

Importing the package registers the ids in :data:`ENV_IDS`.
"""

from __future__ import annotations

from octscan_env.config import EnvConfig, from_dict
from octscan_env.envs import ENV_IDS, MAX_EPISODE_STEPS, OCTScanEnv, register_envs
from octscan_env.errors import ActionError, ConfigError, OctscanError, UnreachableError

__version__ = "0.2.0.dev0"

register_envs()

__all__ = [
    "ENV_IDS",
    "MAX_EPISODE_STEPS",
    "ActionError",
    "ConfigError",
    "EnvConfig",
    "OCTScanEnv",
    "OctscanError",
    "UnreachableError",
    "__version__",
    "from_dict",
]
