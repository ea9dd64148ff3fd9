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

import math
from collections.abc import Sequence

import cv2
import numpy as np

from octscan_env.config import CameraConfig, Occluder, RenderConfig, RobotConfig, SurfaceConfig
from octscan_env.sensors.board import BoardModel, board_texture, charuco_board
from octscan_env.sim.kinematics import Kinematics
from octscan_env.sim.simulator import SimState
from octscan_env.sim.tissue import Plane, Surface

_SHIFT = 4  # fractional bits for sub-pixel polygon vertices
_ONE = 1 << _SHIFT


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
        self._vignette = (1.0 / self._grid_norm) ** c.light_exponent  # cos^k of the off-axis angle
        self._grid_dirs = self._grid_rays / self._grid_norm[:, None]  # (G, 3) unit rays
        self._white = all(g == 1.0 for g in c.tint)
        if isinstance(self.surface, Plane):
            # (G,) m.r, < 0 where the ray meets the plane
            dm = self._grid_dirs @ self.surface.normal
            self._plane_hit = dm < -1e-9
            # light at camera height h above the plane = _plane_light / h^2
            self._plane_light = self._vignette * np.abs(dm) ** 3 * c.light_ref_mm**2
        self._specular: list[tuple[int, int]] = []
        self._noise: tuple[np.ndarray, np.ndarray] | None = None

    def __getstate__(self) -> dict[str, object]:
        state = self.__dict__.copy()
        state.pop("board")  # cv2.aruco objects do not pickle; rebuilt (cached) on load
        state.pop("texture")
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
        for u, v in self._specular_spots(rng):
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

    def _tissue(self, camera_t: np.ndarray) -> np.ndarray:
        cam = self.camera
        W, H = cam.width, cam.height
        gw, gh = self.cfg.grid
        s = self.surface
        a = self.cfg.ambient
        if isinstance(s, Plane):
            # light = vignette |m.r| (ref / lam)^2 with lam = h / (-m.r), h = camera height above
            # the plane: a precomputed grid times 1 / h^2 (the camera only translates)
            h = s.signed_distance(camera_t)
            light = (
                np.minimum(self._plane_light / max(h, 1e-6) ** 2, 1.0)
                if h > 0
                else np.zeros_like(self._plane_light)
            )
            light = np.where(self._plane_hit & (h > 0), a + (1 - a) * light, 0.0)
            X = None
        else:
            origins = np.broadcast_to(camera_t, self._grid_rays.shape)
            dirs = self._grid_dirs
            lam = s.intersect_rays(origins, dirs)  # (G,) [mm]
            hit = np.isfinite(lam) & (lam > 0)
            lam_s = np.where(hit, lam, 1.0)
            X = origins + dirs * lam_s[:, None]  # (G, 3) F_c0
            w = s.perp(X)
            normals = s.sign * w / np.linalg.norm(w, axis=1, keepdims=True)
            cos_inc = np.abs(np.einsum("ij,ij->i", normals, dirs))
            light = self._vignette * cos_inc * (self.cfg.light_ref_mm / lam_s) ** 2
            light = np.where(hit, a + (1 - a) * np.minimum(light, 1.0), 0.0)  # (G,)
        # light on the coarse grid, upsampled; it multiplies the grey texture
        shade = np.clip(light * 255.0, 0, 255).astype(np.uint8).reshape(gh, gw)
        shade = cv2.resize(shade, (W, H), interpolation=cv2.INTER_LINEAR)
        if isinstance(s, Plane):
            # board (x, y, 1) -> F_ck point -> pixel: K [e1 e2 (O - cam)]
            board2img = self.K @ np.column_stack([self.e1, self.e2, self.board2c0_t - camera_t])
            Hm = board2img @ self.tex2board
            grey = cv2.warpPerspective(
                self.texture,
                Hm,
                (W, H),
                flags=cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=self.cfg.tissue_grey,
            )
        else:
            assert X is not None
            xy = self.geometry.cylinder_board_xy(X)  # (G, 2) [mm]
            ppm, pad = self.cfg.texture_px_per_mm, self.cfg.margin_mm * self.cfg.texture_px_per_mm
            mx = (xy[:, 0] * ppm + pad).astype(np.float32).reshape(gh, gw)
            my = (xy[:, 1] * ppm + pad).astype(np.float32).reshape(gh, gw)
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
        if self._white:
            return cv2.cvtColor(lit, cv2.COLOR_GRAY2RGB)
        # tinted light: per-channel gain (merging scaled copies beats cv2.multiply by a scalar)
        return cv2.merge([cv2.convertScaleAbs(lit, alpha=g) for g in self.cfg.tint])

    def _specular_spots(self, rng: np.random.Generator | None) -> list[tuple[int, int]]:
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
        cap_end = axis_ck[-1] + c.tip_cap * direction
        pts = np.vstack([axis_ck, cap_end])  # (M + 1, 3) centre line incl. the tip cap
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])  # arc length at each point
        s_bend, s_tip = s[-3], s[-2]
        half = c.marker_length / 2
        marks = np.array([[s_bend - half, s_bend + half], [s_tip - half, s_tip + half]])  # (2, 2)
        # body: straight part subdivided so the width follows the depth; markers as own pieces
        breaks = np.unique(np.concatenate([s, np.linspace(0.0, s[1], 6), marks.ravel()]))
        breaks = breaks[(breaks >= 0) & (breaks <= s[-1])]
        P = np.column_stack([np.interp(breaks, s, pts[:, k]) for k in range(3)])  # (B, 3)
        A, Bp = P[:-1].copy(), P[1:].copy()  # (S, 3) segment ends
        near = c.near_mm
        keep = (A[:, 2] >= near) | (Bp[:, 2] >= near)
        mid = 0.5 * (breaks[:-1] + breaks[1:])[keep]
        A, Bp = A[keep], Bp[keep]
        # clip at the near plane
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (near - A[:, 2]) / (Bp[:, 2] - A[:, 2])
        cut = A + t[:, None] * (Bp - A)
        A = np.where((A[:, 2] < near)[:, None], cut, A)
        Bp = np.where((Bp[:, 2] < near)[:, None], cut, Bp)
        which = np.full(len(mid), -1)
        for k in range(2):
            which[(mid >= marks[k, 0]) & (mid <= marks[k, 1])] = k
        radius = np.where(which >= 0, c.marker_radius, self.radius)
        f = 0.5 * (self.camera.fx + self.camera.fy)
        w0, w1 = radius * f / A[:, 2], radius * f / Bp[:, 2]  # [px] half widths
        uv0, uv1 = self.kin.project(A), self.kin.project(Bp)  # (S, 2)
        zmid = 0.5 * (A[:, 2] + Bp[:, 2])
        light = np.clip(0.8 * (c.light_ref_mm / np.maximum(zmid, 1.0)) ** 2, 0.35, 1.0)
        body = np.asarray(c.sheath_rgb, dtype=float)
        ok = np.all(np.abs(np.hstack([uv0, uv1])) < 1e5, axis=1)
        q0 = np.round(uv0 * _ONE).astype(np.int64)
        q1 = np.round(uv1 * _ONE).astype(np.int64)
        for i in np.argsort(-zmid):  # painter: far first, so nearer parts occlude
            if which[i] >= 0 or not ok[i]:
                continue
            col = tuple(int(v) for v in body * light[i])
            # thick line = quad with round caps (the joints); width follows the depth
            cv2.line(
                img,
                (int(q0[i, 0]), int(q0[i, 1])),
                (int(q1[i, 0]), int(q1[i, 1])),
                col,
                max(1, round(w0[i] + w1[i])),
                cv2.LINE_8,
                _SHIFT,
            )
        for i in np.flatnonzero(which >= 0):
            if ok[i]:
                col = tuple(
                    int(v)
                    for v in np.asarray(c.marker_rgb[which[i]], dtype=float) * max(light[i], 0.85)
                )
                self._band(img, uv0[i], uv1[i], w0[i], w1[i], col)

    def _band(
        self,
        img: np.ndarray,
        uv0: np.ndarray,
        uv1: np.ndarray,
        w0: float,
        w1: float,
        col: tuple[int, ...],
    ) -> None:
        """Marker band: anti-aliased quad with sub-pixel vertices (its centroid is the marker)."""
        d = uv1 - uv0
        L = math.hypot(d[0], d[1])
        if L < 1e-6:
            return
        nrm = np.array([-d[1], d[0]]) / L
        quad = np.array([uv0 + w0 * nrm, uv1 + w1 * nrm, uv1 - w1 * nrm, uv0 - w0 * nrm])
        cv2.fillConvexPoly(img, np.round(quad * _ONE).astype(np.int32), col, cv2.LINE_AA, _SHIFT)


def instrument_axis_ck(kin: Kinematics, state: SimState) -> np.ndarray:
    """True instrument centre line in F_ck (M, 3), shifted like ``SimState.tip_ck`` (contact)."""
    q_ins = state.q_true[:3]
    shift = state.tip_ck - kin.instrument_pose(q_ins).tip  # (3,) tissue-contact deflection
    return kin.probe_axis_points(q_ins) + shift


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
