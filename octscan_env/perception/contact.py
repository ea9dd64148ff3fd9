"""Contact detection from the B-scan (paper §VI-B): threshold, bands, isolated pixels, groups."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from octscan_env.config import BScanConfig
from octscan_env.sim.oct import ContactState


@dataclass
class ContactDetection:
    """Result of the §VI-B processing."""

    state: ContactState
    h_i: int | None  # [px] row of the nearest remaining tissue pixel (None: nothing left)
    gap_mm: float | None  # [mm] (h_i - h_s - h_m) * pixel size
    processed: np.ndarray  # (rows, n_alines) uint8 binary image after filtering (255 = tissue)


_NEIGHBOURS = np.ones((3, 3), dtype=np.float32)  # 8-neighbourhood, centre excluded
_NEIGHBOURS[1, 1] = 0.0


def detect_contact(img: np.ndarray, cfg: BScanConfig, range_mm: float) -> ContactDetection:
    """Paper §VI-B: threshold, drop the bands, remove isolated pixels, drop small groups, find h_i.

    III (contact) when ``h_i <= h_s + h_m + contact_px``; II when tissue remains within
    ``range_mm`` of the sheath; I otherwise.
    """
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.shape != (cfg.rows, cfg.n_alines) or img.dtype != np.uint8:
        raise ValueError(
            f"expected a uint8 B-scan of shape ({cfg.rows}, {cfg.n_alines}), got {img.dtype} {img.shape}"
        )
    if range_mm <= 0:
        raise ValueError(f"range_mm must be > 0, got {range_mm}")
    _, binary = cv2.threshold(img, cfg.threshold, 1, cv2.THRESH_BINARY)
    binary[: cfg.band] = 0  # rows closer than h_s + h_m are the sheath and marker bands
    n = cfg.n_alines
    # isolated pixels: neighbour count; A-lines wrap around (360 deg) so pad by one column each side
    padded = cv2.copyMakeBorder(binary, 0, 0, 1, 1, cv2.BORDER_WRAP)
    count = cv2.filter2D(padded, cv2.CV_16S, _NEIGHBOURS, borderType=cv2.BORDER_CONSTANT)[:, 1:-1]
    binary[count < cfg.min_neighbours] = 0
    # groups of pixels: area of each 8-connected component, on the image repeated twice side by
    # side so a group crossing the 0/360 deg seam is seen whole in the middle
    doubled = np.hstack([binary, binary])
    _, labels, stats, _ = cv2.connectedComponentsWithStats(doubled, connectivity=8)
    area = stats[:, cv2.CC_STAT_AREA].copy()
    area[0] = 0  # background
    big = np.maximum(area[labels[:, :n]], area[labels[:, n:]])  # (rows, n_alines)
    mask = big >= cfg.min_area
    processed = mask.astype(np.uint8) * 255
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return ContactDetection(ContactState.NONE, None, None, processed)
    h_i = int(rows[0])  # shortest vertical distance from the top (probe) to the remaining pixels
    gap = (h_i - cfg.band) * cfg.pixel_size
    if h_i <= cfg.band + cfg.contact_px:
        state = ContactState.CONTACT
    elif h_i <= cfg.range_rows(range_mm):
        state = ContactState.NEAR
    else:
        state = ContactState.NONE
    return ContactDetection(state, h_i, gap, processed)
