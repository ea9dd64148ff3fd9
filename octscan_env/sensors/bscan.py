"""OCT B-scan synthesis (SPEC §5): what the probe images, from the true geometry.

The B-scan is polar: row ``i`` is depth from the probe axis, column ``j`` the A-line angle over
360°. Rows ``[0, h_s)`` are the bright sheath, ``[h_s, h_s + h_m)`` the marker band; row
``h_s + h_m + k`` images the gaps in ``((k - 1) px, k px]`` outside the sheath (row ``h_s + h_m``
holds gap <= 0, i.e. tissue touching the sheath). Tissue starts at each A-line's hit depth and
decays by Beer-Lambert (``exp(-2 mu_t z)``, round trip) under exponential speckle, with additive
noise, isolated salt pixels and small bright clusters (so each filtering step of the paper is
needed), log-compressed to uint8.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from octscan_env.config import BScanConfig
from octscan_env.sim.tissue import Plane, Surface, aline_basis, aline_cos_sin, aline_hits

POOL_COLUMNS = 4096  # noise-pool A-lines per config (about 0.6 MB at 80 rows; a power of 2)
POOL_SEED = 20240611  # the pool is fixed per config; every frame picks its columns with the env rng


@functools.lru_cache(maxsize=4)
def noise_pool(cfg: BScanConfig) -> tuple[np.ndarray, np.ndarray]:
    """Noisy A-lines of ``cfg``, every pixel independent: the bands (P, band) uint8, and the
    depth windows (P, L + 1, L) uint8 (a read-only view, L = rows - band): window ``o`` of
    column ``p`` is the A-line below the bands when the tissue starts at row ``rows - o``.

    Pixels follow the model of the module docstring: Beer-Lambert decay ``exp(-2 mu_t z)`` times
    exponential speckle, plus exponential background, log-compressed, plus Gaussian noise.
    """
    rng = np.random.default_rng(POOL_SEED)
    n_depth = cfg.rows - cfg.band
    k = 255.0 / cfg.dynamic_range_db  # [grey/dB]
    lo = cfg.signal_db - cfg.dynamic_range_db
    # depth index m = rows below the tissue surface + n_depth (m < n_depth: above the surface)
    z = np.arange(2 * n_depth) - n_depth  # (2 L,)
    decay = np.where(z >= 0, np.exp(-2.0 * cfg.mu_t * cfg.pixel_size * np.maximum(z, 0)), 0.0)
    shape = (POOL_COLUMNS, 2 * n_depth)
    intensity = decay * 10 ** (cfg.signal_db / 10) * rng.standard_exponential(shape)
    intensity += 10 ** (cfg.noise_floor_db / 10) * rng.standard_exponential(shape)
    grey = 10.0 * k * (np.log10(intensity) - lo / 10.0)
    grey += cfg.additive_std * rng.standard_normal(shape)
    depth = np.clip(grey, 0, 255).astype(np.uint8)  # (P, 2 L)
    band_db = np.full(cfg.band, cfg.signal_db + 2.0)
    band_db[cfg.h_s :] = cfg.signal_db - 4.0  # (band,) sheath, marker band
    bshape = (POOL_COLUMNS, cfg.band)
    bgrey = (band_db - lo) * k + 1.5 * k * rng.standard_exponential(bshape)
    bgrey += cfg.additive_std * rng.standard_normal(bshape)
    band = np.clip(bgrey, 0, 255).astype(np.uint8)  # (P, band)
    band.setflags(write=False)
    depth.setflags(write=False)
    return band, np.lib.stride_tricks.sliding_window_view(depth, n_depth, axis=1)


class BScanSimulator:
    """Synthesises B-scans for one surface and probe (sheath radius ``r_sheath``)."""

    def __init__(self, cfg: BScanConfig | None = None, r_sheath: float = 0.6) -> None:
        self.cfg = cfg or BScanConfig()
        if r_sheath <= 0:
            raise ValueError(f"r_sheath must be > 0 mm, got {r_sheath}")
        self.r_sheath = float(r_sheath)
        self._cos_sin = aline_cos_sin(self.cfg.n_alines)  # (n_alines, 2) of the A-line angles
        self._pool: tuple[np.ndarray, np.ndarray] | None = None  # noise_pool(cfg), looked up once

    def hit_gaps(self, surface: Surface, tip: np.ndarray, n: np.ndarray) -> np.ndarray:
        """Gap outside the sheath (n_alines,) [mm] along each A-line (inf: no tissue)."""
        if type(surface) is not Plane:
            return aline_hits(surface, tip, n, self.cfg.n_alines) - self.r_sheath
        # one origin: Plane.intersect_rays with its distance once; A-line directions
        # cos(theta) e1 + sin(theta) e2 around n (tissue.aline_basis, scalar math)
        dirs = self._cos_sin @ np.array(aline_basis(n))  # (n_alines, 3)
        sd = surface.signed_distance(tip)
        if sd < 0:
            return np.full(len(dirs), -self.r_sheath)
        dn = dirs @ surface.normal  # (n_alines,)
        hit = dn < -1e-12
        # the A-lines that miss divide by -1 instead (np.errstate costs more than the division)
        lam = np.where(hit, -sd / np.where(hit, dn, -1.0), np.inf)
        return lam - self.r_sheath

    def synthesize(self, gaps: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """uint8 (rows, n_alines) B-scan from per-A-line gaps [mm]; noise drawn from ``rng`` only.

        Each A-line is a column of the config's noise pool (:func:`noise_pool`, independent
        pixels) picked by ``rng``, shifted to its tissue depth; then salt pixels and clusters.
        """
        c = self.cfg
        gaps = np.asarray(gaps, dtype=float)
        if gaps.shape != (c.n_alines,):
            raise ValueError(f"gaps must have shape ({c.n_alines},), got {gaps.shape}")
        if np.isnan(gaps).any():
            raise ValueError("gaps must not contain NaN (use inf for 'no tissue')")
        n_band = c.band
        # first tissue row: gap <= 0 -> band, (k-1, k] px -> band + k; no tissue (inf) -> past
        # the last row
        start_f = n_band + np.ceil(np.maximum(gaps, 0.0) * (1.0 / c.pixel_size) - 1e-9)
        start = np.minimum(start_f, c.rows).astype(np.intp)  # (n_alines,)
        if self._pool is None:
            self._pool = noise_pool(c)
        band, windows = self._pool
        # one draw of raw bits: 16-bit words for the pool columns, salt and cluster positions
        n_salt, n_cl = rng.binomial(c.rows * c.n_alines, c.salt_prob), rng.poisson(c.cluster_rate)
        n_words = c.n_alines + n_salt + 2 * n_cl
        u = rng.bit_generator.random_raw(-(-n_words // 4)).view(np.uint16)[:n_words]
        # (n_alines,) pool columns, as intp (a uint16 index takes NumPy's slower casting path)
        col = (u[: c.n_alines] & (POOL_COLUMNS - 1)).astype(np.intp)
        img = np.empty((c.rows, c.n_alines), dtype=np.uint8)
        cv2.transpose(band.take(col, axis=0), dst=img[:n_band])  # sheath and marker bands
        cv2.transpose(windows[col, c.rows - start], dst=img[n_band:])  # tissue from `start` down
        # isolated salt pixels and small clusters (dust, reflections) below the bands; a 16-bit
        # word w picks index (w n) >> 16 of n (a few words: plain Python integers)
        extra = u[c.n_alines :].tolist()
        flat = img.reshape(-1)
        for w in extra[:n_salt]:
            flat[(w * img.size) >> 16] = 255
        k = c.cluster_size
        for wr, wc in zip(extra[n_salt : n_salt + n_cl], extra[n_salt + n_cl :], strict=True):
            r = n_band + ((wr * (c.rows - k + 1 - n_band)) >> 16)
            col_ = (wc * (c.n_alines - k + 1)) >> 16
            img[r : r + k, col_ : col_ + k] = 255
        return img

    def render(
        self, surface: Surface, tip: np.ndarray, n: np.ndarray, rng: np.random.Generator
    ) -> np.ndarray:
        """B-scan of the probe at ``tip`` (3,) with direction ``n`` (3,), both in the surface frame."""
        return self.synthesize(self.hit_gaps(surface, tip, n), rng)
