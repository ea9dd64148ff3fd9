"""The probe's depth from the OCT gap in state II (``VisionConfig.gap_depth``)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import octscan_env  # noqa: F401
from baselines.servo import QPVisualServo
from octscan_env.sim.oct import ContactState


def _vision_env(**vision: object) -> gym.Env:
    env = gym.make("OCTScanVision-v0", config={"vision": dict(vision)})
    env.reset(seed=10000)
    env.step(np.zeros(5, dtype=np.float32))  # the first frame fits the board pose
    return env


@pytest.mark.parametrize("gap", [0.0, 0.4, 1.5])
def test_ray_depth_lands_gap_outside_the_axis_surface(gap: float) -> None:
    """On the (plane) default scene the first-order offset is exact: the point found along the
    ray lies ``gap`` outside the estimated axis surface."""
    per = _vision_env().unwrapped.sensing.perception
    assert per.axis_surface_est is not None
    cam = np.array([3.0, -2.0])  # [mm] camera translation
    ray = np.array([0.1, -0.05, 1.0])
    ray /= np.linalg.norm(ray)
    lam = per._ray_depth(ray, cam, gap)
    p = np.array([cam[0], cam[1], 0.0]) + lam * ray  # (3,) F_c0
    assert per.axis_surface_est.signed_distance(p) == pytest.approx(gap, abs=1e-9)


def test_ray_depth_of_a_grazing_ray_is_nan() -> None:
    """A ray nearly parallel to the surface gives no depth (the offset would blow up)."""
    per = _vision_env().unwrapped.sensing.perception
    m = per.axis_surface_est.normal_at(np.zeros(3))
    tangent = np.cross(m, [0.0, 1.0, 0.0])  # in the surface's tangent plane
    tangent *= np.sign(tangent[2])  # away from the camera
    ray = tangent - 0.05 * m  # toward the surface, 3 deg from grazing
    ray /= np.linalg.norm(ray)
    assert np.isfinite(per._ray_depth(ray, np.zeros(2), 0.0))  # it does hit the surface
    assert np.isnan(per._ray_depth(ray, np.zeros(2), 1.0))
    assert np.isnan(per._ray_depth(-ray, np.zeros(2), 1.0))  # a miss


def _recorded_actions(seed: int, steps: int) -> list[np.ndarray]:
    """The QP servo's actions on the backlash vision env (gap depth on)."""
    env = gym.make("OCTScanBacklashVision-v0")
    policy = QPVisualServo.from_env(env)
    obs, _ = env.reset(seed=seed)
    policy.reset()
    actions = []
    for _ in range(steps):
        actions.append(policy.predict(obs)[0])
        obs, _, term, trunc, _ = env.step(actions[-1])
        if term or trunc:
            break
    return actions


def _probe_px_errors(gap_depth: bool, seed: int, actions: list[np.ndarray]) -> np.ndarray:
    """|probe_px estimate - truth| [px] on the frames in state II, replaying ``actions`` (the
    true trajectory does not depend on the estimate: both settings see the same states)."""
    env = gym.make("OCTScanBacklashVision-v0", config={"vision": {"gap_depth": gap_depth}})
    base = env.unwrapped
    env.reset(seed=seed)
    errs = []
    for a in actions:
        obs, *_ = env.step(a)
        if base.sensing.perception.last_contact.state == ContactState.NEAR:
            truth = base.kin.project_point(base.state.tip)
            errs.append(float(np.linalg.norm(obs["probe_px"] - truth)))
    return np.asarray(errs)


def test_gap_depth_removes_the_model_depth_error_out_of_contact() -> None:
    """Out of contact the model's depth is off by the kinematic errors (a few mm, several
    pixels in the virtual camera once the camera has moved); the B-scan gap removes most of it.
    (In closed loop the wrong depth also lets the camera drift: up to 40 px on seed 10001.)"""
    with_gap, without = [], []
    for seed in (10001, 10002):
        actions = _recorded_actions(seed, 400)
        with_gap.append(_probe_px_errors(True, seed, actions))
        without.append(_probe_px_errors(False, seed, actions))
    w, wo = np.concatenate(with_gap), np.concatenate(without)
    assert len(w) > 20 and len(w) == len(wo)
    assert w.mean() < 1.5
    assert w.mean() < 0.75 * wo.mean()
