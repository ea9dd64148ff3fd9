"""Endoscopic camera rendering with OpenCV on the CPU (no GL, no display).

The tissue is textured with a ChArUco board lying on it (centred on the path region): a plane is
drawn with one exact homography warp of a precomputed texture, a cylinder by ray casting a coarse
pixel grid, upsampling the texture maps and ``cv2.remap``. The light at the endoscope tip gives a
``cos^k / distance^2`` fall-off (computed on the same coarse grid). The instrument is drawn after
the tissue as a projected cylinder (sheath radius) with two coloured markers (bending-section end
and probe tip), so it occludes the tissue. Optional specular spots and occluders (dark blobs
covering a region for some frames) exercise the tracker.

Frames: the surface is defined in F_c0; the camera F_ck is F_c0 translated by ``camera`` (3,).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from octscan_env.config import CameraConfig, Occluder, RenderConfig, RobotConfig, SurfaceConfig
from octscan_env.sensors.board import BoardModel, board_texture, charuco_board, shrunk_texture
from octscan_env.sensors.camera_grid import CylinderRayGrid
from octscan_env.sensors.instrument_draw import ONE as _ONE
from octscan_env.sensors.instrument_draw import SHIFT as _SHIFT
from octscan_env.sensors.instrument_draw import draw_instrument, instrument_primitives
from octscan_env.sim.kinematics import Kinematics
from octscan_env.sim.simulator import SimState
from octscan_env.sim.tissue import Plane, Surface


class CameraRenderer:
    """Renders 720x576 (configurable) RGB endoscopic frames of one scene."""

    def __init__(
        self,
        camera: CameraConfig,
        surface: SurfaceConfig,
        robot: RobotConfig,
        config: RenderConfig | None = None,
        board: BoardModel | None = None,
    ) -> None:
        self.camera = camera
        self.cfg = config or RenderConfig()
        # the board on the tissue (shared with the pose estimator); centred on F_c0's point if None
        self.geometry = board or BoardModel(surface, self.cfg)
        g = self.geometry
        self.surface_cfg = surface
        self.surface: Surface = g.surface
        self.kin = Kinematics(robot, camera)
        self.K = self.kin.K
        self.radius = self.cfg.instrument_radius or robot.sheath_radius  # [mm]
        c = self.cfg
        self.board = g.board
        self.texture = board_texture(c)
        self.e1, self.e2, self.board2c0_t = g.e1, g.e2, g.board2c0_t
        ppm = c.texture_px_per_mm
        pad = c.margin_mm * ppm
        # texture pixel -> board mm (x, y, 1)
        self.tex2board = np.array(
            [[1 / ppm, 0.0, -pad / ppm], [0.0, 1 / ppm, -pad / ppm], [0.0, 0.0, 1.0]]
        )
        self._h0 = (
            self.K @ np.column_stack([self.e1, self.e2, self.board2c0_t]) @ self.tex2board
        )  # (3, 3) texture pixel -> image pixel for the camera at F_c0
        W, H = camera.width, camera.height
        gw, gh = c.grid
        # coarse grid at pixel positions consistent with cv2.resize's centre alignment
        gu = (np.arange(gw) + 0.5) * (W / gw) - 0.5
        gv = (np.arange(gh) + 0.5) * (H / gh) - 0.5
        uu, vv = np.meshgrid(gu, gv)  # (gh, gw)
        self._grid_rays = np.stack(
            [(uu - camera.cx) / camera.fx, (vv - camera.cy) / camera.fy, np.ones_like(uu)], axis=-1
        ).reshape(-1, 3)  # (gh * gw, 3) un-normalised rays, z = 1
        self._grid_norm = np.linalg.norm(self._grid_rays, axis=1)  # (gh * gw,)
        self.vignette = (1.0 / self._grid_norm) ** c.light_exponent  # cos^k of the off-axis angle
        self.grid_dirs = self._grid_rays / self._grid_norm[:, None]  # (G, 3) unit rays
        self.white = all(g == 1.0 for g in c.tint)
        if isinstance(self.surface, Plane):
            # (G,) m.r, < 0 where the ray meets the plane
            dm = self.grid_dirs @ self.surface.normal
            self._plane_hit = dm < -1e-9
            # light at camera height h above the plane = _plane_light / h^2
            self._plane_light = self.vignette * np.abs(dm) ** 3 * c.light_ref_mm**2
            # shade (grey levels) = _shade0 + _shade1 min(_plane_light / h^2, 1), 0 off the plane
            self._shade0 = np.where(self._plane_hit, 255.0 * c.ambient, 0.0).reshape(c.grid[::-1])
            self._shade1 = np.where(self._plane_hit, 255.0 * (1 - c.ambient), 0.0).reshape(
                c.grid[::-1]
            )
            self._plane_light_g = self._plane_light.reshape(c.grid[::-1])  # (gh, gw)
        self._textures: dict[float, np.ndarray] = {}
        self._specular: list[tuple[int, int]] = []
        self._cyl_grid: CylinderRayGrid | None = None  # built on first use (cylinder only)
        self._noise: tuple[np.ndarray, np.ndarray] | None = None

    def __getstate__(self) -> dict[str, object]:
        state = self.__dict__.copy()
        state.pop("board")  # cv2.aruco objects do not pickle; rebuilt (cached) on load
        state.pop("texture")
        state["_textures"] = {}  # derived from the config, rebuilt on use
        return state

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        c = self.cfg
        self.board = charuco_board(c.board_squares, c.square_mm, c.marker_mm, c.dictionary)
        self.texture = board_texture(c)

    # ------------------------------------------------------------------ rendering
    def render(
        self,
        camera_t: np.ndarray,
        axis_ck: np.ndarray,
        direction: np.ndarray,
        occluders: Sequence[Occluder] = (),
        frame: int = 0,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        """RGB uint8 (H, W, 3) view from F_ck = F_c0 + ``camera_t``.

        ``axis_ck`` (M, 3): instrument centre line in F_ck whose last two points are the bending
        end and the OCT tip; ``direction`` (3,): probe direction n.
        """
        img = self._tissue(np.asarray(camera_t, dtype=float))
        for u, v in self.specular_spots(rng):
            cv2.circle(
                img, (u, v), round(self.cfg.specular_radius), (255, 255, 255), -1, cv2.LINE_AA
            )
        self._draw_instrument(
            img, np.asarray(axis_ck, dtype=float), np.asarray(direction, dtype=float)
        )
        for occ in occluders:
            if occ.active(frame):
                c = (round(occ.center[0] * _ONE), round(occ.center[1] * _ONE))
                cv2.circle(img, c, round(occ.radius * _ONE), (25, 8, 8), -1, cv2.LINE_AA, _SHIFT)
        if self.cfg.noise_std > 0 and rng is not None:
            self._add_noise(img, rng)
        return img

    def coarse_light(self, camera_t: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Lighting factor (G,) on the coarse grid and, for a cylinder, the grid's surface points
        (G, 3) in F_c0 (None for a plane)."""
        s = self.surface
        a = self.cfg.ambient
        if isinstance(s, Plane):
            # light = vignette |m.r| (ref / lam)^2 with lam = h / (-m.r), h = camera height above
            # the plane: a precomputed grid times 1 / h^2 (the camera only translates)
            h = s.signed_distance(camera_t)
            if h <= 0:
                return np.zeros_like(self._plane_light), None
            light = np.minimum(self._plane_light / max(h, 1e-6) ** 2, 1.0)
            return np.where(self._plane_hit, a + (1 - a) * light, 0.0), None
        origins = np.broadcast_to(camera_t, self._grid_rays.shape)
        dirs = self.grid_dirs
        lam = s.intersect_rays(origins, dirs)  # (G,) [mm]
        hit = np.isfinite(lam) & (lam > 0)
        lam_s = np.where(hit, lam, 1.0)
        X = origins + dirs * lam_s[:, None]  # (G, 3) F_c0
        w = s.perp(X)
        normals = s.sign * w / np.linalg.norm(w, axis=1, keepdims=True)
        cos_inc = np.abs(np.einsum("ij,ij->i", normals, dirs))
        light = self.vignette * cos_inc * (self.cfg.light_ref_mm / lam_s) ** 2
        return np.where(hit, a + (1 - a) * np.minimum(light, 1.0), 0.0), X  # (G,)

    def homography(self, camera_t: np.ndarray) -> np.ndarray:
        """(3, 3) texture pixel -> image pixel of the plane seen from F_ck = F_c0 + camera_t."""
        # board (x, y, 1) -> F_ck point -> pixel: K [e1 e2 (O - cam)] = K [e1 e2 O] - K cam e3'
        # (the texture -> board map keeps e3' = (0, 0, 1))
        H = self._h0.copy()
        H[:, 2] -= self.K @ np.asarray(camera_t, dtype=float)
        return H

    def cylinder_texture_grid(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Texture pixel coordinates (gh, gw) float32 x and y of the coarse grid's points X (G, 3)."""
        gw, gh = self.cfg.grid
        xy = self.geometry.cylinder_board_xy(X)  # (G, 2) [mm]
        ppm, pad = self.cfg.texture_px_per_mm, self.cfg.margin_mm * self.cfg.texture_px_per_mm
        mx = (xy[:, 0] * ppm + pad).astype(np.float32).reshape(gh, gw)
        my = (xy[:, 1] * ppm + pad).astype(np.float32).reshape(gh, gw)
        return mx, my

    def coarse_grids(
        self, camera_t: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """Light (G,) on the coarse grid and, for a cylinder, its texture pixel coordinates x, y
        (gh, gw) float32 (precomputed ray directions; see :mod:`octscan_env.sensors.camera_grid`)."""
        if isinstance(self.surface, Plane):
            return self.coarse_light(camera_t)[0], None, None
        if self._cyl_grid is None:
            self._cyl_grid = CylinderRayGrid(self)
        return self._cyl_grid(camera_t)

    def coarse_shade(
        self, camera_t: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """Light on the coarse grid as grey levels (gh, gw) uint8, and the cylinder's texture
        maps (:meth:`coarse_grids`)."""
        if isinstance(self.surface, Plane):
            h = self.surface.signed_distance(camera_t)  # camera height above the plane
            if h <= 0:
                return np.zeros(self.cfg.grid[::-1], dtype=np.uint8), None, None
            light = np.minimum(self._plane_light_g * (1.0 / max(h, 1e-6) ** 2), 1.0)
            return (self._shade0 + self._shade1 * light).astype(np.uint8), None, None
        light, mx, my = self.coarse_grids(camera_t)
        shade = np.clip(light * 255.0, 0, 255).astype(np.uint8).reshape(self.cfg.grid[::-1])
        return shade, mx, my

    def texture_at(self, factor: float) -> np.ndarray:
        """The board texture for a view at scale ``factor``: pre-shrunk below 0.75 (no aliasing)."""
        if factor > 0.75:
            return self.texture
        if factor not in self._textures:
            self._textures[factor] = shrunk_texture(self.cfg, factor)
        return self._textures[factor]

    def _tissue(self, camera_t: np.ndarray) -> np.ndarray:
        W, H = self.camera.width, self.camera.height
        shade, mx, my = self.coarse_shade(camera_t)
        # light on the coarse grid, upsampled; it multiplies the grey texture
        shade = cv2.resize(shade, (W, H), interpolation=cv2.INTER_LINEAR)
        if mx is None or my is None:
            grey = cv2.warpPerspective(
                self.texture,
                self.homography(camera_t),
                (W, H),
                flags=cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=self.cfg.tissue_grey,
            )
        else:
            map_x = cv2.resize(mx, (W, H), interpolation=cv2.INTER_LINEAR)
            map_y = cv2.resize(my, (W, H), interpolation=cv2.INTER_LINEAR)
            grey = cv2.remap(
                self.texture,
                map_x,
                map_y,
                cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=self.cfg.tissue_grey,
            )
        lit = cv2.multiply(grey, shade, scale=1.0 / 255.0)
        if self.white:
            return cv2.cvtColor(lit, cv2.COLOR_GRAY2RGB)
        # tinted light: per-channel gain (merging scaled copies beats cv2.multiply by a scalar)
        return cv2.merge([cv2.convertScaleAbs(lit, alpha=g) for g in self.cfg.tint])

    def specular_spots(self, rng: np.random.Generator | None) -> list[tuple[int, int]]:
        if self.cfg.n_specular and not self._specular and rng is not None:
            W, H = self.camera.width, self.camera.height
            uv = rng.uniform([0.15 * W, 0.15 * H], [0.85 * W, 0.85 * H], (self.cfg.n_specular, 2))
            self._specular = [(int(u), int(v)) for u, v in uv]
        return self._specular

    def _add_noise(self, img: np.ndarray, rng: np.random.Generator) -> None:
        """Sensor noise: a random crop of a Gaussian noise tile drawn (once per episode) from ``rng``.

        The tile is split into its positive and negative parts so two saturating uint8 OpenCV
        operations apply it (much cheaper than int16 arithmetic on the full frame).
        """
        H, W = img.shape[:2]
        if self._noise is None:
            tile = np.round(rng.standard_normal((H + 64, W + 64, 3)) * self.cfg.noise_std)
            self._noise = (
                np.clip(tile, 0, 255).astype(np.uint8),
                np.clip(-tile, 0, 255).astype(np.uint8),
            )
        oy, ox = (int(v) for v in rng.integers(0, 64, 2))
        pos, neg = (n[oy : oy + H, ox : ox + W] for n in self._noise)
        cv2.add(img, pos, dst=img)
        cv2.subtract(img, neg, dst=img)

    def reset_random_features(self) -> None:
        """Forget the noise tile and specular spots: redrawn from the next ``rng`` (new episode)."""
        self._noise = None
        self._specular = []

    def _draw_instrument(self, img: np.ndarray, axis_ck: np.ndarray, direction: np.ndarray) -> None:
        c = self.cfg
        prim = instrument_primitives(
            self.kin,
            axis_ck,
            direction,
            radius=self.radius,
            marker_radius=c.marker_radius,
            marker_length=c.marker_length,
            tip_cap=c.tip_cap,
            near=c.near_mm,
            light_ref=c.light_ref_mm,
            sheath_rgb=c.sheath_rgb,
            marker_rgb=c.marker_rgb,
        )
        draw_instrument(img, prim)


def instrument_axis_ck(kin: Kinematics, state: SimState) -> np.ndarray:
    """True instrument centre line in F_ck (M, 3), shifted like ``SimState.tip_ck`` (contact)."""
    pts = kin.probe_axis_points(state.q_true[:3])  # (M, 3), the last point is the model's tip
    return pts + (state.tip_ck - pts[-1])  # shifted by the tissue-contact deflection


def render_camera(
    renderer: CameraRenderer,
    state: SimState,
    kin: Kinematics,
    occluders: Sequence[Occluder] = (),
    frame: int = 0,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """RGB uint8 (H, W, 3) camera frame of a simulator state (``kin``: the true robot model)."""
    return renderer.render(
        state.camera, instrument_axis_ck(kin, state), state.direction, occluders, frame, rng
    )


def downsample(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize an image to ``size = (height, width)`` with area averaging (anti-aliased)."""
    h, w = int(size[0]), int(size[1])
    if h <= 0 or w <= 0:
        raise ValueError(f"downsample size must be positive (height, width), got {size}")
    if img.ndim < 2:
        raise ValueError(f"expected an image (H, W[, C]), got shape {img.shape}")
    # exact halvings first (INTER_LINEAR at scale 1/2 is a 2x2 box average, and much faster than
    # INTER_AREA on the full frame), then area averaging for the remainder
    while (
        img.shape[0] >= 2 * h
        and img.shape[1] >= 2 * w
        and img.shape[0] % 2 == 0
        and img.shape[1] % 2 == 0
    ):
        img = cv2.resize(
            img, (img.shape[1] // 2, img.shape[0] // 2), interpolation=cv2.INTER_LINEAR
        )
    if img.shape[:2] == (h, w):
        return img
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
