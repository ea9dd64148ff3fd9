"""Latency of each vision stage and OCTScanVision-v0 throughput with the QP servo, on one core.

Library of ``octscan bench --vision`` and ``python benchmarks/bench_vision.py [--runs 5] [--steps 300]
[--surface plane cylinder] [--json]``: the plane (default scene) and the cylinder scene (``surface="cylinder"``). Stages:
``capture`` (instrument centre line, B-scan synthesis; the camera frame is lazy), ``contact``
(B-scan processing), ``tracking`` (marker windows rendered on demand, segmentation, Kalman),
``registration``, ``charuco`` (grey frame at ``CHARUCO_SCALE`` rendered + board pose, every
``charuco_every`` frames), split into ``charuco_full`` (the full marker detection, every
``charuco_full_every``-th ChArUco frame) and ``charuco_track`` (the corners tracked in between).
The process is pinned to one CPU (``os.sched_setaffinity``) and OpenCV to one thread; every number is the median over
``runs`` runs (per-stage latencies: median over all frames of each run, then median over runs).
Wall-clock steps/s depend on what else runs on that core; steps per CPU-second are reported too,
and so is the ratio to Pendulum-v1 timed before each run. Each run is followed by the same loop
with ``vision.image_observation=False`` (the observation without the camera image) and by the
default loop with the servo on the fastest QP solver (``fast_solver``, DAQP).
``accuracy_episodes`` adds the accuracy the speed must keep (:func:`vision_accuracy`).
"""

from __future__ import annotations

import os
import time
from typing import Any

import cv2
import gymnasium as gym
import numpy as np

import octscan_env  # noqa: F401  (registers the ids)
from baselines.bench_vector import _pendulum
from baselines.qp import SOLVERS
from baselines.servo import QPVisualServo

FAST_SOLVER = "daqp"  # the fastest QP solver of the single-env closed loop (README, Benchmarks)
STAGES = ("capture", "contact", "tracking", "registration", "charuco")
CHARUCO_KINDS = ("charuco_full", "charuco_track")


def _pin_one_core() -> int | None:
    if not hasattr(os, "sched_setaffinity"):
        return None
    cpu = sorted(os.sched_getaffinity(0))[0]
    os.sched_setaffinity(0, {cpu})
    return cpu


def _one_run(
    steps: int,
    seed: int,
    surface: str = "plane",
    image_observation: bool = True,
    solver: str | None = None,
) -> tuple[float, dict[str, float], float, float]:
    env = gym.make(
        "OCTScanVision-v0",
        surface=surface,
        config={"vision": {"image_observation": image_observation}},
    )
    policy = QPVisualServo.from_env(env, **({} if solver is None else {"solver": solver}))
    sensing = env.unwrapped.sensing
    p = sensing.perception
    obs, _ = env.reset(seed=seed)
    policy.reset()
    per_stage: dict[str, list[float]] = {k: [] for k in STAGES + CHARUCO_KINDS}
    obs_times: list[float] = []
    done_steps = 0
    t0 = time.perf_counter()
    c0 = time.process_time()
    while done_steps < steps:
        action, _ = policy.predict(obs)
        ts = time.perf_counter()
        obs, _, term, trunc, _ = env.step(action)
        obs_times.append(time.perf_counter() - ts)
        done_steps += 1
        timings = {**sensing.timings, **p.timings}
        for k in STAGES:
            if k in timings and (k != "charuco" or p.detections.get("charuco_ran")):
                per_stage[k].append(timings[k])
        if p.detections.get("charuco_ran"):  # a full detection resets the tracked count
            per_stage[CHARUCO_KINDS[p.board.tracked > 0]].append(timings["charuco"])
        if term or trunc:
            obs, _ = env.reset()
            policy.reset()
    rate = done_steps / (time.perf_counter() - t0)
    cpu_rate = done_steps / (time.process_time() - c0)
    env.close()
    return (
        rate,
        {k: float(np.median(v)) * 1e3 for k, v in per_stage.items() if v},
        float(np.median(obs_times)) * 1e3,
        cpu_rate,
    )


def vision_accuracy(
    episodes: int = 3, seed: int = 0, surface: str = "plane", solver: str | None = None
) -> dict[str, float]:
    """What the speed must not cost: the QP servo's image error on OCTScanVision-v0 (circle,
    gated; ``perception_report.vision_closed_loop``; ``solver``: the servo's QP solver, None its
    default) and the B-scan contact-state accuracy (``perception_report.perception_report``),
    ``episodes`` seeded episodes each."""
    from baselines.perception_report import perception_report, vision_closed_loop

    kw = {} if surface == "plane" else {"surface": surface}
    row = vision_closed_loop(episodes, seed, env_kwargs=kw, solver=solver)
    rep = perception_report(episodes, seed, env_kwargs=kw)
    return {
        "episodes": episodes,
        "image_px_mean": row["image_px"]["avg"],
        "image_px_max": row["image_px"]["max"],
        "coverage_mean": row["coverage"]["mean"],
        "contact_accuracy": rep["contact_accuracy"],
        "marker_px_raw_mean": rep["marker_px_raw"]["mean"],
        "camera_translation_mm_mean": rep["camera_translation_mm"]["mean"],
    }


