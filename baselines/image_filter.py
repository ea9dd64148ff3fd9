"""A complementary filter on the measured probe image position in front of the QP servo.

The QP servo makes a full correction step on every measurement, so the per-step measurement
noise (pixel noise, and with ``camera_estimate="board"`` the noise of the camera translation
estimate) goes straight into the motion. :class:`FilteredServo` feeds the servo the estimate

``p_hat = a * p_meas + (1 - a) * (p_hat_prev + J(q) dq_prev)``

(``J`` the nominal virtual-camera image Jacobian, ``dq_prev`` the servo's own last increment,
the joint motion it asked for): the predicted motion keeps the path's ramp without lag, the
weight ``a`` averages the noise. A missed detection (``detected == 0``) or a new episode restarts
it at the measurement. Default gain 0.4: picked on the model-selection seeds 9000-9007
(adaptive inverse, paper servo: a = 1 2.14 px, 0.65 1.86, 0.5 1.78, 0.4 1.75).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from baselines.servo import QPVisualServo, check_finite, check_observation
from octscan_env.errors import ObservationError


class FilteredServo:
    """Wraps :class:`QPVisualServo` (same ``predict``/``reset`` protocol, single env)."""

    def __init__(self, servo: QPVisualServo, gain: float = 0.4) -> None:
        if not 0 < gain <= 1:
            raise ValueError(f"gain must be in (0, 1], got {gain}")
        self.servo = servo
        self.gain = float(gain)  # [-] weight of the new measurement (1: no filter)
        self._p_hat: np.ndarray | None = None  # (2,) [px] filtered probe_px
        self._dq: np.ndarray | None = None  # (5,) last increment of the servo

    # the attributes the inverse-backlash wrappers and the rollout read from a servo
    @property
    def kin(self) -> Any:
        return self.servo.kin

    @property
    def dq_max(self) -> np.ndarray:
        return self.servo.dq_max

    @property
    def config(self) -> Any:
        return self.servo.config

    @property
    def mode(self) -> str:
        return self.servo.mode

    @property
    def last_info(self) -> dict[str, Any]:
        return self.servo.last_info

    def reset(self) -> None:
        self._p_hat = None
        self._dq = None
        self.servo.reset()

    def filtered(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        """Update and return the filtered ``probe_px`` (2,) [px]."""
        meas = np.asarray(observation["probe_px"], dtype=float)  # (2,)
        detected = float(np.asarray(observation.get("detected", 1.0)).reshape(-1)[0]) > 0.5
        if self._p_hat is None or self._dq is None or not detected:
            self._p_hat = meas
        else:
            J = self.servo.kin.jacobians(np.asarray(observation["q"], dtype=float))["J"]  # (2, 5)
            predicted = self._p_hat + J @ self._dq  # (2,)
            self._p_hat = self.gain * meas + (1.0 - self.gain) * predicted
        return self._p_hat

    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        # checked before the filter sees it: a NaN would stay in its estimate
        check_observation(observation)
        check_finite(observation, ("q", "probe_px", "detected"))
        if np.asarray(observation["q"]).ndim != 1:
            raise ObservationError("FilteredServo runs on a single (non-vector) env observation")
        if episode_start is not None and np.any(episode_start):
            self.reset()
        obs = dict(observation)
        obs["probe_px"] = self.filtered(observation)
        dq, state = self.servo.predict(obs, state, None, deterministic)
        self._dq = np.asarray(dq, dtype=float)
        return dq, state


__all__ = ["FilteredServo"]
