"""Batched contact: the plane shortcut equals the centre-line contact, on every branch."""

from __future__ import annotations

import numpy as np
import pytest

from octscan_env.config import CameraConfig, RobotConfig
from octscan_env.sim.batch_kinematics import BatchKinematics
from octscan_env.sim.batch_sim import BatchSurface, instrument_contact, plane_contact
from octscan_env.sim.tissue import Plane


@pytest.mark.parametrize(("tilt", "whole"), [(0.0, True), (0.3, True), (0.0, False)])
def test_plane_contact_matches_centre_line_contact(tilt: float, whole: bool) -> None:
    rng = np.random.default_rng(3)
    n = 400
    bkin = BatchKinematics(RobotConfig(channel_tilt=tilt), CameraConfig())
    q = np.column_stack(
        [rng.uniform(-3, 3, n), rng.uniform(-2, 2, n), rng.uniform(20, 90, n)]
    )  # (n, 3)
    q[:3, 1] = [0.0, 1e-10, -3e-4]  # straight and series branches
    bend = bkin.robot.bend_length * rng.uniform(0.9, 1.1, n)  # (n,) per-env true lengths
    probe = bkin.robot.probe_length * rng.uniform(0.9, 1.1, n)
    pose = bkin.instrument_pose(q, bend, probe, jacobians=False)
    camera = rng.uniform(-2, 2, (n, 3))  # (n, 3) [mm]
    tip_kin = pose.tip + camera
    # planes through the tips, shifted so that some instruments are clear, some touch by the
    # tip, some by the shaft
    normal = np.array([0.2, -0.3, -1.0]) / np.linalg.norm([0.2, -0.3, -1.0])
    depth = float(np.median(tip_kin @ normal))
    surf = BatchSurface(Plane(point=depth * normal, normal=normal))
    xyz = bkin.centre_line(q, pose, bend) + camera.T[:, None, :]  # (3, M, n) F_c0
    r, kappa = 1.5, 0.4
    ref = instrument_contact(surf, xyz, tip_kin, r, kappa, whole)
    got = plane_contact(surf, bkin, q, pose, camera, tip_kin, bend, r, kappa, whole)
    touch = ref["indentation"] > 0
    assert 0 < touch.sum() < n
    shaft_deeper = ref["commanded"] > r - surf.signed_distance(tip_kin) + 1e-9
    assert (touch & shaft_deeper).any() and (touch & ~shaft_deeper).any()
    for key in ("indentation", "shift", "shaft", "commanded"):
        np.testing.assert_allclose(got[key], ref[key], rtol=1e-12, atol=1e-12, err_msg=key)
