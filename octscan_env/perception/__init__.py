"""Perception: sensor data + commanded joints + current target -> :class:`Features`.

Model mode (:class:`ModelPerception`, true state plus calibrated noise) and the vision pipeline
(:class:`VisionPerception`, split by stage into markers, registration, board pose and contact).
No module here sees the simulator or the task.
"""

from octscan_env.perception.base import Features, Perception
from octscan_env.perception.model import (
    CommandedCameraPerception,
    DelayedPerception,
    ModelPerception,
    sample_cone,
)
from octscan_env.perception.vision import VisionPerception

__all__ = [
    "CommandedCameraPerception",
    "DelayedPerception",
    "Features",
    "ModelPerception",
    "Perception",
    "VisionPerception",
    "sample_cone",
]
