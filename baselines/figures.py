"""Figures in the style of the paper's fig 4 (simulation) and fig 6 (image-plane tracking)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from baselines.rollout import EpisodeRecord


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")  # headless: no display needed
    import matplotlib.pyplot as plt

    return plt


def _finish_errors_axis(ax: Any, rec: EpisodeRecord, title: str) -> None:
    """Shade the positioning phase, label and grid an errors-over-steps axis."""
    track = np.asarray(rec.tracking, dtype=bool)
    if (~track).any():
        ax.axvspan(1, int(np.flatnonzero(~track).max()) + 1, color="0.9", label="positioning")
    ax.set_xlabel("step")
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)


def _save(plt: Any, fig: Any, path: str | Path, title: str) -> Path:
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _panel_3d(ax: Any, base: Any, tr: dict[str, np.ndarray]) -> None:
    """(a) of fig 4: desired path and probe (last 8 mm every 2 steps) in F_c0."""
    P = base.task.targets
    ax.plot(P[:, 0], P[:, 1], P[:, 2], "r-", lw=1.5, label="desired path")
    tip, axis = tr["tip"], tr["axis"]
    for i in range(0, len(tip), 2):
        ax.plot(
            [axis[i, 0], tip[i, 0]], [axis[i, 1], tip[i, 1]], [axis[i, 2], tip[i, 2]], "b-", lw=0.6
        )
    ax.plot(tip[:, 0], tip[:, 1], tip[:, 2], "b.", ms=2, label="probe (every 2 steps: last 8 mm)")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_zlabel("z [mm]")
    ax.invert_zaxis()
    ax.set_title("(a) OCT probe in F_c0")
    ax.legend(loc="upper left", fontsize=8)


def _image_axis(ax: Any, cam: Any, title: str) -> None:
    ax.set_xlim(0, cam.width)
    ax.set_ylim(cam.height, 0)
    ax.set_aspect("equal")
    ax.set_xlabel("u [px]")
    ax.set_ylabel("v [px]")
    ax.set_title(title)
    ax.legend(loc="lower right", fontsize=8)


def _panel_image(ax: Any, plt: Any, base: Any, tr: dict[str, np.ndarray]) -> None:
    """(b) of fig 4: real-image path with the visibility rectangle."""
    cam = base.cfg.camera
    u0, v0, u1, v1 = cam.visibility_rect
    ax.add_patch(
        plt.Rectangle(
            (u0, v0), u1 - u0, v1 - v0, fill=False, ec="r", lw=1.5, label="visibility rectangle"
        )
    )
    px, tpx = tr["tip_px"], tr["target_px_ck"]
    ax.plot(tpx[:, 0], tpx[:, 1], "r-", lw=1, label="desired (real image)")
    ax.plot(px[:, 0], px[:, 1], "b.", ms=3, label="probe tip")
    _image_axis(ax, cam, "(b) probe on the image plane")


def _panel_camera(ax: Any, tr: dict[str, np.ndarray]) -> None:
    """(c) of fig 4: camera displacement over steps."""
    c = tr["camera"]
    steps = np.arange(1, len(c) + 1)
    ax.plot(steps, c[:, 0], label="q_x")
    ax.plot(steps, c[:, 1], label="q_y")
    ax.set_xlabel("step")
    ax.set_ylabel("camera displacement [mm]")
    ax.set_title("(c) camera position in F_c0")
    ax.legend()
    ax.grid(alpha=0.3)


def _panel_errors(ax: Any, rec: EpisodeRecord, title: str, depth: bool = True) -> None:
    """Image, orientation (x10), depth and 3D errors over steps."""
    steps = np.arange(1, rec.steps + 1)
    img = np.asarray(rec.errors["image_px"])
    ax.plot(steps, img, label="image [px]")
    ax.plot(steps, 10 * np.asarray(rec.errors["orientation"]), label="orientation |n.m| x10")
    if depth:
        ax.plot(steps, np.asarray(rec.errors["depth_signed_mm"]), label="depth [mm]")
        ax.plot(steps, np.asarray(rec.errors["position_mm"]), label="3D [mm]")
    _finish_errors_axis(ax, rec, title)


def figure4(env: Any, rec: EpisodeRecord, path: str | Path, title: str = "") -> Path:
    """3D path, image path with the visibility rectangle, camera displacement, errors over steps."""
    plt = _plt()
    base = env.unwrapped
    tr = {k: np.asarray(v) for k, v in rec.trace.items()}
    fig = plt.figure(figsize=(13, 9.5))
    _panel_3d(fig.add_subplot(2, 2, 1, projection="3d"), base, tr)
    _panel_image(fig.add_subplot(2, 2, 2), plt, base, tr)
    _panel_camera(fig.add_subplot(2, 2, 3), tr)
    ax = fig.add_subplot(2, 2, 4)
    _panel_errors(ax, rec, "(d) tracking errors")
    ax.set_ylim(-1.0, 8.0)
    return _save(plt, fig, path, title)


def _panel_fig6_image(ax: Any, base: Any, rec: EpisodeRecord, every: int = 3) -> None:
    """(a) of fig 6: the probe on the (virtual camera) image plane, with its orientation."""
    tr = {k: np.asarray(v) for k, v in rec.trace.items()}
    kin = base.kin
    tip_px = kin.project(tr["tip"])  # (T, 2) OCT point in F_c0
    axis_px = kin.project(tr["axis"])  # (T, 2) 8 mm up the probe axis
    t_px = base.task.target_px
    ax.plot(t_px[:, 0], t_px[:, 1], "r-", lw=1.5, label="desired path")
    for i in range(0, len(tip_px), every):
        ax.plot(
            [axis_px[i, 0], tip_px[i, 0]], [axis_px[i, 1], tip_px[i, 1]], "-", color="0.6", lw=0.5
        )
    ax.plot([], [], "-", color="0.6", lw=0.5, label=f"probe axis (last 8 mm, every {every})")
    ax.plot(tip_px[:, 0], tip_px[:, 1], "b.", ms=2.5, label="OCT probe")
    _image_axis(ax, base.cfg.camera, "(a) image position and orientation of the probe")


def _fig6_title(rec: EpisodeRecord, label: str) -> str:
    e = rec.tracking_errors("image_px")
    o = rec.tracking_errors("orientation")
    return (
        f"{label}: image {e.mean():.2f} / {e.max():.1f} px mean / max, "
        f"|n.m| {o.mean():.3f}, coverage {rec.coverage:.2f}"
    )


def figure6(env: Any, records: dict[str, EpisodeRecord], path: str | Path, title: str = "") -> Path:
    """Paper fig 6: (a) image path with the probe orientation (gated run), (b) errors without the
    error threshold (``records["timed"]``), (c) with it (``records["gated"]``)."""
    plt = _plt()
    base = env.unwrapped
    fig = plt.figure(figsize=(14, 8.5))
    gs = fig.add_gridspec(2, 2, width_ratios=[1.1, 1.4])
    shown = records.get("gated", next(iter(records.values())))
    _panel_fig6_image(fig.add_subplot(gs[:, 0]), base, shown)
    for row, (key, label) in enumerate(
        (("timed", "(b) without the error threshold"), ("gated", "(c) with the error threshold"))
    ):
        ax = fig.add_subplot(gs[row, 1])
        rec = records.get(key)
        if rec is None:
            ax.axis("off")
            continue
        _panel_errors(ax, rec, _fig6_title(rec, label), depth=False)
        ax.axhline(base.cfg.task.e_i_threshold, color="k", ls=":", lw=0.8, label="e_i,t")
        ax.set_ylabel("error")
        ax.title.set_fontsize(9)
        ax.set_ylim(0.0, max(20.0, 1.1 * float(np.percentile(rec.errors["image_px"], 99))))
    return _save(plt, fig, path, title)