def bench_vision(
    runs: int = 5,
    steps: int = 300,
    seed: int = 0,
    pin: bool = True,
    surface: str = "plane",
    accuracy_episodes: int = 0,
    fast_solver: str | None = FAST_SOLVER,
) -> dict[str, Any]:
    """Median per-stage latency [ms] and closed-loop steps/s of OCTScanVision-v0 with the QP servo
    (``surface``: ``"plane"`` or ``"cylinder"``); with ``accuracy_episodes`` > 0 also
    :func:`vision_accuracy` (not timed). Each run also times the same loop with the servo on
    ``fast_solver`` (None: skipped), the fastest QP solver of the single-env benchmark."""
    if runs < 1 or steps < 1:
        raise ValueError(f"runs and steps must be >= 1, got {runs}, {steps}")
    if fast_solver is not None and fast_solver not in SOLVERS:
        raise ValueError(f"fast_solver must be one of {SOLVERS} or None, got {fast_solver!r}")
    cpu = _pin_one_core() if pin else None
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    results, lean, fast, pend = [], [], [], []
    try:
        # alternated: Pendulum-v1, the default env, without the image, with the fast solver
        for r in range(runs):
            pend.append(_pendulum(5000, r, unwrapped=True))
            results.append(_one_run(steps, seed + r, surface))
            lean.append(_one_run(steps, seed + r, surface, image_observation=False)[0])
            if fast_solver is not None:
                fast.append(_one_run(steps, seed + r, surface, solver=fast_solver)[0])
    finally:
        cv2.setNumThreads(threads)
    rates = [r[0] for r in results]
    stages = {
        k: float(np.median([r[1][k] for r in results if k in r[1]]))
        for k in STAGES + CHARUCO_KINDS
        if any(k in r[1] for r in results)
    }
    vc = gym.make("OCTScanVision-v0").unwrapped.cfg.vision
    charuco_every, full_every = vc.charuco_every, vc.charuco_full_every
    # per step: one full detection and full_every - 1 tracked ChArUco frames every
    # charuco_every * full_every frames
    full_ms = stages.get("charuco_full", stages["charuco"])
    track_ms = stages.get("charuco_track", full_ms)
    amortized = (full_ms + (full_every - 1) * track_ms) / (full_every * charuco_every)
    out: dict[str, Any] = {
        "surface": surface,
        "cpu": cpu,
        "runs": runs,
        "steps_per_run": steps,
        "stage_latency_ms": stages,
        "charuco_every": charuco_every,
        "charuco_full_every": full_every,
        "charuco_amortized_ms": amortized,
        "env_step_ms": float(np.median([r[2] for r in results])),
        "closed_loop_steps_per_s": float(np.median(rates)),
        "closed_loop_steps_per_s_all_runs": rates,
        # steps per second of this process's CPU time: the same loop without the time the shared
        # core spent on other processes
        "closed_loop_steps_per_cpu_s": float(np.median([r[3] for r in results])),
        # Pendulum-v1 (unwrapped, random actions) timed before each run on the same core: the
        # ratio holds across machines and machine states, the steps/s do not
        "pendulum_v1_steps_per_s": float(np.median(pend)),
        "closed_loop_x_pendulum": float(
            np.median([a / b for a, b in zip(rates, pend, strict=True)])
        ),
        # the same loop with vision.image_observation=False (no camera image in the observation;
        # the QP servo reads the features only): the same episode, without the image's render
        "closed_loop_steps_per_s_no_image": float(np.median(lean)),
        "closed_loop_no_image_x_pendulum": float(
            np.median([a / b for a, b in zip(lean, pend, strict=True)])
        ),
    }
    if fast:
        # the same default env and servo, its QPs solved by fast_solver (the same problems; the
        # default proxqp already hands its misses to daqp)
        out["fast_solver"] = fast_solver
        out["closed_loop_steps_per_s_fast_solver"] = float(np.median(fast))
        out["closed_loop_fast_solver_x_pendulum"] = float(
            np.median([a / b for a, b in zip(fast, pend, strict=True)])
        )
    if accuracy_episodes > 0:
        out["accuracy"] = vision_accuracy(accuracy_episodes, seed, surface)
        if fast:
            out["accuracy_fast_solver"] = vision_accuracy(
                accuracy_episodes, seed, surface, solver=fast_solver
            )
    return out
