"""Videos of episodes: every rendered frame of one :func:`~baselines.rollout.run_episode` to an mp4.

Frames come from ``env.render()`` with ``render_mode="rgb_array"``: the diagnostic image-plane
view for model-sensing ids, the rendered endoscopic view with the vision overlays (and the B-scan
inset) for vision ids. Encoding goes through ``imageio`` + ``imageio-ffmpeg`` (the ``video``
extra); gymnasium's own ``RecordVideo`` wrapper needs ``moviepy``, also in that extra.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from baselines.rollout import EpisodeRecord, Policy, run_episode


class FrameWriter:
    """:class:`~baselines.rollout.StepHooks` that appends ``env.render()`` to a video writer."""

    def __init__(self, writer: Any, bar: Any = None) -> None:
        self.writer = writer
        self.bar = bar
        self.frames = 0

    def _write(self, env: gym.Env) -> None:
        frame = env.render()
        if frame is None:
            raise ValueError(
                "env.render() returned None: make the env with render_mode='rgb_array'"
            )
        self.writer.append_data(np.ascontiguousarray(frame))  # (H, W, 3) uint8
        self.frames += 1

    def before_step(self, env: gym.Env, step: int) -> None:
        if step == 0:  # the frame after reset
            self._write(env)

    def after_step(self, env: gym.Env, info: dict[str, Any]) -> None:
        self._write(env)
        if self.bar is not None:
            self.bar.update()


def record_episode(
    env: gym.Env,
    policy: Policy,
    path: str | Path,
    seed: int,
    max_steps: int | None = None,
    fps: int | None = None,
    progress: bool = True,
    desc: str | None = None,
) -> tuple[int, EpisodeRecord]:
    """Write one episode of ``policy`` as an H.264 mp4 at ``path``; returns (frames, record).

    ``fps`` defaults to the env's ``metadata["render_fps"]``.
    """
    import imageio.v2 as imageio
    from tqdm.auto import tqdm

    if env.render_mode != "rgb_array":
        raise ValueError(f"record_episode needs render_mode='rgb_array', got {env.render_mode!r}")
    fps = int(fps or env.metadata.get("render_fps", 10))
    limit = env.spec.max_episode_steps if env.spec is not None else None
    total = min(v for v in (max_steps, limit) if v is not None) if (max_steps or limit) else None
    writer = imageio.get_writer(
        str(path), format="FFMPEG", mode="I", fps=fps, codec="libx264", macro_block_size=8
    )
    bar = tqdm(
        total=total, desc=desc or f"recording {Path(path).name}", unit="step", disable=not progress
    )
    hooks = FrameWriter(writer, bar)
    try:
        rec = run_episode(env, policy, seed=seed, max_steps=max_steps, hooks=hooks)
    finally:
        bar.close()
        writer.close()
    return hooks.frames, rec


def count_frames(path: str | Path) -> int:
    """Number of frames of a video file, by decoding it (``imageio`` + ffmpeg)."""
    import imageio.v2 as imageio

    reader = imageio.get_reader(str(path), format="FFMPEG")
    try:
        return sum(1 for _ in reader)
    finally:
        reader.close()


__all__ = ["FrameWriter", "count_frames", "record_episode"]
