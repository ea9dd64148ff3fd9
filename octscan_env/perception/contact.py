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
    # isolated pixels: neighbour count; A-lines wrap around (360 deg) so pad by one column each side
    padded = cv2.copyMakeBorder(binary, 0, 0, 1, 1, cv2.BORDER_WRAP)
    box = cv2.boxFilter(padded, cv2.CV_16S, (3, 3), normalize=False, borderType=cv2.BORDER_CONSTANT)
    count = box[:, 1:-1] - binary  # white 8-neighbours (the 3x3 sum without the centre)
    binary[count < cfg.min_neighbours] = 0
    mask = _large_groups(binary, cfg.min_area)  # (rows, n_alines) bool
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


def _large_groups(binary: np.ndarray, min_area: int) -> np.ndarray:
    """Pixels (rows, n_alines) bool of the 8-connected groups of at least ``min_area`` pixels,
    with the A-lines wrapping around (360 deg)."""
    n = binary.shape[1]
    # groups of pixels: area of each 8-connected component, with the A-lines wrapping around
    empty = np.flatnonzero(~binary.any(axis=0))
    if empty.size:
        # roll an empty A-line to the image border: no group crosses the seam of the rolled image
        j = int(empty[0])
        _, labels, stats, _ = cv2.connectedComponentsWithStats(
            np.roll(binary, -j, axis=1), connectivity=8
        )
        keep = stats[:, cv2.CC_STAT_AREA] >= min_area
        keep[0] = False  # background
        mask = np.roll(np.take(keep, labels), j, axis=1)  # (rows, n_alines)
    else:
        # tissue in every A-line: the image repeated twice side by side, so a group crossing the
        # 0/360 deg seam is seen whole in the middle
        doubled = np.hstack([binary, binary])
        _, labels, stats, _ = cv2.connectedComponentsWithStats(doubled, connectivity=8)
        area = stats[:, cv2.CC_STAT_AREA].copy()
        area[0] = 0  # background
        big = np.maximum(area[labels[:, :n]], area[labels[:, n:]])  # (rows, n_alines)
        mask = big >= min_area
    return mask
