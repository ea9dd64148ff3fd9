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

import math

import numpy as np
import scipy.special

from octscan_env.config import BScanConfig
from octscan_env.sim.tissue import Surface

_Q16 = (np.arange(1 << 16) + 0.5) / (1 << 16)  # (65536,) quantile grid of 16-bit uniforms
EXP16 = (-np.log(_Q16)).astype(np.float32)  # exponential(1) inverse CDF
NORM16 = scipy.special.ndtri(_Q16).astype(np.float32)  # standard normal inverse CDF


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
        # (2 rows,) indexed by k + rows for k rows below the surface, k in [-rows, rows)
        self._decay_pad = np.concatenate([np.zeros(c.rows, np.float32), self._decay])
        # sheath and marker bands (bright, slightly textured)
        self._band_db = np.full((c.band, 1), c.signal_db + 2.0)
        self._band_db[c.h_s :] = c.signal_db - 4.0
        self._lo = c.signal_db - c.dynamic_range_db
        # noise tables with the constants folded in (grey = k 10 log10(I) + std g - k lo)
        k = 255.0 / c.dynamic_range_db  # [grey/dB]
        self._k = np.float32(10.0 * k)
        self._signal_decay = (self._decay_pad * 10 ** (c.signal_db / 10)).astype(np.float32)
        self._bg_tab = (EXP16 * 10 ** (c.noise_floor_db / 10)).astype(np.float32)
        self._add_tab = (NORM16 * c.additive_std - k * self._lo).astype(np.float32)
        self._band_grey = (self._band_db * k).astype(np.float32)  # (band, 1)
        theta = np.linspace(0.0, 2.0 * math.pi, c.n_alines, endpoint=False)  # A-line angles
        self._cos, self._sin = np.cos(theta), np.sin(theta)

    def hit_gaps(self, surface: Surface, tip: np.ndarray, n: np.ndarray) -> np.ndarray:
        """Gap outside the sheath (n_alines,) [mm] along each A-line (inf: no tissue)."""
        # A-line directions cos(theta) e1 + sin(theta) e2 around n, with the basis of
        # tissue.orthonormal_basis (scalar cross products: NumPy overhead dominates at 3 floats)
        n0, n1, n2 = (float(v) for v in n)
        h = (1.0, 0.0, 0.0) if abs(n0) < 0.9 else (0.0, 1.0, 0.0)
        a = (n1 * h[2] - n2 * h[1], n2 * h[0] - n0 * h[2], n0 * h[1] - n1 * h[0])
        na = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
        e1 = np.array(a) / na
        e2 = np.array([n1 * e1[2] - n2 * e1[1], n2 * e1[0] - n0 * e1[2], n0 * e1[1] - n1 * e1[0]])
        dirs = self._cos[:, None] * e1 + self._sin[:, None] * e2  # (n_alines, 3)
        origins = np.broadcast_to(np.asarray(tip, dtype=float), dirs.shape)
        return surface.intersect_rays(origins, dirs) - self.r_sheath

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
        # (zero above it), times the surface reflectivity
        decay = np.take(self._signal_decay, k + c.rows)
        # all noise from one draw of raw bits: 16-bit uniforms mapped through inverse-CDF tables
        # (exponential speckle and background, Gaussian additive noise); a 16-bit quantile grid
        # resolves the distributions to 1/65536 (tails to 11.8 / 4.3 sigma) at a third of the
        # cost of float draws
        n = c.rows * c.n_alines
        u = rng.bit_generator.random_raw(-(-3 * n // 4)).view(np.uint16)[: 3 * n]
        u = u.reshape(3, c.rows, c.n_alines)
        speckle = np.take(EXP16, u[0])  # multiplicative, exponential intensity
        intensity = decay * speckle + np.take(self._bg_tab, u[1])  # > 0 (background > 0)
        grey = np.log10(intensity) * self._k  # (db - lo) * 255 / range, without the offset
        grey[: c.band] = (
            self._band_grey + np.float32(1.5 * 255.0 / c.dynamic_range_db) * speckle[: c.band]
        )  # sheath and marker bands
        grey += np.take(self._add_tab, u[2])  # additive Gaussian noise and the -lo offset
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
