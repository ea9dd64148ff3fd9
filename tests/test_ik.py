"""IK sweep: the default circle is reachable with the probe parallel to the surface and visible."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import octscan_env  # noqa: F401
from octscan_env.sim.ik import solve_ik

GUESSES = [
    np.zeros(5),
    np.array([0, 0, -10.0, 5, 0]),
    np.array([0, 0, -10.0, -5, 0]),
    np.array([0, 0, -10.0, 0, 5]),
    np.array([0, 0, -10.0, 0, -5]),
]


def test_default_circle_reachable_and_visible() -> None:
    env = gym.make("OCTScan-v0").unwrapped
    kin, task = env.kin, env.task
    lo, hi = np.asarray(kin.robot.q_min), np.asarray(kin.robot.q_max)
    q = env.start_q.copy()
    worst_res, worst_orient, max_beta, max_d, max_cam = 0.0, 0.0, 0.0, 0.0, 0.0
    for i in range(task.n):
        # warm start from the previous sample, plus a few retracted guesses (LM is local)
        tries = [
            solve_ik(
                kin, task.targets[i], q + dq, normal=task.normals[i], camera_weight=1e-4, iters=200
            )
            for dq in GUESSES
        ]
        q, res = min(
            tries,
            key=lambda t: t[1] + abs(kin.instrument_pose(t[0][:3]).direction @ task.normals[i]),
        )
        pose = kin.instrument_pose(q[:3])
        orient = abs(pose.direction @ task.normals[i])
        u, v = kin.project_point(pose.tip)
        assert 0 <= u <= kin.camera.width and 0 <= v <= kin.camera.height, (
            f"sample {i} projects outside the image"
        )
        assert np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9)
        worst_res, worst_orient = max(worst_res, res), max(worst_orient, orient)
        max_beta, max_d, max_cam = (
            max(max_beta, abs(q[1])),
            max(max_d, q[2]),
            max(max_cam, np.abs(q[3:5]).max()),
        )
    assert worst_res < 1e-3, worst_res
    assert worst_orient < 1e-3, worst_orient
    # the spec's finding: at the edge of the workspace (beta near 2.1, d near 100)
    assert max_beta > 1.9 and max_d > 95.0
    assert max_cam < 30.0
