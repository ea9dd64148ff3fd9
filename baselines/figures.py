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


def figure4(env: Any, rec: EpisodeRecord, path: str | Path, title: str = "") -> Path:
    """3D path, image path with the visibility rectangle, camera displacement, errors over steps."""
    plt = _plt()
    base = env.unwrapped
    tr = {k: np.asarray(v) for k, v in rec.trace.items()}
    fig = plt.figure(figsize=(13, 9.5))
    # (a) 3D
    ax = fig.add_subplot(2, 2, 1, projection="3d")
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
    # (b) image
    ax = fig.add_subplot(2, 2, 2)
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
    ax.set_xlim(0, cam.width)
    ax.set_ylim(cam.height, 0)
    ax.set_aspect("equal")
    ax.set_xlabel("u [px]")
    ax.set_ylabel("v [px]")
    ax.set_title("(b) probe on the image plane")
    ax.legend(loc="lower right", fontsize=8)
    # (c) camera
    ax = fig.add_subplot(2, 2, 3)
    c = tr["camera"]
    steps = np.arange(1, len(c) + 1)
    ax.plot(steps, c[:, 0], label="q_x")
    ax.plot(steps, c[:, 1], label="q_y")
    ax.set_xlabel("step")
    ax.set_ylabel("camera displacement [mm]")
    ax.set_title("(c) camera position in F_c0")
    ax.legend()
    ax.grid(alpha=0.3)
    # (d) errors
    ax = fig.add_subplot(2, 2, 4)
    steps = np.arange(1, rec.steps + 1)
    ax.plot(steps, np.asarray(rec.errors["image_px"]), label="image [px]")
    ax.plot(steps, 10 * np.asarray(rec.errors["orientation"]), label="orientation |n.m| x10")
    ax.plot(steps, np.asarray(rec.errors["depth_signed_mm"]), label="depth [mm]")
    ax.plot(steps, np.asarray(rec.errors["position_mm"]), label="3D [mm]")
    ax.set_ylim(-1.0, 8.0)
    _finish_errors_axis(ax, rec, "(d) tracking errors")
    return _save(plt, fig, path, title)


def figure6(env: Any, rec: EpisodeRecord, path: str | Path, title: str = "") -> Path:
    """Image position of the probe and tracking errors over steps (paper fig 6)."""
    plt = _plt()
    base = env.unwrapped
    tr = {k: np.asarray(v) for k, v in rec.trace.items()}
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8))
    ax = axes[0]
    cam = base.cfg.camera
    ax.plot(
        tr["target_px_ck"][:, 0],
        tr["target_px_ck"][:, 1],
        "r-",
        label="desired (updated each step)",
    )
    ax.plot(tr["tip_px"][:, 0], tr["tip_px"][:, 1], "b.", ms=3, label="probe")
    ax.set_xlim(0, cam.width)
    ax.set_ylim(cam.height, 0)
    ax.set_aspect("equal")
    ax.set_title("(a) image position of the OCT probe")
    ax.legend(fontsize=8)
    ax = axes[1]
    steps = np.arange(1, rec.steps + 1)
    ax.plot(steps, rec.errors["image_px"], label="image [px]")
    ax.plot(steps, 10 * np.asarray(rec.errors["orientation"]), label="orientation x10")
    _finish_errors_axis(ax, rec, "(b) tracking errors")
    return _save(plt, fig, path, title)
