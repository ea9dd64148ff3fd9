"""Actuation between commanded and true joint positions x = [alpha, beta, d, q_c1, q_c2]."""

from __future__ import annotations

from typing import Protocol

import numpy as np


class Actuation(Protocol):
    def reset(self, x0: np.ndarray, rng: np.random.Generator) -> None: ...
    def apply(self, x_cmd: np.ndarray) -> np.ndarray: ...


class IdealActuation:
    """True joints follow the commands exactly."""

    def reset(self, x0: np.ndarray, rng: np.random.Generator) -> None:
        pass

    def apply(self, x_cmd: np.ndarray) -> np.ndarray:
        return np.array(x_cmd, dtype=float)

    def info(self) -> dict[str, object]:
        return {}
