"""Checkpoints that can be both resumed (SB3 zip + replay buffer) and evaluated (agent file)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

from agents.agent_file import AGENT_SUFFIX, save_agent


def save_checkpoint(model: Any, directory: Path, prefix: str, metadata: dict[str, Any]) -> Path:
    """``<prefix>_<N>_steps.zip`` (+ ``_replay_buffer_<N>_steps.pkl`` off-policy) and
    ``<prefix>_<N>_steps.agent.zip`` at the model's step count N; returns the SB3 zip."""
    directory.mkdir(parents=True, exist_ok=True)
    n = int(model.num_timesteps)
    zip_path = directory / f"{prefix}_{n}_steps.zip"
    model.save(str(zip_path))
    if getattr(model, "replay_buffer", None) is not None and hasattr(model, "save_replay_buffer"):
        model.save_replay_buffer(str(directory / f"{prefix}_replay_buffer_{n}_steps.pkl"))
    meta = {**metadata, "timesteps": n, "checkpoint": True}
    save_agent(model, directory / f"{prefix}_{n}_steps{AGENT_SUFFIX}", meta)
    return zip_path


class AgentCheckpointCallback(BaseCallback):
    """Every ``save_freq`` calls (vector steps), a :func:`save_checkpoint`."""

    def __init__(
        self, save_freq: int, save_path: Path, name_prefix: str, metadata: dict[str, Any]
    ) -> None:
        super().__init__()
        self.save_freq = int(save_freq)
        self.save_path = Path(save_path)
        self.name_prefix = name_prefix
        self.metadata = metadata

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0:
            save_checkpoint(self.model, self.save_path, self.name_prefix, self.metadata)
        return True
