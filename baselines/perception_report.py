"""Accuracy of the vision pipeline against ground truth, and the QP servo closed on it.

Run: ``python -m baselines.perception_report [--env ID] [--episodes N] [--seed S] [--json]
[--fig5 PATH]``. The q_ins estimation error and its drift (error trend over the episode: mean of
the last ``DRIFT_WINDOW`` steps minus the first, and the least-squares slope) are reported per joint.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import octscan_env  # noqa: F401  (registers the ids)
from baselines.rollout import METRICS, run_episode
from baselines.servo import QPVisualServo
from octscan_env.config import Occluder
from octscan_env.envs import OCTScanEnv
from octscan_env.perception.vision import VisionPerception

ENV_ID = "OCTScanVision-v0"
OCCLUSION_START = 60  # [frame] first occluded frame of the simulated occlusion
OCCLUSION_FRAMES = 10
OCCLUSION_RADIUS = 60.0  # [px] covers the tip marker over the 10 frames
DRIFT_WINDOW = 50  # [steps] first / last window of the drift statistic
Q_NAMES = ("alpha_rad", "beta_rad", "d_mm")


def true_marker_px(env: OCTScanEnv) -> np.ndarray:
    """Projected true marker centres (2, 2) [px] in the real image: bend end, tip."""
    s = env.state
    assert s is not None
    return np.array([env.kin.project_point(s.bend_end - s.camera), env.kin.project_point(s.tip_ck)])


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def q_drift(q_err: np.ndarray, window: int = DRIFT_WINDOW) -> dict[str, dict[str, float]]:
    """Drift of the absolute q_ins errors (T, 3) of one episode, per joint: mean of the last
    ``window`` steps, of the first, their difference and the slope [unit / 100 steps]."""
    e = np.asarray(q_err, dtype=float)
    n = min(window, len(e))
    t = np.arange(len(e))
    out = {}
    for i, name in enumerate(Q_NAMES):
        first, last = float(e[:n, i].mean()), float(e[-n:, i].mean())
        slope = float(np.polyfit(t, e[:, i], 1)[0] * 100.0) if len(e) > 1 else 0.0
        out[name] = {"first": first, "last": last, "last_minus_first": last - first, "slope": slope}
    return out


def _mean_drift(drifts: list[dict[str, dict[str, float]]]) -> dict[str, dict[str, float]]:
    """Episode mean of :func:`q_drift` (and the worst last-minus-first)."""
    out: dict[str, dict[str, float]] = {}
    for name in Q_NAMES:
        rows = [d[name] for d in drifts]
        out[name] = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
        out[name]["worst_last_minus_first"] = float(max(r["last_minus_first"] for r in rows))
    return out


def _stats(x: list[float] | np.ndarray) -> dict[str, float]:
    a = np.asarray(x, dtype=float)
    if a.size == 0:
        return {
            "mean": float("nan"),
            "median": float("nan"),
            "p95": float("nan"),
            "max": float("nan"),
            "n": 0,
        }
    return {
        "mean": float(a.mean()),
        "median": float(np.median(a)),
        "p95": float(np.percentile(a, 95)),
        "max": float(a.max()),
        "n": int(a.size),
    }


class PerceptionProbe:
    """:class:`~baselines.rollout.StepHooks` that compare the vision features with the truth."""

    def __init__(self, occlusion_episode: bool) -> None:
        self.occlusion_episode = occlusion_episode
        self.raw_err: list[float] = []
        self.filt_err: list[float] = []
        self.q_err: list[np.ndarray] = []
        self.normal_err: list[float] = []
        self.cam_err: list[float] = []
        self.confusion = np.zeros((3, 3), dtype=int)  # [true state, estimated state]
        self.occ_err: list[float] = []
        self.occ_missed = 0
        self._index = 0

    def before_step(self, env: gym.Env, step: int) -> None:
        base: OCTScanEnv = env.unwrapped  # type: ignore[assignment]
        sensors = base.sensing
        if step == 0:
            sensors.occluders.clear()
        if self.occlusion_episode and sensors.frame == OCCLUSION_START:
            u, v = (float(c) for c in true_marker_px(base)[1])
            sensors.occluders.append(
                Occluder((u, v), OCCLUSION_RADIUS, OCCLUSION_START, OCCLUSION_FRAMES)
            )
        self._index = base.task.index

    def after_step(self, env: gym.Env, info: dict[str, Any]) -> None:
        base: OCTScanEnv = env.unwrapped  # type: ignore[assignment]
        sensors = base.sensing
        det = sensors.perception.detections
        truth = true_marker_px(base)
        for k in range(2):
            z = det["raw_px"][k]
            if z is not None:
                self.raw_err.append(float(np.hypot(*(z - truth[k]))))
            self.filt_err.append(float(np.hypot(*(det["filtered_px"][k] - truth[k]))))
        s, f = base.state, base.features
        assert s is not None and f is not None
        self.q_err.append(np.abs(f.q[:3] - s.q_true[:3]))
        self.normal_err.append(_angle_deg(f.normal, base.task.normals[self._index]))
        self.cam_err.append(float(np.hypot(*(det["camera_est"] - s.camera[:2]))))
        self.confusion[info["contact_state"], info["contact_state_est"]] += 1
        if any(o.active(sensors.frame - 1) for o in sensors.occluders):
            self.occ_err.append(float(np.hypot(*(det["filtered_px"][1] - truth[1]))))
            self.occ_missed += det["raw_px"][1] is None

    def occlusion_summary(self) -> dict[str, Any]:
        e = self.occ_err
        return {
            "frames": len(e),
            "tip_detections_missed": int(self.occ_missed),
            "max_kalman_error_px": float(max(e)) if e else float("nan"),
            "mean_kalman_error_px": float(np.mean(e)) if e else float("nan"),
        }


def perception_report(
    episodes: int = 3,
    seed: int = 0,
    occlusion: bool = True,
    env_kwargs: dict[str, Any] | None = None,
    env_id: str = ENV_ID,
) -> dict[str, Any]:
    """Vision features vs ground truth over seeded QP-servo episodes of a vision env.

    The first episode gets a simulated occlusion: a dark disc over the tip marker from frame
    ``OCCLUSION_START`` for ``OCCLUSION_FRAMES`` frames. ``env_kwargs`` go to ``gym.make``
    (e.g. ``{"surface": "cylinder"}``).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    env = gym.make(env_id, **(env_kwargs or {}))
    policy = QPVisualServo.from_env(env)
    probes = []
    for ep in tqdm(range(episodes), desc="perception episodes"):
        probe = PerceptionProbe(occlusion and ep == 0)
        run_episode(env, policy, seed + ep, hooks=probe)
        probes.append(probe)
    env.close()
    qe = np.array([e for p in probes for e in p.q_err])
    confusion = sum(p.confusion for p in probes)
    return {
        "env_id": env_id,
        "estimator": env.unwrapped.cfg.vision.estimator,
        "episodes": episodes,
        "seed": seed,
        "marker_px_raw": _stats([e for p in probes for e in p.raw_err]),
        "marker_px_filtered": _stats([e for p in probes for e in p.filt_err]),
        "q_ins_abs_error": {name: _stats(qe[:, i]) for i, name in enumerate(Q_NAMES)},
        "q_ins_drift": _mean_drift([q_drift(np.array(p.q_err)) for p in probes]),
        "normal_deg": _stats([e for p in probes for e in p.normal_err]),
        "camera_translation_mm": _stats([e for p in probes for e in p.cam_err]),
        "contact_confusion": confusion.tolist(),
        "contact_accuracy": float(np.trace(confusion) / confusion.sum()),
        "occlusion": probes[0].occlusion_summary() if occlusion else {},
        "charuco_every": env.unwrapped.cfg.vision.charuco_every,
    }


