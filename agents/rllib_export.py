"""Copy a trained RLlib PPO RLModule's actor into a plain torch MLP (:mod:`agents.mlp_policy`).

RLlib's default PPO module (new API stack) is an actor encoder MLP (``encoder.actor_encoder``)
followed by the pi head, whose output holds the Gaussian's mean and log-std rows; the
deterministic action is the mean. :func:`export_module` copies the Linear layers into a
``torch.nn.Sequential`` keeping the mean rows; :func:`export_gap` measures the copy against
RLlib's own ``forward_inference`` + inference action distribution.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agents.errors import AgentFileError
from agents.mlp_policy import MlpAgent, activation_name, build_mlp, flatten_features


def linear_chain(seqs: list[Any]) -> tuple[list[Any], list[str]]:
    """The Linear layers and the activations between them of consecutive ``Sequential`` s."""
    import torch.nn as nn

    linears: list[Any] = []
    acts: list[str] = []
    for m in (m for s in seqs for m in s):
        if isinstance(m, nn.Linear) and len(acts) == len(linears):
            linears.append(m)
        elif activation_name(m) is not None and len(acts) == len(linears) - 1:
            acts.append(activation_name(m))
        else:
            raise AgentFileError(
                f"cannot export the RLlib network: {m} breaks the Linear/act chain"
            )
    if not linears or len(acts) != len(linears) - 1:
        raise AgentFileError("cannot export the RLlib network: not a Linear/activation chain")
    return linears, acts


def export_module(module: Any, n_act: int) -> tuple[Any, dict[str, Any]]:
    """Copy a default PPO RLModule's actor into ``(Sequential, mlp metadata)`` (mean output)."""
    import torch

    enc = module.encoder.actor_encoder.net.mlp
    linears, acts = linear_chain([enc, module.pi.net.mlp])
    sizes = [linears[0].in_features] + [lin.out_features for lin in linears[:-1]] + [n_act]
    net = build_mlp(sizes, acts)
    dst = [m for m in net if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for src, out in zip(linears, dst, strict=True):
            rows = out.out_features  # the last layer keeps the mean rows (log-std rows dropped)
            out.weight.copy_(src.weight[:rows])
            out.bias.copy_(src.bias[:rows])
    return net.eval(), {"sizes": sizes, "activations": acts, "output": "clip"}


def rllib_actions(module: Any, x: np.ndarray) -> np.ndarray:
    """RLlib's deterministic actions ``(n, n_act)`` for flat observations ``x`` ``(n, n_in)``."""
    import torch
    from ray.rllib.core.columns import Columns

    with torch.no_grad():
        out = module.forward_inference({Columns.OBS: torch.as_tensor(x, dtype=torch.float32)})
        dist = module.get_inference_action_dist_cls().from_logits(out[Columns.ACTION_DIST_INPUTS])
        a = dist.to_deterministic().sample().numpy()
    return np.clip(a, -1.0, 1.0)  # what the env applies: compose_action clips to [-1, 1]


def export_gap(module: Any, agent: MlpAgent, observations: list[dict]) -> float:
    """Max |exported MLP action - RLlib action| over ``observations``."""
    keys = agent.feature_keys
    x = np.stack([flatten_features(o, keys) for o in observations])  # (n, n_in)
    return float(np.max(np.abs(agent.actions(x) - rllib_actions(module, x))))


__all__ = ["export_gap", "export_module", "linear_chain", "rllib_actions"]
