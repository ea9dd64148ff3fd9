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

import numpy as np

from octscan_env.config import BScanConfig
from octscan_env.sim.oct import aline_hit_distances
from octscan_env.sim.tissue import Surface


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

    def hit_gaps(self, surface: Surface, tip: np.ndarray, n: np.ndarray) -> np.ndarray:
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
        self, surface: Surface, tip: np.ndarray, n: np.ndarray, rng: np.random.Generator
    ) -> np.ndarray:
        """B-scan of the probe at ``tip`` (3,) with direction ``n`` (3,), both in the surface frame."""
        return self.synthesize(self.hit_gaps(surface, tip, n), rng)