def vision_closed_loop(
    episodes: int = 3,
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    env_id: str = ENV_ID,
    solver: str | None = None,
) -> dict[str, Any]:
    """Table-I-style row: QP servo on a vision env (circle, gated schedule by default); ``solver``
    the servo's QP solver (None: its default)."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    kwargs = {"path": "circle", "schedule": "gated", **(env_kwargs or {})}
    env = gym.make(env_id, **kwargs)
    policy = QPVisualServo.from_env(env, **({} if solver is None else {"solver": solver}))
    recs = [
        run_episode(env, policy, seed + ep, record=True)
        for ep in tqdm(range(episodes), desc="closed-loop episodes")
    ]
    fx = env.unwrapped.cfg.camera.fx
    env.close()
    row: dict[str, Any] = {
        "env_id": env_id,
        "episodes": episodes,
        "seed": seed,
        "steps": sum(r.steps for r in recs),
    }
    for k in METRICS:
        e = np.concatenate([r.tracking_errors(k) for r in recs])
        row[k] = {"avg": float(e.mean()), "max": float(e.max())}
    # px -> mm at the depth of the tip (F_ck z of the OCT point)
    img_mm = np.concatenate(
        [
            r.tracking_errors("image_px")
            * np.asarray(r.trace["tip_depth"])[np.asarray(r.tracking)]
            / fx
            for r in recs
        ]
    )
    row["image_mm"] = {"avg": float(np.mean(img_mm)), "max": float(np.max(img_mm))}
    cov = [r.coverage for r in recs]
    row["coverage"] = {"mean": float(np.mean(cov)), "min": float(np.min(cov))}
    row["paths_finished"] = sum(int(r.finished) for r in recs)
    row["safety_violations"] = sum(r.safety_violations for r in recs)
    return row


def _fig5_rollout(env: gym.Env, seed: int, steps: int) -> None:
    policy = QPVisualServo.from_env(env)
    obs, _ = env.reset(seed=seed)
    for _ in range(steps):
        action, _ = policy.predict(obs)
        obs, _, term, trunc, _ = env.step(action)
        if term or trunc:
            break


def _fig5_camera(ax: Any, plt: Any, base: OCTScanEnv, p: VisionPerception, img: np.ndarray) -> None:
    """(a-c) camera view: ChArUco corners, re-projected path, markers, estimated normal."""
    ax.imshow(img)
    corners = p.detections.get("charuco_corners")
    if corners is not None:
        ax.plot(corners[:, 0], corners[:, 1], "c.", ms=3, label="ChArUco corners")
    path_px = p.reprojected_path()
    ax.plot(
        path_px[:, 0], path_px[:, 1], "-", color="gold", lw=1, label="desired path (re-projected)"
    )
    tgt = path_px[min(base.task.index, len(path_px) - 1)]
    ax.plot(*tgt, "+", color="orange", ms=14, mew=2, label="current target")
    for k, name in enumerate(("bend-end marker", "tip marker")):
        f = p.detections["filtered_px"][k]
        ax.plot(*f, "x", color="magenta" if k else "lime", ms=10, mew=2, label=f"{name} (Kalman)")
    # estimated surface normal drawn at the target (3D arrow projected)
    s = base.state
    assert s is not None
    index = min(base.task.index, base.task.n - 1)
    P = p.target_points_c0(np.array([index]))[0] - s.camera  # estimated target in F_ck
    Q = P + 12.0 * base.features.normal  # type: ignore[union-attr]
    pq = base.kin.project(np.vstack([P, Q]))
    ax.annotate(
        "", xy=pq[1], xytext=pq[0], arrowprops={"arrowstyle": "->", "color": "red", "lw": 2}
    )
    ax.text(*pq[1], " m", color="red")
    u0, v0, u1, v1 = base.cfg.camera.visibility_rect
    ax.add_patch(plt.Rectangle((u0, v0), u1 - u0, v1 - v0, fill=False, ec="red", lw=0.8, ls="--"))
    ax.set_title("(a-c) endoscopic view: board pose, re-projected path, probe markers")
    ax.legend(loc="lower right", fontsize=7)
    ax.axis("off")


def _fig5_bscans(ax2: Any, ax3: Any, base: OCTScanEnv, p: VisionPerception, bscan: Any) -> None:
    """(d) raw B-scan with the band rows, (e) processed B-scan with the contact state."""
    b = base.cfg.vision.bscan
    assert p.last_contact is not None
    ax2.imshow(bscan, cmap="gray", aspect="auto", extent=(0, 360, b.rows, 0))
    ax2.axhline(b.h_s, color="tab:blue", lw=0.8)
    ax2.axhline(b.band, color="tab:orange", lw=0.8)
    hi = p.detections.get("h_i")
    if hi is not None:
        ax2.axhline(hi, color="tab:red", lw=0.8, ls="--")
    ax2.set_title(f"(d) B-scan: h_s={b.h_s}, h_m={b.h_m}, h_i={hi}")
    ax2.set_xlabel("A-line angle [deg]")
    ax2.set_ylabel("depth [px]")
    ax3.imshow(p.last_contact.processed, cmap="gray", aspect="auto", extent=(0, 360, b.rows, 0))
    state = ("I", "II", "III")[int(base.features.contact)]  # type: ignore[union-attr]
    ax3.set_title(f"(e) processed: state {state}")
    ax3.set_xlabel("A-line angle [deg]")


def figure_fig5(path: str | Path, seed: int = 0, steps: int = 80, env_id: str = ENV_ID) -> Path:
    """PNG in the style of the paper's fig 5: camera view with detections, raw and processed B-scan."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    env = gym.make(env_id)
    base: OCTScanEnv = env.unwrapped  # type: ignore[assignment]
    _fig5_rollout(env, seed, steps)
    p: VisionPerception = base.sensing.perception
    reading = base.sensing.last_reading
    assert reading is not None and p.last_contact is not None
    fig = plt.figure(figsize=(13, 5.2))
    gs = fig.add_gridspec(2, 3, width_ratios=[2.4, 1, 1])
    _fig5_camera(fig.add_subplot(gs[:, 0]), plt, base, p, reading.camera)
    _fig5_bscans(fig.add_subplot(gs[:, 1]), fig.add_subplot(gs[:, 2]), base, p, reading.bscan)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    env.close()
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print JSON only")
    ap.add_argument("--fig5", type=str, default=None, help="also write the fig-5 style PNG here")
    ap.add_argument("--surface", type=str, default=None, help="plane (default) or cylinder")
    ap.add_argument("--env", type=str, default=ENV_ID, help="vision env id")
    args = ap.parse_args(argv)
    kw = {"surface": args.surface} if args.surface else None
    out = {
        "perception": perception_report(args.episodes, args.seed, env_kwargs=kw, env_id=args.env),
        "closed_loop": vision_closed_loop(args.episodes, args.seed, env_kwargs=kw, env_id=args.env),
    }
    if args.fig5:
        out["fig5"] = str(figure_fig5(args.fig5, seed=args.seed))
    print(json.dumps(out, indent=None if args.json else 2))


if __name__ == "__main__":
    main()
