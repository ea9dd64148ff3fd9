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
    """The filtered B-scan below the bands (its groups are labelled only when asked for)."""

    binary: np.ndarray  # (rows - row0, n_alines) uint8, 1 = tissue after the isolated-pixel filter
    min_area: int  # [px] groups smaller than this are noise
    row0: int  # B-scan row of the first row of ``binary`` (the rows above are the bands)

    def mask(self) -> np.ndarray:
        """(rows, n_alines) bool pixels of the kept groups."""
        labels, stats, roll = _label(self.binary)
        keep = stats[:, cv2.CC_STAT_AREA] >= self.min_area
        keep[0] = False  # background
        k = np.take(keep, labels)
        if roll is not None:
            k = np.roll(k, roll, axis=1)
        else:
            n = labels.shape[1] // 2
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
    # (OpenCV calls: at 70 x 96 pixels NumPy's comparison + multiply cost several times more)
    _, many = cv2.threshold(box[:, 1:-1], cfg.min_neighbours, 1, cv2.THRESH_BINARY)
    cv2.bitwise_and(binary, many, dst=binary)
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


TOP_WINDOW = 12  # [rows] the groups are labelled in this many rows from the first tissue row


def _large_groups(binary: np.ndarray, min_area: int, row0: int) -> tuple[int | None, _Groups]:
    """Top row of the 8-connected groups of at least ``min_area`` pixels (None: no such group)
    in ``binary`` (the B-scan rows from ``row0`` down), and the groups, with the A-lines wrapping
    around (360 deg).

    The groups are labelled in the ``TOP_WINDOW`` rows from the first row holding tissue: a group
    with ``min_area`` pixels there is large; one smaller there that reaches the window's last row
    may be larger below, and decides only when it starts above every large one (then the whole
    image is labelled, as when the window holds no large group)."""
    _, r0, _, n_rows = cv2.boundingRect(binary)  # the first row holding tissue
    if n_rows == 0:
        return None, _Groups(binary, min_area, row0)
    top = None
    if r0 + TOP_WINDOW < binary.shape[0]:
        top = _window_top(binary[r0 : r0 + TOP_WINDOW], min_area)
    if top is None:  # undecided in the window: every row
        top = _top_of_large(binary, min_area)
    else:
        top += r0
    return top, _Groups(binary, min_area, row0)


def _window_top(win: np.ndarray, min_area: int) -> int | None:
    """Top row of the large groups in the window ``win`` when it decides it, else None."""
    _, stats, _ = _label(win)
    n = len(win)
    best, open_top = n, n  # top rows of the large groups, of the small ones that may grow below
    for _, top, _, height, area in stats[1:].tolist():  # a few groups: plain Python
        if area >= min_area:
            best = min(best, top)
        elif top + height >= n:
            open_top = min(open_top, top)
    if best == n or open_top < best:
        return None
    return best


def _top_of_large(binary: np.ndarray, min_area: int) -> int | None:
    """Top row of the groups of at least ``min_area`` pixels of ``binary`` (None: none)."""
    _, stats, _ = _label(binary)
    keep = stats[1:, cv2.CC_STAT_AREA] >= min_area
    tops = stats[1:, cv2.CC_STAT_TOP][keep]
    return int(tops.min()) if tops.size else None


def _label(binary: np.ndarray) -> tuple[np.ndarray, np.ndarray, int | None]:
    """8-connected labels and stats of ``binary`` with the A-lines wrapping around: of the image
    started at an empty A-line (its column returned; no group crosses the seam), or, tissue in
    every A-line (None), of the image repeated twice side by side, so a group crossing the
    0/360 deg seam is seen whole in the middle (the pieces cut at the borders are subsets of
    whole groups, so they can neither lower the top row nor be larger)."""
    col_max = cv2.reduce(binary, 0, cv2.REDUCE_MAX)[0]  # (n_alines,) 0: an empty A-line
    j = int(col_max.argmin())  # the first empty one, if any
    if col_max[j] == 0:
        rolled = np.concatenate([binary[:, j:], binary[:, :j]], axis=1) if j else binary
        _, labels, stats, _ = cv2.connectedComponentsWithStats(rolled, connectivity=8)
        return labels, stats, j
    _, labels, stats, _ = cv2.connectedComponentsWithStats(
        np.hstack([binary, binary]), connectivity=8
    )
    return labels, stats, None
