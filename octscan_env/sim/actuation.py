"""Actuation between commanded and true joint positions x = [alpha, beta, d, q_c1, q_c2].

The backlash (play) operator acts per joint: each joint sits in a dead band of width ``w``; the
output only moves when the input pushes it at one edge of the band, so after a reversal of the
commanded direction the joint stays still until the command has crossed the whole band. Zero width
is the identity.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np

from octscan_env.config import JOINT_NAMES

_N = 5


class Actuation(Protocol):
    def reset(self, x0: np.ndarray, rng: np.random.Generator) -> None: ...
    def apply(self, x_cmd: np.ndarray) -> np.ndarray: ...


class IdealActuation:
    """True joints follow the commands exactly."""

    def reset(self, x0: np.ndarray, rng: np.random.Generator) -> None:
        pass

    def apply(self, x_cmd: np.ndarray) -> np.ndarray:
        return np.array(x_cmd, dtype=float)


def play_operator(x: np.ndarray, y: np.ndarray, width: np.ndarray) -> np.ndarray:
    """One step of the backlash (play) operator, elementwise.

    ``x`` is the input (commanded) position, ``y`` the previous output (true) position and
    ``width`` the full dead-band width (>= 0). The output is dragged only when ``|x - y|`` exceeds
    half the width; it then sits on the band edge, ``y = x -+ w/2``.
    """
    h = 0.5 * np.asarray(width, dtype=float)  # (5,) half widths
    x = np.asarray(x, dtype=float)
    # np.clip(y, x - h, x + h) is exactly the play operator: y unchanged inside the band
    return np.minimum(np.maximum(np.asarray(y, dtype=float), x - h), x + h)


class BacklashActuation:
    """Actuation protocol with a play operator on every joint (see :func:`play_operator`)."""

    def __init__(self, widths: np.ndarray | tuple[float, ...], initial: str = "random") -> None:
        w = np.asarray(widths, dtype=float)
        if w.shape != (_N,) or not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError(
                f"widths must be 5 finite values >= 0 {JOINT_NAMES}, got {np.asarray(widths).tolist()}"
            )
        if initial not in ("random", "center"):
            raise ValueError(f"initial must be 'random' or 'center', got {initial!r}")
        self.widths = w  # (5,) full band widths
        self.initial = initial
        self._h = (0.5 * w).tolist()  # (5,) half widths
        self.offset0 = np.zeros(_N)  # (5,) initial x_true - x_cmd
        self._y = [0.0] * _N  # (5,) true joints
        self._x = [0.0] * _N  # (5,) last command

    def reset(self, x0: np.ndarray, rng: np.random.Generator) -> None:
        # always draw, so the RNG stream does not depend on the initial mode
        u = rng.uniform(-1.0, 1.0, _N)
        self.offset0 = 0.5 * self.widths * u if self.initial == "random" else np.zeros(_N)
        x = np.array(x0, dtype=float)
        self._x, self._y = x.tolist(), (x + self.offset0).tolist()  # plain floats per step

    def apply(self, x_cmd: np.ndarray) -> np.ndarray:
        x = np.asarray(x_cmd, dtype=float)
        if x.shape != (_N,):
            raise ValueError(f"x_cmd must have shape (5,) {JOINT_NAMES}, got {x.shape}")
        return np.array(self.apply_floats(x.tolist()))

    def apply_floats(self, x: list[float]) -> list[float]:
        """:meth:`apply` on 5 plain floats (the simulator's step): :func:`play_operator` per joint."""
        y = [min(max(yy, xx - h), xx + h) for xx, yy, h in zip(x, self._y, self._h, strict=True)]
        self._x, self._y = list(x), y
        return list(y)

    @property
    def gap(self) -> np.ndarray:
        """(5,) x_cmd - x_true of the last call (within +- w/2)."""
        return np.array([x - y for x, y in zip(self._x, self._y, strict=True)])


def increment_bounds(
    q: np.ndarray, q_min: np.ndarray, q_max: np.ndarray, dq_max: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Box on ``dq`` from the velocity and position limits (paper eq 8, with the corrected lower
    bound): ``max(-dq_max, q_min - q) <= dq <= min(dq_max, q_max - q)``; a joint already past a
    limit may only move back (the upper bound never falls below the lower one)."""
    lb = np.maximum(-dq_max, q_min - q)
    ub = np.minimum(dq_max, q_max - q)
    return lb, np.maximum(ub, lb)


def clip_increment(
    dq: np.ndarray,
    q_cmd: np.ndarray,
    q_min: np.ndarray | Sequence[float],
    q_max: np.ndarray | Sequence[float],
    dq_max: np.ndarray | Sequence[float],
) -> tuple[np.ndarray, np.ndarray, bool]:
    """``dq`` clipped to :func:`increment_bounds`, the clip (5,) and whether it mattered.

    A scalar loop over the joints (the env's step: no tiny arrays); the limits may be lists."""
    lo_ = q_min.tolist() if isinstance(q_min, np.ndarray) else q_min
    hi_ = q_max.tolist() if isinstance(q_max, np.ndarray) else q_max
    v_ = dq_max.tolist() if isinstance(dq_max, np.ndarray) else dq_max
    A, Q = dq.tolist(), q_cmd.tolist()
    out, clip, clipped, changed = list(A), [0.0] * len(A), False, False
    for i in range(len(A)):
        a, q = A[i], Q[i]
        lb, ub, v = lo_[i] - q, hi_[i] - q, v_[i]
        if lb < -v:
            lb = -v
        if ub > v:
            ub = v
        if ub < lb:  # a joint past a limit may only move back
            ub = lb
        o = lb if a < lb else a
        if o > ub:
            o = ub
        if o != a:
            changed = True
            out[i] = o
            clip[i] = c = o - a
            # relative tolerance: float32 observations/actions round-trip
            clipped = clipped or abs(c) > 1e-6 * (1.0 + abs(a) + abs(q))
    if not changed and dq.dtype == np.float64:  # the usual case: two cheap arrays
        return dq.copy(), np.zeros(len(A)), False
    return np.array(out), np.array(clip), clipped
