"""Diagnostic image-plane view for people (OpenCV, CPU, no display needed)."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

STATE_NAMES = ("I: no tissue", "II: tissue seen", "III: contact")


def put_text_lines(img: np.ndarray, lines: list[str], outline: bool = False) -> None:
    """Write status lines at the top left; ``outline`` adds a dark halo for busy backgrounds."""
    for i, line in enumerate(lines):
        org = (10, 20 + 18 * i)
        if outline:
            cv2.putText(img, line, org, cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(img, line, org, cv2.FONT_HERSHEY_SIMPLEX, 0.5, (240, 240, 240), 1, cv2.LINE_AA)


def draw_diagnostic(env: Any) -> np.ndarray:
    """RGB uint8 (H, W, 3): real-image view with path, target, probe, visibility rectangle."""
    cam = env.cfg.camera
    img = np.full((cam.height, cam.width, 3), 40, dtype=np.uint8)
    s = env.state
    kin = env.kin
    cam_t = s.camera if s is not None else np.zeros(3)
    # desired path, seen from the current camera
    pts = kin.project(env.task.targets - cam_t)
    cv2.polylines(
        img,
        [np.round(pts).astype(np.int32).reshape(-1, 1, 2)],
        False,
        (90, 200, 90),
        1,
        cv2.LINE_AA,
    )
    covered = pts[env.task.covered]
    for p in covered[::2]:
        cv2.circle(img, (round(p[0]), round(p[1])), 1, (60, 255, 60), -1)
    u0, v0, u1, v1 = (round(v) for v in cam.visibility_rect)
    cv2.rectangle(img, (u0, v0), (u1, v1), (220, 60, 60), 1)
    tgt = pts[env.task.index]
    cv2.drawMarker(img, (round(tgt[0]), round(tgt[1])), (255, 220, 0), cv2.MARKER_CROSS, 14, 2)
    if s is not None:
        axis = kin.probe_axis_points(s.q_true[:3]) + (
            s.tip_ck - kin.instrument_pose(s.q_true[:3]).tip
        )
        ax_px = kin.project(axis[axis[:, 2] > 1.0])
        cv2.polylines(
            img,
            [np.round(ax_px).astype(np.int32).reshape(-1, 1, 2)],
            False,
            (200, 200, 255),
            3,
            cv2.LINE_AA,
        )
        tip = kin.project_point(s.tip_ck)
        cv2.circle(img, (round(tip[0]), round(tip[1])), 5, (255, 80, 80), -1)
        info = env.last_info
        err = info.get("errors", {})
        lines = [
            f"target {env.task.index + 1}/{env.task.n}  {info.get('phase', '')}",
            f"contact {STATE_NAMES[int(s.contact)]}  gap {s.gap:+.2f} mm",
            f"image {err.get('image_px', float('nan')):.2f} px  depth {err.get('depth_mm', float('nan')):.2f} mm",
            f"orient {err.get('orientation', float('nan')):.3f}  coverage {100 * env.task.coverage:.0f}%",
        ]
        put_text_lines(img, lines)
    return img


def draw_vision_overlay(env: Any) -> np.ndarray:
    """RGB uint8 (H, W, 3) camera frame with the desired path, target, detections and a B-scan inset."""
    p = env.sensing.perception
    reading = env.sensing.last_reading
    if reading is None:
        raise RuntimeError("call reset() before render()")
    img = reading.frame.full().copy()  # the full frame is rendered here if nobody asked yet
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
    if p.last_contact is not None:
        inset = np.hstack([reading.bscan, p.last_contact.processed])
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
    info = env.last_info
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
