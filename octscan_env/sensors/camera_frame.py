"""Lazy camera frames: render only the views the pipeline asks for (full, grey, region, small).

A :class:`CameraFrame` captures the true state of one step (camera translation, instrument centre
line, probe direction, active occluders, the noise draw) and renders a view on demand with the
scene of its :class:`~octscan_env.sensors.camera.CameraRenderer` (:class:`CameraSensor` captures
one per step):

- ``full()``: the 720x576 frame (marker re-acquisition, ``render()``);
- ``grey(scale)``: the luma frame at a scale, rendered in grey directly (the ChArUco frames);
- ``region(u0, v0, u1, v1)``: a full-resolution crop (the marker search windows), rendered by
  warping the texture with the homography translated into the window; ``prepare_regions`` merges
  nearby windows into one render;
- ``downsampled((h, w))``: the observation, rendered at that size directly (homography scaled into
  the small image, from a texture pre-shrunk to that scale so the board does not alias).

Every view is ``x_out = s (u - o) + (s - 1) / 2`` of the full image (per axis, ``u`` full pixels):
lighting and cylinder texture maps are bilinear upsamplings of the renderer's coarse grid
evaluated at the view's pixels, the instrument is drawn from primitives computed once per frame.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from octscan_env.config import Occluder
from octscan_env.sensors.camera import CameraRenderer, downsample
from octscan_env.sensors.instrument_draw import (
    ONE,
    SHIFT,
    InstrumentPrimitives,
    draw_instrument,
    instrument_primitives,
)

NOISE_PAD = 64  # [px] margin of the noise tiles (random crop offset per frame)
# [px] extra pixels a merged region render may cost: one render call (about ten OpenCV / NumPy
# calls) costs about as much as rendering this many more pixels
MERGE_PX = 16000


def _view_matrix(scale: tuple[float, float], offset: tuple[float, float]) -> np.ndarray:
    """(3, 3) full-resolution pixel -> view pixel: ``x = s (u - o) + (s - 1) / 2`` per axis."""
    sx, sy = scale
    return np.array(
        [
            [sx, 0.0, sx * (0.5 - offset[0]) - 0.5],
            [0.0, sy, sy * (0.5 - offset[1]) - 0.5],
            [0.0, 0.0, 1.0],
        ]
    )


def _interp_matrix(n_out: int, n_grid: int, n_full: int, s: float, o: float) -> np.ndarray:
    """(n_out, n_grid) weights of the bilinear upsampling of a grid (cv2.resize convention)."""
    u = (np.arange(n_out) + 0.5) / s - 0.5 + o  # view pixel -> full pixel
    g = np.clip((u + 0.5) * (n_grid / n_full) - 0.5, 0.0, n_grid - 1.0)  # -> grid coordinate
    i0 = np.minimum(np.floor(g).astype(np.int64), n_grid - 2)
    t = g - i0
    M = np.zeros((n_out, n_grid), dtype=np.float32)
    rows = np.arange(n_out)
    M[rows, i0] = 1.0 - t
    M[rows, i0 + 1] = t
    return M


def upsample_grid(
    grid: np.ndarray,
    full_size: tuple[int, int],
    scale: tuple[float, float],
    offset: tuple[float, float],
    size: tuple[int, int],
) -> np.ndarray:
    """The bilinear upsampling of ``grid`` (gh, gw) to the full image ``full_size = (W, H)``
    (``cv2.resize``), evaluated on the view's pixels only; ``size = (w, h)`` of the view."""
    W, H = full_size
    gh, gw = grid.shape
    if offset == (0.0, 0.0) and size == (round(scale[0] * W), round(scale[1] * H)):
        # the full frame or a resize of it: the same convention as cv2.resize
        return cv2.resize(grid, size, interpolation=cv2.INTER_LINEAR)
    cx, cy = W // gw, H // gh
    if scale == (1.0, 1.0) and cx * gw == W and cy * gh == H:
        # a crop at an integer cell ratio: resize the covering cells (one cell of margin so the
        # interpolation at the crop border sees the same neighbours), then crop; bit-identical
        u0, v0 = round(offset[0]), round(offset[1])
        w, h = size
        i0, j0 = max(0, u0 // cx - 1), max(0, v0 // cy - 1)
        i1, j1 = min(gw, (u0 + w - 1) // cx + 2), min(gh, (v0 + h - 1) // cy + 2)
        sub = grid[j0:j1, i0:i1]
        big = cv2.resize(sub, ((i1 - i0) * cx, (j1 - j0) * cy), interpolation=cv2.INTER_LINEAR)
        x0, y0 = u0 - i0 * cx, v0 - j0 * cy
        return big[y0 : y0 + h, x0 : x0 + w]
    My = _interp_matrix(size[1], gh, H, scale[1], offset[1])  # (h, gh)
    Mx = _interp_matrix(size[0], gw, W, scale[0], offset[0])  # (w, gw)
    out = My @ grid.astype(np.float32) @ Mx.T
    if grid.dtype == np.uint8:
        return np.clip(out + 0.5, 0, 255).astype(np.uint8)
    return out.astype(np.float32)


class NoiseTiles:
    """Gaussian sensor-noise tiles of an episode, drawn lazily per view size from one seed."""

    def __init__(self, seed: int, std: float) -> None:
        self.seed = seed
        self.std = std
        self._tiles: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}

    def tile(self, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
        """Positive and negative parts (h + pad, w + pad, 3) uint8 of the tile for views of h x w."""
        if (h, w) not in self._tiles:
            rng = np.random.default_rng([self.seed, h, w])
            t = np.round(rng.standard_normal((h + NOISE_PAD, w + NOISE_PAD, 3)) * self.std)
            self._tiles[(h, w)] = (
                np.clip(t, 0, 255).astype(np.uint8),
                np.clip(-t, 0, 255).astype(np.uint8),
            )
        return self._tiles[(h, w)]


class CameraFrame:
    """One step's camera image, rendered lazily from the true state captured at that step."""

    def __init__(
        self,
        renderer: CameraRenderer,
        camera_t: np.ndarray,
        axis_ck: np.ndarray,
        direction: np.ndarray,
        occluders: Sequence[Occluder] = (),
        specular: Sequence[tuple[int, int]] = (),
        noise: tuple[NoiseTiles, int, int] | None = None,
    ) -> None:
        self.renderer = renderer
        self.camera_t = np.asarray(camera_t, dtype=float)  # (3,) [mm] F_ck origin in F_c0
        self.axis_ck = np.asarray(axis_ck, dtype=float)  # (M, 3) [mm]
        self.direction = np.asarray(direction, dtype=float)  # (3,)
        self.occluders = tuple(occluders)  # those active in this frame
        self.specular = tuple(specular)  # [px] spot centres (full resolution)
        self.noise = noise  # (tiles, row offset, column offset)
        self.width, self.height = renderer.camera.width, renderer.camera.height
        self._full: np.ndarray | None = None
        self._covers: list[tuple[tuple[int, int, int, int], np.ndarray]] = []  # rendered regions
        self._small: dict[tuple[int, int], np.ndarray] = {}
        self._prim: InstrumentPrimitives | None = None
        self._grids: tuple[np.ndarray, np.ndarray | None, np.ndarray | None] | None = None
        self._grey: dict[float, np.ndarray] = {}  # grey views by scale
        self._tex_h: dict[float, tuple[np.ndarray, np.ndarray | None]] = {}  # texture -> full px
        self._h: np.ndarray | None = None  # (3, 3) full texture -> full-resolution pixel (plane)
        self.views_rendered: list[str] = []  # "full" / "region" / "downsampled" (diagnostics)

    # ------------------------------------------------------------------ public views
    def full(self) -> np.ndarray:
        """RGB uint8 (H, W, 3) full-resolution frame (rendered once, then cached; do not modify)."""
        if self._full is None:
            self._full = self._render((1.0, 1.0), (0.0, 0.0), (self.width, self.height))
            self.views_rendered.append("full")
        return self._full

    def grey(self, scale: float = 1.0) -> np.ndarray:
        """uint8 grey frame at ``scale`` of the full resolution (``cv2.COLOR_RGB2GRAY`` of
        :meth:`full` at 1, to rounding on anti-aliased edges), rendered in grey directly when the
        light is white and noise-free (cached per scale)."""
        if scale not in self._grey:
            c = self.renderer.cfg
            w, h = round(self.width * scale), round(self.height * scale)
            if self._full is not None or c.noise_std > 0 or not self.renderer.white:
                g = cv2.cvtColor(self.full(), cv2.COLOR_RGB2GRAY)
                if scale != 1.0:
                    g = downsample(g, (h, w))
            else:
                g = self._render((w / self.width, h / self.height), (0.0, 0.0), (w, h), grey=True)
                self.views_rendered.append("grey")
            self._grey[scale] = g
        return self._grey[scale]

    def region(self, u0: int, v0: int, u1: int, v1: int) -> np.ndarray:
        """RGB uint8 (v1 - v0, u1 - u0, 3) crop of the full frame; the box must lie in the image."""
        if not (0 <= u0 < u1 <= self.width and 0 <= v0 < v1 <= self.height):
            raise ValueError(
                f"region {(u0, v0, u1, v1)} outside the {self.width}x{self.height} image"
            )
        if self._full is not None:
            return self._full[v0:v1, u0:u1]
        for (a0, b0, a1, b1), img in self._covers:
            if a0 <= u0 and b0 <= v0 and u1 <= a1 and v1 <= b1:
                return img[v0 - b0 : v1 - b0, u0 - a0 : u1 - a0]
        self.views_rendered.append("region")
        return self._render((1.0, 1.0), (float(u0), float(v0)), (u1 - u0, v1 - v0))

    def prepare_regions(self, boxes: Sequence[tuple[int, int, int, int]]) -> None:
        """Hint that ``region`` will be asked for these boxes (clipped to the image): when their
        bounding box is not much larger than the boxes together, render it once and serve them
        from it (fewer, larger renders cost less than many small ones)."""
        W, H = self.width, self.height
        clipped = [
            (max(0, a), max(0, b), min(W, c), min(H, d))
            for a, b, c, d in boxes
            if min(W, c) - max(0, a) >= 2 and min(H, d) - max(0, b) >= 2
        ]
        if len(clipped) < 2 or self._full is not None:
            return
        u0, v0 = min(b[0] for b in clipped), min(b[1] for b in clipped)
        u1, v1 = max(b[2] for b in clipped), max(b[3] for b in clipped)
        area = sum((c - a) * (d - b) for a, b, c, d in clipped)
        if (u1 - u0) * (v1 - v0) <= max(4.0 * area, area + MERGE_PX):
            self.views_rendered.append("region")
            img = self._render((1.0, 1.0), (float(u0), float(v0)), (u1 - u0, v1 - v0))
            self._covers.append(((u0, v0, u1, v1), img))

    def downsampled(self, size: tuple[int, int]) -> np.ndarray:
        """RGB uint8 (h, w, 3) view at ``size = (h, w)``, rendered at that size (cached)."""
        h, w = int(size[0]), int(size[1])
        if h <= 0 or w <= 0:
            raise ValueError(f"downsampled size must be positive (height, width), got {size}")
        if (h, w) == (self.height, self.width):
            return self.full()
        if (h, w) not in self._small:
            self._small[(h, w)] = self._render(
                (w / self.width, h / self.height), (0.0, 0.0), (w, h)
            )
            self.views_rendered.append("downsampled")
        return self._small[(h, w)]

    # ------------------------------------------------------------------ rendering
    def _render(
        self,
        scale: tuple[float, float],
        offset: tuple[float, float],
        size: tuple[int, int],
        grey: bool = False,
    ) -> np.ndarray:
        """RGB (or, ``grey``, luma) uint8 view; ``grey`` needs white light and no noise."""
        img = self._tissue(scale, offset, size, grey)
        white, dark = ((255,), (round(0.299 * 25 + 0.587 * 8 + 0.114 * 8),)) if grey else (
            (255, 255, 255), (25, 8, 8))  # fmt: skip
        sx, sy = scale
        A = _view_matrix(scale, offset) if self.specular or self.occluders else None
        r = self.renderer
        for u, v in self.specular:
            assert A is not None
            c = A[:2, :2] @ np.array([u, v]) + A[:2, 2]
            rad = round(r.cfg.specular_radius * 0.5 * (sx + sy) * ONE)
            cv2.circle(
                img, (round(c[0] * ONE), round(c[1] * ONE)), rad, white, -1, cv2.LINE_AA, SHIFT,
            )  # fmt: skip
        draw_instrument(img, self.primitives(), scale, offset, grey)
        for occ in self.occluders:
            assert A is not None
            c = A[:2, :2] @ np.asarray(occ.center, dtype=float) + A[:2, 2]
            rad = round(occ.radius * 0.5 * (sx + sy) * ONE)
            cv2.circle(
                img, (round(c[0] * ONE), round(c[1] * ONE)), rad, dark, -1, cv2.LINE_AA, SHIFT
            )
        if self.noise is not None:
            self._add_noise(img, scale, offset)
        return img

    def primitives(self) -> InstrumentPrimitives:
        """The instrument's projected pieces (computed once per frame)."""
        if self._prim is None:
            r, c = self.renderer, self.renderer.cfg
            self._prim = instrument_primitives(
                r.kin, self.axis_ck, self.direction, radius=r.radius,
                marker_radius=c.marker_radius, marker_length=c.marker_length, tip_cap=c.tip_cap,
                near=c.near_mm, light_ref=c.light_ref_mm, sheath_rgb=c.sheath_rgb,
                marker_rgb=c.marker_rgb,
            )  # fmt: skip
        return self._prim

    def _coarse(self) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """Light (gh, gw) uint8 and, for a cylinder, texture maps (gh, gw) float32 [texture px]."""
        if self._grids is None:
            self._grids = self.renderer.coarse_shade(self.camera_t)
        return self._grids

    def _texture(self, factor: float, plane: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """The texture used at view scale ``factor`` and, for a ``plane``, its (3, 3) homography
        to full-resolution pixels (per frame; None for a cylinder, drawn from its texture maps)."""
        hit = self._tex_h.get(factor)
        if hit is None:
            r = self.renderer
            tex = r.texture_at(factor)
            tex2full = None
            if plane:
                if self._h is None:
                    self._h = r.homography(self.camera_t)  # once per frame
                f = tex.shape[1] / r.texture.shape[1]  # actual texture scale
                # board (x, y, 1) -> F_ck point -> pixel, from the used texture's pixels (the
                # full texture: the identity, skipped)
                tex2full = self._h
                if f != 1.0:
                    o = 0.5 / f - 0.5
                    tex2full = self._h @ np.array([[1 / f, 0.0, o], [0.0, 1 / f, o], [0, 0, 1]])
            hit = self._tex_h[factor] = (tex, tex2full)
        return hit

    def _tissue(
        self,
        scale: tuple[float, float],
        offset: tuple[float, float],
        size: tuple[int, int],
        grey: bool = False,
    ) -> np.ndarray:
        r = self.renderer
        c = r.cfg
        W, H = self.width, self.height
        w, h = size
        shade_g, mx_g, my_g = self._coarse()
        tex, tex2full = self._texture(min(1.0, max(scale)), plane=mx_g is None)
        shade = upsample_grid(shade_g, (W, H), scale, offset, (w, h))
        if mx_g is None:
            assert tex2full is not None
            Hm = _view_matrix(scale, offset) @ tex2full
            grey_img = cv2.warpPerspective(
                tex, Hm, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                borderValue=c.tissue_grey,
            )  # fmt: skip
        else:
            assert my_g is not None
            f = tex.shape[1] / r.texture.shape[1]
            if f != 1.0:  # texture px -> shrunk texture px, on the coarse grid (affine: commutes
                # with the bilinear upsampling)
                mx_g, my_g = ((m + 0.5) * np.float32(f) - 0.5 for m in (mx_g, my_g))
            map_x = upsample_grid(mx_g, (W, H), scale, offset, (w, h))
            map_y = upsample_grid(my_g, (W, H), scale, offset, (w, h))
            grey_img = cv2.remap(
                tex, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                borderValue=c.tissue_grey,
            )  # fmt: skip
        lit = cv2.multiply(grey_img, shade, scale=1.0 / 255.0)
        if grey:
            return lit
        if r.white:
            return cv2.cvtColor(lit, cv2.COLOR_GRAY2RGB)
        return cv2.merge([cv2.convertScaleAbs(lit, alpha=g) for g in c.tint])

    def _add_noise(
        self, img: np.ndarray, scale: tuple[float, float], offset: tuple[float, float]
    ) -> None:
        assert self.noise is not None
        tiles, oy, ox = self.noise
        h, w = img.shape[:2]
        if scale == (1.0, 1.0):  # full frame or a crop of it: the same noise pixels
            pos, neg = tiles.tile(self.height, self.width)
            y0, x0 = oy + round(offset[1]), ox + round(offset[0])
        else:
            pos, neg = tiles.tile(h, w)
            y0, x0 = oy, ox
        cv2.add(img, pos[y0 : y0 + h, x0 : x0 + w], dst=img)
        cv2.subtract(img, neg[y0 : y0 + h, x0 : x0 + w], dst=img)


class CameraSensor:
    """The endoscopic camera of one env: captures lazy :class:`CameraFrame` s of the true state.

    Every random draw (specular spots, the episode's noise tiles, the per-frame noise offset)
    comes from the ``rng`` given to :meth:`capture`.
    """

    def __init__(self, renderer: CameraRenderer) -> None:
        self.renderer = renderer
        self._tiles: NoiseTiles | None = None

    def reset(self) -> None:
        """New episode: the noise tiles and specular spots are redrawn from the next ``rng``."""
        self.renderer.reset_random_features()
        self._tiles = None

    def capture(
        self,
        camera_t: np.ndarray,
        axis_ck: np.ndarray,
        direction: np.ndarray,
        rng: np.random.Generator,
        occluders: Sequence[Occluder] = (),
        frame: int = 0,
    ) -> CameraFrame:
        """The lazy frame seen from F_ck = F_c0 + ``camera_t`` (3,) [mm] with the instrument
        centre line ``axis_ck`` (M, 3) in F_ck and probe direction (3,); ``frame`` selects the
        active occluders."""
        r = self.renderer
        specular = r.specular_spots(rng)  # drawn once per episode
        noise = None
        if r.cfg.noise_std > 0:
            if self._tiles is None:
                self._tiles = NoiseTiles(int(rng.integers(2**63)), r.cfg.noise_std)
            oy, ox = (int(v) for v in rng.integers(0, NOISE_PAD, 2))
            noise = (self._tiles, oy, ox)
        active = [o for o in occluders if o.active(frame)]
        return CameraFrame(r, camera_t, axis_ck, direction, active, specular, noise)
