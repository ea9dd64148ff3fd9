"""Gymnasium environment ``OCTScanVision-v0``: the OCTScan task perceived through rendered images."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import cv2
import numpy as np
from gymnasium import spaces

from octscan_env.bscan import BScanConfig
from octscan_env.camera import Occluder, RenderConfig, downsample
from octscan_env.config import EnvConfig, from_dict
from octscan_env.env import OCTScanEnv
from octscan_env.errors import ConfigError
from octscan_env.render import STATE_NAMES, put_text_lines
from octscan_env.vision import VisionConfig, VisionPerception


def vision_config_from(value: VisionConfig | Mapping[str, Any] | None) -> VisionConfig:
    """Build a :class:`VisionConfig` from a nested dict (``render``, ``bscan``, ``occluders``)."""
    if value is None or isinstance(value, VisionConfig):
        return value or VisionConfig()
    if not isinstance(value, Mapping):
        raise ConfigError(f"vision must be a VisionConfig or a mapping, got {type(value).__name__}")
    d = dict(value)
    if "render" in d:
        d["render"] = from_dict(RenderConfig, d["render"])
    if "bscan" in d:
        d["bscan"] = from_dict(BScanConfig, d["bscan"])
    if "occluders" in d:
        d["occluders"] = tuple(
            o if isinstance(o, Occluder) else Occluder(**o) for o in d["occluders"]
        )
    return from_dict(VisionConfig, d)


class OCTScanVisionEnv(OCTScanEnv):
    """OCTScan with vision-mode perception: features from a rendered endoscopic image and B-scan.

    ## Description
    The task of ``OCTScan-v0`` (the probe follows a path on the tissue with its axis parallel to
    the surface and its sheath touching it), but the controller's features come from the
    pipeline of paper §VI: an endoscopic camera view (720x576, OpenCV rendering of a ChArUco
    board on the tissue, tip-light fall-off, the instrument with a green marker at the bending
    end and a blue one at the probe tip) and a polar OCT B-scan. Markers are segmented by colour
    and Kalman-filtered, the instrument model is registered to them (QP of eqs 21-22), the board
    pose from ChArUco + ``solvePnP`` gives the surface normal and the camera translation, and the
    contact state comes from the B-scan processing of §VI-B. Ideal robot.

    ## Action Space
    As ``OCTScan-v0``: ``Box(-dq_max, dq_max, (5,), float32)``, ``dq = [d_alpha, d_beta, d_d,
    d_q_x, d_q_y]`` in rad, rad, mm, mm, mm per step; use ``RescaleAction(env, -1, 1)`` for RL.

    ## Observation Space
    The ``Dict`` of ``OCTScan-v0`` (``q``, ``q_cmd``, ``probe_px``, ``target_px``, ``tip_px``,
    ``probe_dir``, ``normal``, ``contact``, ``camera_mm``, ``path_preview``, ``prev_action``,
    ``progress``; here estimated by the vision pipeline) plus ``camera``: ``Box(0, 255,
    (H, W, 3), uint8)`` the RGB frame downsampled to ``image_size`` (default 144x180), and
    ``oct``: ``Box(0, 255, (rows, n_alines, 1), uint8)`` the B-scan (default 80x96x1: 3.5 mm
    outside the sheath x 360 deg). The desired path is not drawn in the observation.

    ## Rewards
    As ``OCTScan-v0``: weighted sum of the named terms in ``info["reward_terms"]`` (image,
    orientation, depth, progress, safety, effort), computed from the true state.

    ## Starting State
    As ``OCTScan-v0``: the probe ``start_height`` mm above the first path sample, perturbed by
    ``start_noise``; the pipeline starts from the commanded configuration.

    ## Episode End
    ``terminated`` when the path is finished or on a safety violation; truncation through
    ``max_episode_steps`` (600).

    ## Arguments
    Those of ``OCTScan-v0`` (``config``, ``path``, ``surface``, ``schedule`` (default ``"gated"``
    here), ``psi_deg``, ...; the model-mode noise arguments have no effect), plus ``image_size``
    ``(height, width)`` of the ``camera`` observation, ``vision`` (:class:`VisionConfig` or a
    nested dict: ``render``, ``bscan``, ``occluders``, ``charuco_every``, ``camera_source``...).
    ``render()`` (``render_mode="rgb_array"``) returns the full-resolution camera image with the
    desired path, target, visibility rectangle, detections, contact state and a B-scan inset.

    ## Version History
    * v0: initial release.
    """

    def __init__(
        self,
        config: EnvConfig | Mapping[str, Any] | None = None,
        *,
        image_size: tuple[int, int] = (144, 180),
        vision: VisionConfig | Mapping[str, Any] | None = None,
        schedule: str | None = "gated",
        **kwargs: Any,
    ) -> None:
        h, w = (int(v) for v in image_size)
        if h < 36 or w < 36:
            raise ConfigError(
                f"image_size must be at least (36, 36) (height, width), got {image_size}"
            )
        self.image_size = (h, w)
        self.vision_cfg = vision_config_from(vision)
        super().__init__(config, schedule=schedule, **kwargs)
        b = self.vision_cfg.bscan
        self.observation_space = spaces.Dict(
            {
                **self.observation_space.spaces,
                "camera": spaces.Box(0, 255, (h, w, 3), dtype=np.uint8),
                "oct": spaces.Box(0, 255, (b.rows, b.n_alines, 1), dtype=np.uint8),
            }
        )

    def _make_perception(self) -> VisionPerception:
        return VisionPerception(self.cfg, self.sim, self.task, self.vision_cfg)

    def _observation(self) -> dict[str, np.ndarray]:
        obs = super()._observation()
        p: VisionPerception = self.perception
        assert p.last_camera is not None and p.last_bscan is not None
        obs["camera"] = downsample(p.last_camera, self.image_size)
        obs["oct"] = p.last_bscan[:, :, None].copy()
        return obs

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return draw_vision_overlay(self)


def draw_vision_overlay(env: OCTScanVisionEnv) -> np.ndarray:
    """RGB uint8 (H, W, 3) camera frame with the desired path, target, detections and a B-scan inset."""
    p: VisionPerception = env.perception
    if p.last_camera is None:
        raise RuntimeError("call reset() before render()")
    img = p.last_camera.copy()
    cam = env.cfg.camera
    path_px = p.reprojected_path()  # desired path in the current image (estimated camera motion)
    cv2.polylines(
        img,
        [np.round(path_px).astype(np.int32).reshape(-1, 1, 2)],
        False,
        (255, 220, 0),
        1,
        cv2.LINE_AA,
    )
    idx = min(env.task.index, len(path_px) - 1)
    tgt = path_px[idx]
    cv2.drawMarker(img, (round(tgt[0]), round(tgt[1])), (255, 140, 0), cv2.MARKER_CROSS, 16, 2)
    u0, v0, u1, v1 = (round(v) for v in cam.visibility_rect)
    cv2.rectangle(img, (u0, v0), (u1, v1), (230, 60, 60), 1)
    det = p.detections
    for k, z in enumerate(det.get("raw_px", [])):
        f = det["filtered_px"][k]
        cv2.drawMarker(
            img, (round(f[0]), round(f[1])), (255, 0, 255), cv2.MARKER_TILTED_CROSS, 12, 1
        )
        if z is not None:
            cv2.circle(img, (round(z[0]), round(z[1])), 8, (255, 255, 0), 1, cv2.LINE_AA)
    corners = det.get("charuco_corners")
    if corners is not None:
        for c in corners[::3]:
            cv2.circle(img, (round(c[0]), round(c[1])), 2, (0, 255, 255), -1)
    # B-scan inset (raw | processed), bottom right
    if p.last_bscan is not None and p.last_processed is not None:
        inset = np.hstack([p.last_bscan, p.last_processed])
        inset = cv2.resize(
            inset,
            (inset.shape[1] * 3 // 2, inset.shape[0] * 3 // 2),
            interpolation=cv2.INTER_NEAREST,
        )
        ih, iw = inset.shape
        y0, x0 = img.shape[0] - ih - 4, img.shape[1] - iw - 4
        img[y0 : y0 + ih, x0 : x0 + iw] = inset[:, :, None]
        cv2.rectangle(img, (x0 - 1, y0 - 1), (x0 + iw, y0 + ih), (255, 255, 255), 1)
    f = env.features
    info = env._last_info
    err = info.get("errors", {})
    state = int(f.contact) if f is not None else 0
    lines = [
        f"target {env.task.index + 1}/{env.task.n}  {info.get('phase', '')}",
        f"contact (B-scan) {STATE_NAMES[state]}  h_i {det.get('h_i')}",
        f"image err {err.get('image_px', float('nan')):.2f} px  depth {err.get('depth_mm', float('nan')):.2f} mm",
        f"coverage {100 * env.task.coverage:.0f}%",
    ]
    put_text_lines(img, lines, outline=True)
    return img
