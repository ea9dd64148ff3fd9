"""Gymnasium environment ``OCTScanBacklashVision-v0``: backlash and model errors, seen through images."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from octscan_env.backlash import BacklashConfig
from octscan_env.backlash_env import OCTScanBacklashEnv
from octscan_env.config import EnvConfig
from octscan_env.errors import ConfigError
from octscan_env.vision import VisionConfig, VisionPerception
from octscan_env.vision_env import OCTScanVisionEnv


class OCTScanBacklashVisionEnv(OCTScanBacklashEnv, OCTScanVisionEnv):
    """The backlash robot of ``OCTScanBacklash-v0`` perceived by the vision pipeline of ``OCTScanVision-v0``.

    ## Description
    Per episode, tendon backlash widths and model errors (bending and probe lengths, ``J_c`` gains
    and rotation) are drawn as in ``OCTScanBacklash-v0``; the controller sees only the rendered
    endoscopic image and the OCT B-scan, as in ``OCTScanVision-v0``: markers tracked with Kalman
    filters and registered with the nominal model, ChArUco for the normal and the camera motion.
    This is the closest to the paper's real-robot experiment (§VI-D).

    ## Action Space
    As ``OCTScan-v0``: ``Box(-dq_max, dq_max, (5,), float32)`` in rad, rad, mm, mm, mm per step.

    ## Observation Space
    The ``OCTScanVision-v0`` Dict: the features (from the images) plus ``camera`` (uint8 H x W x 3)
    and ``oct`` (uint8 B-scan, rows x A-lines x 1).

    ## Rewards
    As ``OCTScan-v0``: named weighted terms in ``info["reward_terms"]``.

    ## Starting State
    As ``OCTScan-v0``, with the episode's backlash state starting at rest.

    ## Episode End
    ``terminated`` when the path is scanned or on a safety violation; truncation at 600 steps.

    ## Arguments
    Those of ``OCTScanBacklash-v0`` (``backlash``) and of ``OCTScanVision-v0`` (``image_size``,
    ``vision``), plus the base ones. The camera translation comes from the vision pipeline (ChArUco
    and tendon commands), so ``camera_estimate`` and the one-step ``sensing_latency`` of the
    model-mode backlash env are not used here. The true draws are in ``info["backlash"]``.

    ## Version History
    * v0: initial release.
    """

    def __init__(
        self,
        config: EnvConfig | Mapping[str, Any] | None = None,
        *,
        backlash: BacklashConfig | Mapping[str, Any] | None = None,
        image_size: tuple[int, int] = (144, 180),
        vision: VisionConfig | Mapping[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        if "camera_estimate" in kwargs:
            raise ConfigError(
                "camera_estimate is not used by the vision env: the pipeline estimates the camera"
            )
        super().__init__(config, backlash=backlash, image_size=image_size, vision=vision, **kwargs)
        if self.backlash_cfg.sensing_latency:
            raise ConfigError(
                "sensing_latency is only modelled in the model-mode OCTScanBacklash-v0"
            )

    def _make_perception(self) -> VisionPerception:
        # the images already carry the backlash: no model-mode camera wrapper
        return OCTScanVisionEnv._make_perception(self)
