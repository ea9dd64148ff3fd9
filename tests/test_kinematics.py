"""Every Jacobian against central finite differences, projections, the q <-> x mapping."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from octscan_env.config import CameraConfig, RobotConfig
from octscan_env.sim.kinematics import Kinematics, bend_functions

EPS = 1e-6


def _configs(rng: np.random.Generator) -> list[np.ndarray]:
    qs = [
        np.array(
            [
                rng.uniform(-4, 6),
                rng.uniform(-2, 2),
                rng.uniform(0, 100),
                rng.uniform(-20, 20),
                rng.uniform(-20, 20),
            ]
        )
        for _ in range(20)
    ]
    for beta in (0.0, 1e-7, -3e-5, 9e-4, 1.1e-3, -1e-3):  # across the series / closed-form switch
        qs.append(np.array([rng.uniform(-3, 3), beta, rng.uniform(10, 90), 1.0, -2.0]))
    return qs


def _fd(f, x: np.ndarray) -> np.ndarray:
    cols = []
    for i in range(len(x)):
        dx = np.zeros_like(x)
        dx[i] = EPS
        cols.append((f(x + dx) - f(x - dx)) / (2 * EPS))
    return np.column_stack(cols)


@pytest.mark.parametrize("tilt", [0.0, 0.2])
def test_instrument_jacobians_match_finite_differences(
    kin: Kinematics, rng: np.random.Generator, tilt: float
) -> None:
    k = (
        Kinematics(dataclasses.replace(RobotConfig(), channel_tilt=tilt), CameraConfig())
        if tilt
        else kin
    )
    for q in _configs(rng):
        pose = k.instrument_pose(q[:3])
        np.testing.assert_allclose(
            pose.J_ins, _fd(lambda x: k.instrument_pose(x).tip, q[:3]), atol=1e-6
        )
        np.testing.assert_allclose(
            pose.J_bend, _fd(lambda x: k.instrument_pose(x).bend_end, q[:3]), atol=1e-6
        )
        np.testing.assert_allclose(
            pose.J_d,
            _fd(lambda x, q=q: k.instrument_pose(np.array([x[0], x[1], q[2]])).direction, q[:2]),
            atol=1e-7,
        )
        assert np.linalg.norm(pose.direction) == pytest.approx(1.0, abs=1e-12)


def test_image_jacobians_match_finite_differences(
    kin: Kinematics, rng: np.random.Generator
) -> None:
    for q in _configs(rng):
        if kin.tip_c0(q)[2] < 5.0:
            continue
        jac = kin.jacobians(q)
        np.testing.assert_allclose(jac["J_r"], _fd(kin.tip_c0, q), atol=1e-6)
        np.testing.assert_allclose(
            jac["J"], _fd(lambda x: kin.project(kin.tip_c0(x)), q), rtol=1e-5, atol=1e-4
        )
        np.testing.assert_allclose(
            jac["J_m_ins"],
            _fd(lambda x: kin.project(kin.instrument_pose(x).tip), q[:3]),
            rtol=1e-5,
            atol=1e-4,
        )
        # the camera moves the probe with it: no image motion of the tip in the real image
        np.testing.assert_allclose(
            jac["J"][:, :3], kin.interaction_matrix(kin.tip_c0(q)) @ jac["J_ins"]
        )


def test_interaction_matrix_matches_finite_differences(kin: Kinematics) -> None:
    p = np.array([12.0, -7.0, 80.0])
    np.testing.assert_allclose(kin.interaction_matrix(p), _fd(kin.project, p), rtol=1e-7)


def test_bend_functions_smooth_through_zero() -> None:
    for b in (1e-3 - 1e-12, 1e-3 + 1e-12):
        f, g, fp, gp = bend_functions(b)
        f2, g2, fp2, gp2 = bend_functions(-b)
        assert (
            f == pytest.approx(-f2)
            and g == pytest.approx(g2)
            and fp == pytest.approx(fp2)
            and gp == pytest.approx(-gp2)
        )
    lo, hi = bend_functions(0.999999e-3), bend_functions(1.000001e-3)
    np.testing.assert_allclose(lo, hi, rtol=1e-5)


def test_straight_instrument_tip(kin: Kinematics) -> None:
    pose = kin.instrument_pose(np.array([0.3, 0.0, 40.0]))
    np.testing.assert_allclose(pose.tip, np.array([-13.3, 6.2, -34.3 + 40.0 + 18.5 + 25.0]))
    np.testing.assert_allclose(pose.direction, [0.0, 0.0, 1.0])


def test_quarter_bend_geometry(kin: Kinematics) -> None:
    s = kin.robot.bend_length
    pose = kin.instrument_pose(np.array([0.0, np.pi / 2, 0.0]))
    # a quarter circle of radius 2s/pi ends at (r, 0, r) from the channel exit, pointing along +x
    r = 2 * s / np.pi
    np.testing.assert_allclose(pose.bend_end - kin.ch2cam_t, [r, 0.0, r], atol=1e-12)
    np.testing.assert_allclose(pose.direction, [1.0, 0.0, 0.0], atol=1e-12)


def test_branch_symmetry_gives_same_pose(kin: Kinematics) -> None:
    a = kin.instrument_pose(np.array([0.4, 0.9, 50.0]))
    b = kin.instrument_pose(np.array([0.4 + np.pi, -0.9, 50.0]))
    np.testing.assert_allclose(a.tip, b.tip, atol=1e-12)
    np.testing.assert_allclose(a.direction, b.direction, atol=1e-12)


def test_projection_of_known_points(kin: Kinematics) -> None:
    cam = kin.camera
    np.testing.assert_allclose(kin.project(np.array([0.0, 0.0, 50.0])), [cam.cx, cam.cy])
    np.testing.assert_allclose(
        kin.project(np.array([10.0, -5.0, 100.0])), [cam.cx + cam.fx * 0.1, cam.cy - cam.fy * 0.05]
    )
    uv = np.array([[100.0, 50.0], [600.0, 500.0]])
    rays = kin.back_project(uv)
    np.testing.assert_allclose(kin.project(rays * 70.0), uv)


def test_q_to_x_round_trip(kin: Kinematics, rng: np.random.Generator) -> None:
    q = rng.normal(size=5)
    np.testing.assert_allclose(kin.x_to_q(kin.q_to_x(q)), q)
    np.testing.assert_allclose(kin.tendons_to_camera(kin.q_to_x(q)[3:5])[:2], q[3:5])
