"""Contact detection from the B-scan (paper §VI-B): threshold, bands, isolated pixels, groups."""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from octscan_env.config import BScanConfig
from octscan_env.sim.oct import ContactState


@dataclass
class ContactDetection:
    """Result of the §VI-B processing (the filtered image is built only when asked for)."""

    state: ContactState
    h_i: int | None  # [px] row of the nearest remaining tissue pixel (None: nothing left)
    gap_mm: float | None  # [mm] (h_i - h_s - h_m) * pixel size
    _groups: _Groups | None = field(default=None, repr=False)

    @property
    def processed(self) -> np.ndarray:
        """(rows, n_alines) uint8 binary image after filtering (255 = tissue)."""
        assert self._groups is not None
        return self._groups.mask().astype(np.uint8) * 255


@dataclass(frozen=True)
class _Groups:
    """Connected components of the filtered B-scan below the bands: labels of the image started
    at column ``roll`` (or, ``roll`` None, of the image doubled side by side) and the kept labels."""

    labels: np.ndarray  # (rows - row0, n_alines) or (rows - row0, 2 n_alines) int32
    keep: np.ndarray  # (n_labels,) bool, groups of at least min_area pixels
    roll: int | None
    row0: int  # B-scan row of the first labelled row (the rows above are the bands)

    def mask(self) -> np.ndarray:
        """(rows, n_alines) bool pixels of the kept groups."""
        k = np.take(self.keep, self.labels)
        if self.roll is not None:
            k = np.roll(k, self.roll, axis=1)
        else:
            n = self.labels.shape[1] // 2
            k = k[:, :n] | k[:, n:]
        return np.vstack([np.zeros((self.row0, k.shape[1]), dtype=bool), k])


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
    # rows closer than h_s + h_m are the sheath and marker bands: only the rows below are kept
    _, binary = cv2.threshold(img[cfg.band :], cfg.threshold, 1, cv2.THRESH_BINARY)
    # isolated pixels: neighbour count; A-lines wrap around (360 deg) so pad by one column each
    # side (the zero rows above and below are the dropped bands and the image end)
    padded = cv2.copyMakeBorder(binary, 0, 0, 1, 1, cv2.BORDER_WRAP)
    box = cv2.boxFilter(padded, -1, (3, 3), normalize=False, borderType=cv2.BORDER_CONSTANT)
    # a white pixel keeps when its 3x3 sum (itself + white 8-neighbours) exceeds min_neighbours
    np.multiply(binary, box[:, 1:-1] > cfg.min_neighbours, out=binary)
    top, groups = _large_groups(binary, cfg.min_area, cfg.band)
    if top is None:
        return ContactDetection(ContactState.NONE, None, None, groups)
    h_i = top + cfg.band  # shortest vertical distance from the top (probe) to the tissue pixels
    gap = (h_i - cfg.band) * cfg.pixel_size
    if h_i <= cfg.band + cfg.contact_px:
        state = ContactState.CONTACT
    elif h_i <= cfg.range_rows(range_mm):
        state = ContactState.NEAR
    else:
        state = ContactState.NONE
    return ContactDetection(state, h_i, gap, groups)


def _large_groups(binary: np.ndarray, min_area: int, row0: int) -> tuple[int | None, _Groups]:
    """Top row of the 8-connected groups of at least ``min_area`` pixels (None: no such group)
    in ``binary`` (the B-scan rows from ``row0`` down), and the groups, with the A-lines wrapping
    around (360 deg)."""
    empty = np.flatnonzero(~binary.any(axis=0))
    if empty.size:
        # start the image at an empty A-line: no group crosses the seam of the rolled image
        j = int(empty[0])
        rolled = np.concatenate([binary[:, j:], binary[:, :j]], axis=1) if j else binary
        _, labels, stats, _ = cv2.connectedComponentsWithStats(rolled, connectivity=8)
        roll: int | None = j
    else:
        # tissue in every A-line: the image repeated twice side by side, so a group crossing the
        # 0/360 deg seam is seen whole in the middle (the pieces cut at the borders are subsets
        # of whole groups, so they cannot lower the top row)
        _, labels, stats, _ = cv2.connectedComponentsWithStats(
            np.hstack([binary, binary]), connectivity=8
        )
        roll = None
    keep = stats[:, cv2.CC_STAT_AREA] >= min_area
    keep[0] = False  # background
    tops = stats[keep, cv2.CC_STAT_TOP]
    top = int(tops.min()) if tops.size else None
    return top, _Groups(labels, keep, roll, row0)
