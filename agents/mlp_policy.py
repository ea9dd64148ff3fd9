"""A plain torch MLP policy for agent archives (``policy_format: "mlp"``), engine-independent.

Agents trained outside SB3 (the RLlib engine, :mod:`agents.rllib_engine`) are stored as the
weights of a ``torch.nn.Sequential`` MLP: the agent's Dict features are flattened in
``feature_keys`` order (each key's values raveled), the network maps them to the deterministic
action (the Gaussian mean) and ``output`` squashes it to ``[-1, 1]`` (``"clip"``, as SB3's PPO
``predict`` does, or ``"tanh"``). The archive's ``metadata.json`` holds::

    "policy_format": "mlp",
    "mlp": {"sizes": [n_in, h1, ..., n_act], "activations": ["tanh", ...], "output": "clip"},
    "feature_keys": [...]

with one activation per hidden layer; tensors are named as the ``Sequential``'s state_dict
(``"0.weight"``, ``"0.bias"``, ``"2.weight"``, ...). :class:`MlpAgent` has SB3's ``predict()``
protocol, so :class:`agents.residual.ResidualPolicy` runs it as it runs an SB3 policy.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from agents.errors import AgentFileError

POLICY_FORMATS = ("sb3", "mlp")
ACTIVATIONS = ("tanh", "relu", "silu", "elu")
OUTPUTS = ("clip", "tanh")
MAX_UNITS = 8192  # bound on the sum of the layer sizes (memory guard, as for policy_kwargs)


def activation_module(name: str) -> Any:
    """``torch.nn`` activation module by its metadata name."""
    import torch.nn as nn

    table = {"tanh": nn.Tanh, "relu": nn.ReLU, "silu": nn.SiLU, "elu": nn.ELU}
    if name not in table:
        raise AgentFileError(f"mlp activation must be one of {list(ACTIVATIONS)}, got {name!r}")
    return table[name]()


def activation_name(module: Any) -> str | None:
    """Metadata name of a ``torch.nn`` activation module (None: not a supported activation)."""
    names = {"Tanh": "tanh", "ReLU": "relu", "SiLU": "silu", "ELU": "elu"}
    return names.get(type(module).__name__)


def check_mlp_metadata(meta: dict[str, Any], where: str) -> None:
    """Validate the ``mlp`` and ``feature_keys`` entries of an ``"mlp"`` archive."""
    mlp = meta.get("mlp")
    if not isinstance(mlp, dict):
        raise AgentFileError(f"{where}: an 'mlp' archive needs an 'mlp' object")
    sizes, acts = mlp.get("sizes"), mlp.get("activations")
    if (
        not isinstance(sizes, list)
        or len(sizes) < 2
        or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 1 for s in sizes)
    ):
        raise AgentFileError(f"{where}: mlp.sizes must be a list of >= 2 positive ints")
    if sum(sizes) > MAX_UNITS:
        raise AgentFileError(f"{where}: mlp.sizes sum to > {MAX_UNITS}")
    if (
        not isinstance(acts, list)
        or len(acts) != len(sizes) - 2
        or not set(acts) <= set(ACTIVATIONS)
    ):
        raise AgentFileError(
            f"{where}: mlp.activations must list one of {list(ACTIVATIONS)} per hidden layer"
        )
    if mlp.get("output") not in OUTPUTS:
        raise AgentFileError(f"{where}: mlp.output must be one of {list(OUTPUTS)}")
    keys = meta.get("feature_keys")
    if not isinstance(keys, list) or not all(isinstance(k, str) for k in keys):
        raise AgentFileError(f"{where}: an 'mlp' archive needs 'feature_keys' (list of str)")


def build_mlp(sizes: list[int], activations: list[str]) -> Any:
    """``Sequential(Linear, act, ..., Linear)`` of the given sizes (float32, CPU)."""
    import torch.nn as nn

    layers: list[Any] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(activation_module(activations[i]))
    return nn.Sequential(*layers)


def flatten_features(observation: dict[str, Any], keys: list[str]) -> np.ndarray:
    """Concatenate a (batch of) Dict observation(s) in ``keys`` order -> ``(..., n_in)`` float32."""
    parts = [np.asarray(observation[k], dtype=np.float32) for k in keys]
    lead = parts[0].shape[:-1] if parts[0].ndim > 1 else ()
    return np.concatenate([p.reshape((*lead, -1)) for p in parts], axis=-1)


class MlpAgent:
    """A deterministic MLP policy on Dict features; SB3's ``predict()`` protocol."""

    def __init__(
        self,
        net: Any,
        feature_keys: list[str],
        observation_space: spaces.Space,
        action_space: spaces.Box,
        output: str = "clip",
    ) -> None:
        if output not in OUTPUTS:
            raise AgentFileError(f"output must be one of {list(OUTPUTS)}, got {output!r}")
        self.net = net.eval()
        self.feature_keys = list(feature_keys)
        self.observation_space = observation_space
        self.action_space = action_space
        self.output = output

    def actions(self, x: np.ndarray) -> np.ndarray:
        """Flat features ``(..., n_in)`` -> actions ``(..., n_act)`` in ``[-1, 1]``."""
        import torch

        with torch.no_grad():
            a = self.net(torch.as_tensor(np.asarray(x, dtype=np.float32))).numpy()
        return np.tanh(a) if self.output == "tanh" else np.clip(a, -1.0, 1.0)

    def predict(
        self,
        observation: dict[str, Any],
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """The action (always the deterministic mean: the archive stores no noise model)."""
        return self.actions(flatten_features(observation, self.feature_keys)), state


def load_mlp_agent(meta: dict[str, Any], state: dict[str, Any], where: str) -> MlpAgent:
    """Rebuild the :class:`MlpAgent` of an ``"mlp"`` archive from its metadata and tensors."""
    from agents.space_json import space_from_json

    check_mlp_metadata(meta, where)
    obs_space = space_from_json(meta["observation_space"], "observation_space")
    act_space = space_from_json(meta["action_space"], "action_space")
    sizes = meta["mlp"]["sizes"]
    if not isinstance(obs_space, spaces.Dict) or list(obs_space.spaces) != meta["feature_keys"]:
        raise AgentFileError(f"{where}: feature_keys must be the observation Dict's keys in order")
    n_in = sum(int(np.prod(obs_space[k].shape)) for k in meta["feature_keys"])
    if n_in != sizes[0] or act_space.shape != (sizes[-1],):
        raise AgentFileError(f"{where}: mlp.sizes {sizes} do not match the spaces")
    net = build_mlp(sizes, meta["mlp"]["activations"])
    expected = net.state_dict()
    if set(state) != set(expected) or any(
        tuple(state[k].shape) != tuple(v.shape) or state[k].dtype != v.dtype
        for k, v in expected.items()
    ):
        raise AgentFileError(f"{where}: the tensors do not match mlp.sizes {sizes}")
    net.load_state_dict(state, strict=True)
    return MlpAgent(net, meta["feature_keys"], obs_space, act_space, meta["mlp"]["output"])


__all__ = [
    "ACTIVATIONS",
    "POLICY_FORMATS",
    "MlpAgent",
    "build_mlp",
    "check_mlp_metadata",
    "flatten_features",
    "load_mlp_agent",
]
