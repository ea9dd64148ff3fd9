"""The ChArUco board lying on the tissue: its geometry, shared by the renderer and its estimator.

The board is centred on the path region and wrapped on the surface (a cylinder bends it). Frames:
the board frame has its origin at the board corner, x/y along the tangent-plane basis ``e1, e2``
and z = -m (into the tissue); ``board2c0`` maps it to F_c0.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from octscan_env.config import RenderConfig, SurfaceConfig
from octscan_env.sim.tissue import Cylinder, Plane, Surface, make_surface


@functools.lru_cache(maxsize=4)
def charuco_board(
    squares: tuple[int, int], square_mm: float, marker_mm: float, dictionary: str
) -> cv2.aruco.CharucoBoard:
    """The ``cv2.aruco.CharucoBoard`` (object points in mm), built once per parameter set."""
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    return cv2.aruco.CharucoBoard(squares, square_mm, marker_mm, d)


@functools.lru_cache(maxsize=4)
def board_texture(cfg: RenderConfig) -> np.ndarray:
    """Grey texture (Ht, Wt) uint8: the board with a margin of bare tissue; read-only, cached.

    One channel keeps the per-frame warp cheap; the colour comes from the per-channel light
    (tint) applied afterwards.
    """
    board = charuco_board(cfg.board_squares, cfg.square_mm, cfg.marker_mm, cfg.dictionary)
    ppm = cfg.texture_px_per_mm
    sx, sy = cfg.board_squares
    bw, bh = round(sx * cfg.square_mm * ppm), round(sy * cfg.square_mm * ppm)
    gray = board.generateImage((bw, bh), marginSize=0, borderBits=1)  # (bh, bw) uint8
    pad = round(cfg.margin_mm * ppm)
    tex = np.full((bh + 2 * pad, bw + 2 * pad), cfg.tissue_grey, dtype=np.uint8)
    # printed black is not perfectly black
    tex[pad : pad + bh, pad : pad + bw] = np.maximum(gray, 18)
    tex.setflags(write=False)
    return tex


class BoardModel:
    """Geometry of the ChArUco board on the tissue surface (no rendering here)."""

    def __init__(
        self, surface: SurfaceConfig, render: RenderConfig, board_center: np.ndarray | None = None
    ) -> None:
        c = render
        self.cfg = render
        self.surface_cfg = surface
        self.surface: Surface = make_surface(surface)
        self.board = charuco_board(c.board_squares, c.square_mm, c.marker_mm, c.dictionary)
        sx, sy = c.board_squares
        self.board_size = np.array([sx * c.square_mm, sy * c.square_mm])  # [mm]
        # tangent-plane basis at the surface point: e1 ~ camera x, e2 ~ camera y, e1 x e2 = -m
        p0 = np.asarray(surface.point, dtype=float)
        m = np.asarray(surface.normal, dtype=float)
        m = m / np.linalg.norm(m)
        e1 = np.array([1.0, 0.0, 0.0]) - m[0] * m
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(-m, e1)
        self.p0, self.m, self.e1, self.e2 = p0, m, e1, e2
        center = p0 if board_center is None else np.asarray(board_center, dtype=float)
        # board centre expressed in tangent-plane coordinates (the board is wrapped for a cylinder)
        cxy = np.array([(center - p0) @ e1, (center - p0) @ e2])
        self.origin_xy = cxy - self.board_size / 2  # (2,) [mm] board corner in tangent coords
        # board frame in F_c0 (the tangent plane): origin, R_board2c0 with columns e1, e2, -m
        self.board2c0_R = np.column_stack([e1, e2, -m])  # (3, 3)
        self.board2c0_t = p0 + self.origin_xy[0] * e1 + self.origin_xy[1] * e2  # (3,) [mm]

    def __getstate__(self) -> dict[str, object]:
        state = self.__dict__.copy()
        state.pop("board")  # cv2.aruco objects do not pickle; rebuilt (cached) on load
        return state

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        c = self.cfg
        self.board = charuco_board(c.board_squares, c.square_mm, c.marker_mm, c.dictionary)

    def board_points_c0(self, xy: np.ndarray) -> np.ndarray:
        """3D points (N, 3) in F_c0 of board coordinates ``xy`` (N, 2) [mm] lying on the surface."""
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        tx = xy[:, 0] + self.origin_xy[0]  # tangent-plane coordinates
        ty = xy[:, 1] + self.origin_xy[1]
        s = self.surface
        if isinstance(s, Plane):
            return self.p0 + np.outer(tx, self.e1) + np.outer(ty, self.e2)
        a, b, m = s.axis, np.cross(self.m, s.axis), self.m
        if b @ self.e1 < 0 and abs(b @ self.e1) > abs(b @ self.e2):
            b = -b
        # tangent coordinates along the axis (sa) and around it (sb, arc length)
        sa = tx * (self.e1 @ a) + ty * (self.e2 @ a)
        sb = tx * (self.e1 @ b) + ty * (self.e2 @ b)
        R = s.radius
        ang = sb / R
        return (
            s.center
            + np.outer(sa, a)
            + np.outer(s.sign * R * np.cos(ang), m)
            + np.outer(R * np.sin(ang), b)
        )

    def cylinder_board_xy(self, X: np.ndarray) -> np.ndarray:
        """Board coordinates (N, 2) of points X (N, 3) on the cylinder (inverse of the wrap)."""
        s = self.surface
        assert isinstance(s, Cylinder)
        a, b, m = s.axis, np.cross(self.m, s.axis), self.m
        if b @ self.e1 < 0 and abs(b @ self.e1) > abs(b @ self.e2):
            b = -b
        w = X - s.center
        sa = w @ a
        wp = w - np.outer(sa, a)
        sb = s.radius * np.arctan2(wp @ b, s.sign * (wp @ m))
        # tangent coords -> board: (tx, ty) = sa * a_xy + sb * b_xy, (a, b) orthonormal in the plane
        tx = sa * (a @ self.e1) + sb * (b @ self.e1)
        ty = sa * (a @ self.e2) + sb * (b @ self.e2)
        return np.column_stack([tx - self.origin_xy[0], ty - self.origin_xy[1]])

    def object_points(self) -> np.ndarray:
        """ChArUco corner positions (N, 3) [mm] in the board frame, on the (wrapped) surface."""
        xy = self.board.getChessboardCorners()[:, :2].astype(float)
        X = self.board_points_c0(xy)  # (N, 3) F_c0
        return (X - self.board2c0_t) @ self.board2c0_R

    def surface_normal_board(self, xy: np.ndarray) -> np.ndarray:
        """Surface normals (N, 3) (toward the camera) in the board frame at board coordinates."""
        X = self.board_points_c0(xy)
        n = np.array([self.surface.normal_at(p) for p in X])
        return n @ self.board2c0_R


@functools.lru_cache(maxsize=8)
def shrunk_texture(cfg: RenderConfig, factor: float) -> np.ndarray:
    """The board texture resized by ``factor`` (< 1) with area averaging; read-only, cached."""
    tex = board_texture(cfg)
    h, w = tex.shape
    small = cv2.resize(
        tex, (max(1, round(w * factor)), max(1, round(h * factor))), interpolation=cv2.INTER_AREA
    )
    small.setflags(write=False)
    return small
