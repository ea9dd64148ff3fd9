"""Soft-tissue contact: springs in series, reported indentation and force."""

from __future__ import annotations

import numpy as np
import pytest

from octscan_env.config import EnvConfig
from octscan_env.sim.ik import solve_ik
from octscan_env.sim.oct import ContactState
from octscan_env.sim.simulator import STRASSimulator


@pytest.mark.parametrize("depth", [-1.0, 0.0, 0.5, 2.0, 12.0])
def test_indentation_springs_in_series(depth: float) -> None:
    cfg = EnvConfig()
    sim = STRASSimulator(cfg)
    m = sim.surface.normal
    P = np.array([-10.0, 0.0, 70.0 - (m[0] * -10.0) / m[2]])
    r = cfg.robot.sheath_radius
    target = P + (r - depth) * m  # kinematic probe `depth` mm inside the tissue
    q, res = solve_ik(
        sim.kin,
        target,
        np.array([0.5, -1.0, 80.0, 5.0, 0.0]),
        normal=m,
        camera_weight=1e-7,
        iters=200,
    )
    assert res < 0.05  # near the target is enough: the exact kinematic penetration is used below
    st = sim.reset(q, np.random.default_rng(0))
    depth = r - sim.surface.signed_distance(sim.kin.tip_c0(q))  # the exact kinematic penetration
    pen = max(depth, 0.0)
    assert st.penetration == pytest.approx(pen, abs=1e-6)
    assert st.indentation == pytest.approx(cfg.contact.kappa * pen, abs=1e-6)
    assert st.force == pytest.approx(cfg.contact.k_tissue * st.indentation)
    # the true probe sits at the surface minus the indentation along m
    assert sim.surface.signed_distance(st.tip) == pytest.approx(
        r - st.indentation if pen > 0 else r - depth, abs=1e-6
    )
    nm = float(st.direction @ m)
    assert st.gap == pytest.approx(
        sim.surface.signed_distance(st.tip) / np.sqrt(1 - nm * nm) - r, abs=1e-9
    )
    expected = ContactState.CONTACT if depth >= 0 else ContactState.NEAR
    assert st.contact is expected


def test_step_accumulates_commands() -> None:
    sim = STRASSimulator(EnvConfig())
    q0 = np.array([0.3, -1.0, 80.0, 0.0, 0.0])
    sim.reset(q0, np.random.default_rng(0))
    st = sim.step(np.array([0.01, 0.0, 1.0, 0.5, -0.5]))
    np.testing.assert_allclose(st.q_cmd, q0 + np.array([0.01, 0.0, 1.0, 0.5, -0.5]))
    np.testing.assert_allclose(st.q_true, st.q_cmd, atol=1e-12)  # ideal actuation
    np.testing.assert_allclose(st.camera, [0.5, -0.5, 0.0], atol=1e-12)
    np.testing.assert_allclose(st.tip - st.tip_ck, st.camera, atol=1e-12)
