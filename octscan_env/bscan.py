"""OCT B-scan synthesis and the contact detection of paper §VI-B (SPEC §5).

The B-scan is polar: row ``i`` is depth from the probe axis, column ``j`` the A-line angle over
360°. Rows ``[0, h_s)`` are the bright sheath, ``[h_s, h_s + h_m)`` the marker band; row
``h_s + h_m + k`` images the gaps in ``((k - 1) px, k px]`` outside the sheath (row ``h_s + h_m``
holds gap <= 0, i.e. tissue touching the sheath). Tissue starts at each A-line's hit depth and
decays by Beer-Lambert (``exp(-2 mu_t z)``, round trip) under exponential speckle, with additive
noise, isolated salt pixels and small bright clusters (so each filtering step of the paper is
needed), log-compressed to uint8.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from octscan_env.config import _check
from octscan_env.oct import ContactState, aline_hit_distances
from octscan_env.tissue import Cylinder, Plane


@dataclass(frozen=True)
class BScanConfig:
    """Size, optics, noise and processing thresholds of the synthetic B-scan."""

    rows: int = 80  # [px] depth samples: h_s + h_m + 70 -> 3.5 mm outside the sheath (paper §VI)
    n_alines: int = 96  # [px] A-lines (columns) over 360 deg
    pixel_size: float = 0.05  # [mm/px] axial sampling
    h_s: int = 6  # [px] sheath band
    h_m: int = 4  # [px] marker band
    mu_t: float = 3.0  # [1/mm] attenuation (Beer-Lambert, applied on the round trip)
    dynamic_range_db: float = 40.0  # [dB] mapped to 0..255
    signal_db: float = 0.0  # [dB] tissue surface reflectivity (0 dB = full scale)
    noise_floor_db: float = -32.0  # [dB] mean background (speckle-like, exponential)
    additive_std: float = 6.0  # [grey levels] Gaussian noise after compression
    salt_prob: float = 5e-4  # [-] probability of an isolated saturated pixel
    cluster_rate: float = 1.0  # [-] mean number of small bright clusters per image (Poisson)
    cluster_size: int = 2  # [px] side of a cluster (its area, 4 px, is below min_area)
    threshold: int = 110  # [grey] binarisation threshold
    min_neighbours: int = 2  # [-] a white pixel with fewer white 8-neighbours is noise
    min_area: int = 12  # [px] connected groups smaller than this are noise
    contact_px: int = 0  # [px] h_i <= h_s + h_m + contact_px counts as contact

    def __post_init__(self) -> None:
        _check(
            self.rows >= 36 and self.n_alines >= 36,
            f"B-scan must be >= 36x36, got {self.rows}x{self.n_alines}",
        )
        _check(self.pixel_size > 0, f"pixel_size must be > 0 mm/px, got {self.pixel_size}")
        _check(self.h_s >= 1 and self.h_m >= 0, "h_s must be >= 1 px and h_m >= 0 px")
        _check(
            self.h_s + self.h_m < self.rows - 2,
            "the sheath and marker bands must leave rows for tissue",
        )
        _check(self.mu_t >= 0, "mu_t must be >= 0 1/mm")
        _check(self.dynamic_range_db > 0, "dynamic_range_db must be > 0")
        _check(self.noise_floor_db < self.signal_db, "noise floor must be below the tissue signal")
        _check(
            self.additive_std >= 0 and 0 <= self.salt_prob < 0.05,
            "additive_std >= 0, salt_prob in [0, 0.05)",
        )
        _check(
            self.cluster_rate >= 0 and self.cluster_size >= 1,
            "cluster_rate >= 0, cluster_size >= 1",
        )
        _check(0 < self.threshold < 255, "threshold must be in (0, 255)")
        _check(0 <= self.min_neighbours <= 8, "min_neighbours must be in [0, 8]")
        _check(self.min_area >= 1 and self.contact_px >= 0, "min_area >= 1 px, contact_px >= 0 px")

    @property
    def band(self) -> int:
        """h_s + h_m: first row outside the sheath and marker bands."""
        return self.h_s + self.h_m

    def range_rows(self, range_mm: float) -> int:
        """Last row (inclusive) imaging a gap within ``range_mm`` of the sheath."""
        return self.band + math.floor(range_mm / self.pixel_size + 1e-9)


@dataclass
class ContactDetection:
    """Result of the §VI-B processing."""

    state: ContactState
    h_i: int | None  # [px] row of the nearest remaining tissue pixel (None: nothing left)
    gap_mm: float | None  # [mm] (h_i - h_s - h_m) * pixel size
    processed: np.ndarray  # (rows, n_alines) uint8 binary image after filtering (255 = tissue)


_NEIGHBOURS = np.ones((3, 3), dtype=np.float32)  # 8-neighbourhood, centre excluded
_NEIGHBOURS[1, 1] = 0.0


class BScanSimulator:
    """Synthesises B-scans for one surface and probe (sheath radius ``r_sheath``)."""

    def __init__(self, cfg: BScanConfig | None = None, r_sheath: float = 0.6) -> None:
        self.cfg = cfg or BScanConfig()
        if r_sheath <= 0:
            raise ValueError(f"r_sheath must be > 0 mm, got {r_sheath}")
        self.r_sheath = float(r_sheath)
        c = self.cfg
        self._rows_i = np.arange(c.rows, dtype=np.int64)[:, None]  # (rows, 1)
        decay = np.exp(
            -2.0 * c.mu_t * c.pixel_size * np.arange(c.rows)
        )  # (rows,) per row below the surface
        self._decay = decay.astype(np.float32)
        # sheath and marker bands (bright, slightly textured)
        self._band_db = np.full((c.band, 1), c.signal_db + 2.0)
        self._band_db[c.h_s :] = c.signal_db - 4.0
        self._lo = c.signal_db - c.dynamic_range_db

    def hit_gaps(self, surface: Plane | Cylinder, tip: np.ndarray, n: np.ndarray) -> np.ndarray:
        """Gap outside the sheath (n_alines,) [mm] along each A-line (inf: no tissue)."""
        _, dist = aline_hit_distances(surface, tip, n, self.cfg.n_alines)
        return dist - self.r_sheath

    def synthesize(self, gaps: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """uint8 (rows, n_alines) B-scan from per-A-line gaps [mm]; noise drawn from ``rng`` only."""
        c = self.cfg
        gaps = np.asarray(gaps, dtype=float)
        if gaps.shape != (c.n_alines,):
            raise ValueError(f"gaps must have shape ({c.n_alines},), got {gaps.shape}")
        if np.isnan(gaps).any():
            raise ValueError("gaps must not contain NaN (use inf for 'no tissue')")
        # first tissue row: gap <= 0 -> band, (k-1, k] px -> band + k; no tissue -> past the last row
        with np.errstate(invalid="ignore"):
            start_f = c.band + np.ceil(np.maximum(gaps, 0.0) / c.pixel_size - 1e-9)  # (n_alines,)
        start = np.where(np.isfinite(start_f), np.minimum(start_f, c.rows), c.rows).astype(np.int64)
        k = self._rows_i - start[None, :]  # (rows, n_alines) rows below the tissue surface
        # Beer-Lambert on the round trip, exp(-2 mu_t z), tabulated per row below the surface
        decay = np.where(k >= 0, self._decay[np.clip(k, 0, c.rows - 1)], np.float32(0.0))
        # one uniform draw for all noise (faster than three generator calls): exponential speckle
        # and background by inversion, Gaussian additive noise by Box-Muller
        # (4, rows, n_alines) uniform in (0, 1]
        u = 1.0 - rng.random((4, c.rows, c.n_alines), dtype=np.float32)
        speckle = -np.log(u[0])  # multiplicative, exponential intensity
        background = -np.log(u[1]) * np.float32(10 ** (c.noise_floor_db / 10))
        gauss = np.sqrt(-2.0 * np.log(u[2])) * np.cos(np.float32(2.0 * np.pi) * u[3])
        intensity = np.float32(10 ** (c.signal_db / 10)) * decay * speckle + background
        db = 10.0 * np.log10(np.maximum(intensity, np.float32(1e-12)))
        db[: c.band] = self._band_db + 1.5 * speckle[: c.band]
        grey = (db - self._lo) * (255.0 / c.dynamic_range_db)
        grey += np.float32(c.additive_std) * gauss
        img = np.clip(grey, 0, 255).astype(np.uint8)
        # isolated salt pixels and small clusters (dust, reflections) below the bands
        n_salt = rng.binomial(img.size, c.salt_prob)
        if n_salt:
            idx = rng.integers(0, img.size, n_salt)
            img.reshape(-1)[idx] = 255
        n_cl = rng.poisson(c.cluster_rate)
        if n_cl:
            r0 = rng.integers(c.band, c.rows - c.cluster_size + 1, n_cl)
            c0 = rng.integers(0, c.n_alines - c.cluster_size + 1, n_cl)
            for r, col in zip(r0, c0, strict=True):
                img[r : r + c.cluster_size, col : col + c.cluster_size] = 255
        return img

    def render(
        self, surface: Plane | Cylinder, tip: np.ndarray, n: np.ndarray, rng: np.random.Generator
    ) -> np.ndarray:
        """B-scan of the probe at ``tip`` (3,) with direction ``n`` (3,), both in the surface frame."""
        return self.synthesize(self.hit_gaps(surface, tip, n), rng)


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
