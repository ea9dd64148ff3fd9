"""What a controller perceives (:class:`Features`) and the :class:`Perception` protocol."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from octscan_env.sim.oct import ContactState


@dataclass
class Features:
    """What a controller perceives (all estimates)."""

    q: np.ndarray  # (5,) estimated configuration
    probe_px: np.ndarray  # (2,) [px] OCT point in the virtual camera F_c0
    tip_px: np.ndarray  # (2,) [px] OCT point in the real image F_ck (visibility constraint)
    probe_dir: np.ndarray  # (3,) estimated probe direction n
    normal: np.ndarray  # (3,) estimated surface normal m
    contact: ContactState
    detected: bool  # False when the probe detection was missed this step
    gap: float = math.inf  # [mm] estimated OCT gap d_OCT (negative: indenting; inf: none seen)


class Perception(Protocol):
    """Turns one step's sensor reading into :class:`Features`.

    It receives the reading of its sensors, the commanded configuration ``q_cmd`` (5,) and the
    index of the current target; never the simulator or the task. Noise comes from ``rng`` (the
    env's generator) only.
    """

    def reset(self) -> None: ...

    def observe(
        self, reading: Any, q_cmd: np.ndarray, target_index: int, rng: np.random.Generator
    ) -> Features: ...
