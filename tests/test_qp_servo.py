"""QP objectives/constraints, KKT of the solutions, and the servo closed loop."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import octscan_env  # noqa: F401
from baselines.qp import SOLVERS, assemble_qp, make_solver, visibility_constraint
from baselines.servo import QPVisualServo, ServoConfig
from octscan_env.errors import ConfigError, ObservationError
from octscan_env.sim.actuation import increment_bounds as actuator_bounds


def _servo_problems(n: int = 60):
    env = gym.make("OCTScan-v0")
    pol = QPVisualServo.from_env(env, solver="daqp")
    obs, _ = env.reset(seed=0)
    out = []
    for _ in range(n):
        out.append(pol.build_problem(obs)[0])
        a, _ = pol.predict(obs)
        obs, *_ = env.step(a)
    return out


def test_corrected_lower_bound() -> None:
    q = np.array([0.0, 2.0, 99.0, -29.5, 0.0])
    lo, hi = np.array([-4.71, -2.1, 0, -30, -30]), np.array([6.28, 2.1, 100, 30, 30])
    lb, ub = actuator_bounds(q, lo, hi, np.array([0.157, 0.157, 2, 2, 2]))
    np.testing.assert_allclose(lb, [-0.157, -0.157, -2.0, -0.5, -2.0])  # max(q_v,min, q_min - q)
    np.testing.assert_allclose(ub, [0.157, 0.1, 1.0, 2.0, 2.0])


def test_visibility_constraint_form() -> None:
    J = np.array([[1.0, 2.0, 0.0], [0.0, 1.0, 3.0]])
    G, h = visibility_constraint(J, np.array([100.0, 200.0]), (20, 20, 700, 556), 5.0)
    x = np.array([0.1, -0.2, 0.3, 9.0, 9.0])
    s = J @ x[:3]
    lo, hi = (np.array([20, 20]) - [100, 200]) / 5, (np.array([700, 556]) - [100, 200]) / 5
    assert np.all(G @ x <= h) == bool(np.all(s <= hi) and np.all(s >= lo))
    np.testing.assert_allclose(G[:, 3:], 0.0)


@pytest.mark.parametrize("solver", SOLVERS)
def test_solutions_satisfy_constraints_and_kkt(solver: str) -> None:
    s = make_solver(solver)
    for prob in _servo_problems():
        res = s.solve(prob)
        assert res.x is not None
        x = res.x
        assert np.all(x >= prob.lb - 1e-7) and np.all(x <= prob.ub + 1e-7)
        assert np.all(prob.G @ x <= prob.h + 1e-6)
        sol = res.solution
        assert sol.primal_residual() < 1e-6
        assert sol.dual_residual() < 1e-5
        assert abs(sol.duality_gap()) < 1e-5


def test_solvers_agree() -> None:
    probs = _servo_problems(30)
    xs = {name: [make_solver(name).solve(p).x for p in probs] for name in SOLVERS}
    for name in SOLVERS[1:]:
        np.testing.assert_allclose(np.array(xs[name]), np.array(xs["proxqp"]), atol=1e-5)


def test_a_stalled_proxqp_solve_is_finished_by_daqp() -> None:
    """ProxQP capped at one iteration cannot finish: the solve returns DAQP's solution of the
    same QP (an optimum, not a failure) and ProxQP starts afresh on the next problem."""
    from baselines.qp import ProxQPSolver

    probs = _servo_problems(5)
    stalled = ProxQPSolver(max_iter=1, max_iter_in=1)
    daqp = make_solver("daqp")
    for p in probs:
        r = stalled.solve(p)
        assert r.x is not None
        np.testing.assert_allclose(r.x, daqp.solve(p).x, rtol=0, atol=1e-12)
        assert stalled._shape is None  # re-initialised: the stalled iterate is no warm start
    fine = ProxQPSolver()
    for p in probs:  # the default caps leave the servo's usual solves to ProxQP
        r = fine.solve(p)
        assert fine._shape is not None
        np.testing.assert_allclose(r.x, daqp.solve(p).x, atol=1e-6)


def test_unknown_solver() -> None:
    with pytest.raises(ConfigError, match="unknown QP solver"):
        make_solver("cvxopt-magic")


def test_servo_config_checks() -> None:
    with pytest.raises(ConfigError, match="chi_a < chi_c"):
        ServoConfig(chi_a=1e-3, chi_c=1e-5)


def test_assemble_qp_weights() -> None:
    H1, c1 = np.eye(5), np.ones(5)
    H2, c2 = 2 * np.eye(5), -np.ones(5)
    p = assemble_qp([(1.0, (H1, c1)), (0.5, (H2, c2))])
    np.testing.assert_allclose(p.P, 2 * np.eye(5))
    np.testing.assert_allclose(p.q, 0.5 * np.ones(5))


def test_visibility_infeasible_recovers_without_raising() -> None:
    env = gym.make("OCTScan-v0")
    pol = QPVisualServo.from_env(env)
    obs, _ = env.reset(seed=0)
    obs = {k: v.copy() for k, v in obs.items()}
    obs["tip_px"][:] = [-900.0, -900.0]  # far outside: no step can get back inside this step
    action, _ = pol.predict(obs)
    assert np.all(np.isfinite(action))
    assert pol.last_info["visibility_relaxed"]
    assert not pol.last_info["solver_failed"]


def test_servo_respects_constraints_in_closed_loop() -> None:
    env = gym.make("OCTScan-v0")
    base = env.unwrapped
    pol = QPVisualServo.from_env(env)
    obs, _ = env.reset(seed=1)
    u0, v0, u1, v1 = base.cfg.camera.visibility_rect
    dq_max = np.asarray(base.cfg.robot.dq_max)
    while True:
        a, _ = pol.predict(obs)
        assert np.all(np.abs(a) <= dq_max + 1e-6)
        obs, _, term, trunc, info = env.step(a)
        assert not info["action_clipped"]
        u, v = obs["tip_px"]
        assert u0 - 1.0 <= u <= u1 + 1.0 and v0 - 1.0 <= v <= v1 + 1.0
        if term or trunc:
            break
    assert info["path_finished"] and info["coverage"] == 1.0


def test_servo_converges_from_perturbed_start() -> None:
    env = gym.make(
        "OCTScan-v0",
        schedule="gated",
        config={"task": {"start_noise": [4.0, 0.1], "schedule": "gated"}},
    )
    pol = QPVisualServo.from_env(env)
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        first = None
        for k in range(40):
            a, _ = pol.predict(obs)
            obs, _, _, _, info = env.step(a)
            if first is None and info["gate"]:
                first = k
        assert first is not None and first < 25, f"seed {seed}: the gate never opened"
        assert info["errors"]["image_px"] < 2.0 and info["errors"]["orientation"] < 0.02
        assert info["contact_state"] in (1, 2)


def test_predict_batched_observations() -> None:
    env = gym.make("OCTScan-v0")
    pol = QPVisualServo.from_env(env)
    obs, _ = env.reset(seed=0)
    single, _ = pol.predict(obs)
    batch = {k: np.stack([v, v]) for k, v in obs.items()}
    acts, state = pol.predict(batch)
    assert acts.shape == (2, 5) and state is None
    np.testing.assert_allclose(acts[0], single, atol=1e-5)


@pytest.mark.parametrize("batched", [False, True])
def test_predict_rejects_observations_that_are_not_the_envs(batched: bool) -> None:
    if batched:
        env = gym.make_vec("OCTScan-v0", num_envs=2, vectorization_mode="vector_entry_point")
    else:
        env = gym.make("OCTScan-v0")
    obs, _ = env.reset(seed=0)
    servo = QPVisualServo.from_env(env)
    servo.predict(obs)  # the env's own observation is fine
    lead = obs["q"].shape[:-1]
    bad = [
        ({k: v for k, v in obs.items() if k != "normal"}, "lacks \\['normal'\\]"),
        ({**obs, "q": np.zeros((*lead, 3))}, "'q'\\] must have shape \\(5,\\)"),
        (np.concatenate([np.ravel(v) for v in obs.values()]), "Dict observation"),
    ]
    for observation, match in bad:
        with pytest.raises(ObservationError, match=match):
            servo.predict(observation)


def test_from_env_refuses_an_env_that_is_not_octscan() -> None:
    with pytest.raises(ConfigError, match="needs an OCTScan env"):
        QPVisualServo.from_env(gym.make("Pendulum-v1"))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"chi_o": float("nan")}, "chi_o must be finite"),
        ({"chi_i": float("inf")}, "chi_i must be finite"),
        ({"eta": (float("nan"), 0.0, 0.0)}, r"eta\[0\] must be finite"),
        ({"eta": (1.0,)}, "eta must have 3 elements"),
        ({"e_o_threshold": -1.0}, r"e_o_threshold must be in \(0, 1\]"),
        ({"range_mm": 0.0}, "range_mm must be in"),
        ({"safety": "no"}, "safety must be a bool"),
        ({"chi_d": "1"}, "chi_d must be a real number"),
        ({"nope": 1}, r"unknown ServoConfig keys \['nope'\]; valid keys are \['chi_a'"),
        ({"batch_solver": "proxqp"}, "batch_solver is for a batched env"),
        ({"config": 3}, "config must be a ServoConfig or a mapping"),
    ],
)
def test_servo_settings_are_checked(kwargs: dict, match: str) -> None:
    """Nonsense settings (NaN weights, a string for a bool, unknown names) are a ConfigError, not
    a servo that outputs zeros forever or a raw TypeError."""
    with pytest.raises(ConfigError, match=match):
        QPVisualServo.from_env(gym.make("OCTScan-v0"), **kwargs)


def test_servo_settings_from_yaml_like_values() -> None:
    env = gym.make("OCTScan-v0")
    assert QPVisualServo.from_env(env, eta=[2.0, 0.2, -0.1]).config.eta == (2.0, 0.2, -0.1)
    assert QPVisualServo.from_env(env, config={"chi_o": 2.0}).config.chi_o == 2.0
    assert ServoConfig.paper(safety=True).safety  # an explicit choice wins over the preset
