"""Sensing modes: the sensors that turn the true state into raw data, and the perception on them.

A sensing mode is a class behind the small :class:`SensingMode` protocol, registered in
:data:`SENSING_MODES` under the name ``EnvConfig.sensing`` selects. Adding one is a new class and
one line in the table.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import Any, ClassVar, Protocol

import numpy as np
from gymnasium import spaces

from octscan_env.config import EnvConfig
from octscan_env.envs.render import draw_diagnostic, draw_vision_overlay
from octscan_env.envs.task import PathTask
from octscan_env.errors import ConfigError
from octscan_env.perception import (
    CommandedCameraPerception,
    DelayedPerception,
    Features,
    ModelPerception,
    Perception,
    VisionPerception,
)
from octscan_env.sensors.board import BoardModel
from octscan_env.sensors.bscan import BScanSimulator
from octscan_env.sensors.camera import CameraRenderer, instrument_axis_ck
from octscan_env.sensors.camera_frame import CameraSensor
from octscan_env.sensors.readings import ImageReading, StateReading
from octscan_env.sim.simulator import SimState, STRASSimulator


class SensingMode(Protocol):
    """Sensors + perception; ``defaults`` fill the config's ``None`` fields (after the robot's)."""

    defaults: ClassVar[Mapping[str, Any]]
    perception: Perception

    def __init__(self, cfg: EnvConfig, sim: STRASSimulator, task: PathTask) -> None: ...

    def reset(self) -> None: ...

    def observe(
        self, sim: STRASSimulator, state: SimState, q_cmd: np.ndarray, index: int, rng: Any
    ) -> Features:
        """Read the sensors on the true state, then run the perception on the reading."""
        ...

    def spaces(self) -> dict[str, spaces.Box]:
        """Observation keys this mode adds to the features (raw images)."""
        ...

    def observation(self) -> dict[str, np.ndarray]: ...

    def render(self, env: Any) -> np.ndarray: ...


class ModelSensing:
    """Model mode: the true state plus calibrated noise, no rendering (fast; RL and Table I)."""

    defaults: ClassVar[Mapping[str, Any]] = {}

    def __init__(self, cfg: EnvConfig, sim: STRASSimulator, task: PathTask) -> None:
        self.task = task
        perception: Perception = ModelPerception(cfg.perception, sim.kin)
        if cfg.perception.camera_estimate == "commanded":
            perception = CommandedCameraPerception(perception)
        if cfg.backlash.sensing_latency == 1:
            perception = DelayedPerception(perception)
        self.perception = perception

    def reset(self) -> None:
        self.perception.reset()

    def observe(
        self, sim: STRASSimulator, state: SimState, q_cmd: np.ndarray, index: int, rng: Any
    ) -> Features:
        reading = StateReading(state, self.task.normals[index])
        return self.perception.observe(reading, q_cmd, index, rng)

    def spaces(self) -> dict[str, spaces.Box]:
        return {}

    def observation(self) -> dict[str, np.ndarray]:
        return {}

    def render(self, env: Any) -> np.ndarray:
        return draw_diagnostic(env)


class VisionSensing:
    """Vision mode (paper §VI): rendered endoscopic frame + B-scan through the vision pipeline."""

    defaults: ClassVar[Mapping[str, Any]] = {"schedule": "gated"}

    def __init__(self, cfg: EnvConfig, sim: STRASSimulator, task: PathTask) -> None:
        v = cfg.vision
        if cfg.backlash.sensing_latency:
            raise ConfigError("sensing_latency is only modelled in model-mode sensing")
        board = BoardModel(cfg.surface, v.render, task.path.mean(axis=0))  # centred on the path
        self.renderer = CameraRenderer(cfg.camera, cfg.surface, cfg.robot, v.render, board)
        self.camera = CameraSensor(self.renderer)
        self.bscan = BScanSimulator(v.bscan, cfg.robot.sheath_radius)
        backlash = cfg.backlash if cfg.robot_model == "backlash" else None
        self.perception = VisionPerception(
            sim.kin, board, task.target_px, v, cfg.oct.range_mm, backlash=backlash
        )
        self.occluders = list(v.occluders)  # may be extended at run time (tests, reports)
        self.image_size = v.image_size
        self.image_observation = v.image_observation
        self.timings: dict[str, float] = {}
        self.last_reading: ImageReading | None = None
        self.frame = 0

    def reset(self) -> None:
        self.frame = 0
        self.camera.reset()
        self.perception.reset()
        self.last_reading = None

    def read(self, sim: STRASSimulator, state: SimState, rng: Any) -> ImageReading:
        """Capture the camera frame (lazy: views are rendered when asked for) and render the
        B-scan of the true state (noise from ``rng``)."""
        t0 = time.perf_counter()
        axis_ck = instrument_axis_ck(sim.true_kin, state)
        frame = self.camera.capture(
            state.camera, axis_ck, state.direction, rng, self.occluders, self.frame
        )
        bscan = self.bscan.render(sim.surface, state.tip, state.direction, rng)
        self.timings["capture"] = time.perf_counter() - t0
        self.frame += 1
        return ImageReading(frame, bscan)

    def observe(
        self, sim: STRASSimulator, state: SimState, q_cmd: np.ndarray, index: int, rng: Any
    ) -> Features:
        self.last_reading = self.read(sim, state, rng)
        feats = self.perception.observe(self.last_reading, q_cmd, index, rng)
        contact = self.perception.last_contact  # the B-scan's gap (>= 0: it cannot see indentation)
        feats.gap = math.inf if contact is None or contact.gap_mm is None else float(contact.gap_mm)
        return feats  # a fresh Features of this step

    def spaces(self) -> dict[str, spaces.Box]:
        h, w = self.image_size
        b = self.bscan.cfg
        out = {"oct": spaces.Box(0, 255, (b.rows, b.n_alines, 1), dtype=np.uint8)}
        if self.image_observation:
            out = {"camera": spaces.Box(0, 255, (h, w, 3), dtype=np.uint8), **out}
        return out

    def observation(self) -> dict[str, np.ndarray]:
        r = self.last_reading
        assert r is not None
        out = {"oct": r.bscan[:, :, None].copy()}
        if self.image_observation:  # rendered at the observation size directly
            out = {"camera": r.frame.downsampled(self.image_size), **out}
        return out

    def render(self, env: Any) -> np.ndarray:
        return draw_vision_overlay(env)


SENSING_MODES: dict[str, type[SensingMode]] = {
    "model": ModelSensing,
    "vision": VisionSensing,
}
