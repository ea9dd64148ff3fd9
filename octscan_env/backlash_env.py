"""Gymnasium environment ``OCTScanBacklash-v0``: the scan task with tendon backlash and model errors."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np

from octscan_env.actuation import Actuation
from octscan_env.backlash import (
    BacklashActuation,
    BacklashConfig,
    CommandedCameraPerception,
    DelayedPerception,
    sample_episode_model,
)
from octscan_env.config import EnvConfig, RobotConfig, from_dict
from octscan_env.env import OCTScanEnv
from octscan_env.errors import ConfigError


class OCTScanBacklashEnv(OCTScanEnv):
    """``OCTScan-v0`` with per-episode tendon backlash and robot model errors.

    ## Description
    The paper's conclusion names unmodelled nonlinearities such as backlash as the main limitation
    of its QP servo (§VII); its experiment on the real robot (§VI-D) shows image errors of
    4.64 px mean / 10 px max with the error threshold, against about 1 px in simulation (Table I).
    This env adds, between the commanded and the true joints ``x = [alpha, beta, d, q_c1, q_c2]``,
    a play operator per joint (:mod:`octscan_env.backlash`), and a true robot whose bending length,
    probe length and tendon-to-camera Jacobian ``J_c`` (gains and rotation) differ from the nominal
    model the controller knows. Widths and model errors are drawn uniformly per episode from
    :class:`BacklashConfig` with the env's RNG; the draws are in ``info["backlash"]`` (reset and
    step info) and never in the observation.

    Calibration (``python benchmarks/backlash_calibration.py --episodes 20 --scale 0 0.5 1 1.5``:
    QP servo ``QPVisualServo.from_env``, gated circle, held-out seeds 10000-10019, tracking phase;
    mean over episodes of the per-episode mean / max image error, measured 2026-12-13):

    ==================================================  =========  ============  ========
    setting                                             mean [px]  max [px]      coverage
    ==================================================  =========  ============  ========
    widths x 0 (model errors + noise only)              1.67       4.7 (5.5)     0.996
    widths x 0.5                                        3.23       10.9 (14.7)   0.948
    **defaults** (widths x 1)                           **5.72**   **16.8** (22.5)  0.595
    widths x 1.5                                        8.39       21.0 (26.0)   0.224
    defaults, no model errors (``--no-model-errors``)   5.58       16.7 (20.1)   0.644
    defaults, no pixel noise (``--pixel-noise 0``)      5.82       16.0 (20.2)   0.611
    defaults, ``camera_estimate="true"``                2.48       14.0 (18.5)   0.963
    ==================================================  =========  ============  ========

    (max: mean of the episode maxima, worst episode in brackets.) The paper's experiment: 4.64 /
    10 px with the error threshold, 5.61 / 17.4 px without. So the default widths give the
    experiment's order, and the error is dominated by backlash (x 0: 1.67 px), mostly through the
    camera: the encoder-based camera estimate hides the camera tendons' play from the servo
    (``camera_estimate="true"`` halves the mean error).

    ## Action Space
    As ``OCTScan-v0``: ``Box(-dq_max, dq_max, (5,), float32)`` of configuration increments
    ``[d_alpha, d_beta, d_d, d_q_x, d_q_y]`` (rad, rad, mm, mm, mm); the commanded configuration
    moves by exactly this increment, the true one through the backlash.

    ## Observation Space
    As ``OCTScan-v0`` (same keys and bounds), with what a real STRAS system observes
    (``camera_estimate="commanded"``, default, :class:`CommandedCameraPerception`): the instrument
    joints ``q[:3]`` are estimated from the markers (true plus Gaussian ``q_noise``, default
    0.005 rad, 0.005 rad, 0.05 mm); the camera translation ``q[3:5]`` (and ``camera_mm``) is the
    encoder/model estimate ``J_c,nom x_cmd``, i.e. the commanded one, since the camera does not
    see itself move; ``probe_px`` (virtual camera F_c0) is the real-image measurement (pixel noise
    ``pixel_noise``, default 1 px) shifted by that camera estimate, so it carries the camera's
    backlash and ``J_c`` error. ``q_cmd`` is the commanded configuration; ``q_cmd - q`` reveals the
    instrument joints' backlash state. ``camera_estimate="true"`` uses the true camera translation
    instead (as ``OCTScan-v0``). The true draws are never observed.

    ## Rewards
    As ``OCTScan-v0`` (named terms in ``info["reward_terms"]``).

    ## Starting State
    As ``OCTScan-v0``; each joint additionally starts at a random position inside its dead band
    (``BacklashConfig.initial = "random"``), so the true start differs from the commanded one.

    ## Episode End
    As ``OCTScan-v0``: ``terminated`` on path end or safety violation, truncation at 600 steps.

    ## Arguments
    Everything ``OCTScan-v0`` takes, plus ``backlash`` (:class:`BacklashConfig` or a dict of its
    fields, unknown keys rejected). Defaults differ from ``OCTScan-v0`` in two ways: the schedule
    is ``gated`` (Algorithm 1, unless the config or the ``schedule`` argument sets one) and
    ``q_noise`` / ``pixel_noise`` are the estimate noises above (unless the config or the
    arguments set them). ``camera_estimate`` ("commanded" | "true") as above.

    ## Version History
    * v0: initial release (play operator on all five joints, model errors, optional one-step
      sensing latency).
    """

    # std of the estimate [rad, rad, mm, mm, mm]; the camera part is the encoder one (exact)
    DEFAULT_Q_NOISE: tuple[float, ...] = (0.005, 0.005, 0.05, 0.0, 0.0)
    DEFAULT_PIXEL_NOISE: float = 1.0  # [px] std of the marker-based probe image position

    def __init__(
        self,
        config: EnvConfig | Mapping[str, Any] | None = None,
        *,
        backlash: BacklashConfig | Mapping[str, Any] | None = None,
        schedule: str | None = None,
        q_noise: tuple[float, ...] | None = None,
        pixel_noise: float | None = None,
        camera_estimate: str = "commanded",
        **kwargs: Any,
    ) -> None:
        if camera_estimate not in ("commanded", "true"):
            raise ConfigError(
                f"camera_estimate must be 'commanded' or 'true', got {camera_estimate!r}"
            )
        self.camera_estimate = camera_estimate
        explicit_task = isinstance(config, EnvConfig) or "schedule" in dict(
            (config or {}).get("task", {}) or {}
        )
        perc = (
            {}
            if isinstance(config, EnvConfig)
            else dict((config or {}).get("perception", {}) or {})
        )
        explicit = isinstance(config, EnvConfig)
        if schedule is None and not explicit_task:
            schedule = "gated"
        if q_noise is None and not (explicit or "q_noise" in perc):
            q_noise = self.DEFAULT_Q_NOISE
        if pixel_noise is None and not (explicit or "pixel_noise" in perc):
            pixel_noise = self.DEFAULT_PIXEL_NOISE
        self.backlash_cfg = (
            backlash
            if isinstance(backlash, BacklashConfig)
            else from_dict(BacklashConfig, backlash)
        )
        super().__init__(
            config, schedule=schedule, q_noise=q_noise, pixel_noise=pixel_noise, **kwargs
        )
        self.backlash_draws: dict[str, Any] = {}
        self.episode_id = -1  # incremented at every reset (lets policies detect a new episode)
        self._actuation: BacklashActuation | None = None

    def _make_perception(self) -> Any:
        inner = super()._make_perception()
        if self.camera_estimate == "commanded":
            inner = CommandedCameraPerception(inner)
        return DelayedPerception(inner) if self.backlash_cfg.sensing_latency == 1 else inner

    def _sample_episode_model(
        self, rng: np.random.Generator
    ) -> tuple[RobotConfig | None, Actuation | None]:
        robot, actuation, draws = sample_episode_model(self.backlash_cfg, self.cfg.robot, rng)
        self._actuation = actuation
        self.backlash_draws = draws
        self.episode_id += 1
        return robot, actuation

    def _episode_info(self) -> dict[str, Any]:
        assert self._actuation is not None
        return {
            "backlash": dict(self.backlash_draws),
            "backlash_offset0": self._actuation.offset0.tolist(),
        }

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = super().step(action)
        assert self._actuation is not None
        info["backlash"] = dict(self.backlash_draws)
        info["joint_gap"] = self._actuation.gap.copy()  # (5,) x_cmd - x_true
        return obs, reward, terminated, truncated, info


def backlash_config_dict(cfg: BacklashConfig) -> dict[str, Any]:
    """Plain dict of a :class:`BacklashConfig` (for metadata JSON)."""
    return dataclasses.asdict(cfg)


__all__ = ["BacklashConfig", "OCTScanBacklashEnv", "backlash_config_dict"]
