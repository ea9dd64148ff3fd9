"""Backlash operator, BacklashActuation, model errors and the OCTScanBacklash-v0 env."""

from __future__ import annotations

import dataclasses
import warnings

import gymnasium as gym
import numpy as np
import pytest

import octscan_env
from octscan_env.config import BacklashConfig, RobotConfig
from octscan_env.errors import ConfigError
from octscan_env.perception import DelayedPerception
from octscan_env.sim.actuation import BacklashActuation, play_operator
from octscan_env.sim.model_errors import perturb_robot, sample_episode_model

W = np.array([0.1, 0.2, 1.0, 0.05, 0.0])  # widths per joint (the last one: no backlash)


def run_operator(xs: np.ndarray, width: float, y0: float) -> np.ndarray:
    y = np.array([y0])
    out = []
    for x in xs:
        y = play_operator(np.array([x]), y, np.array([width]))
        out.append(float(y[0]))
    return np.array(out)


# ----------------------------------------------------------------------------- operator
def test_dead_band_upward_and_downward() -> None:
    # output at 0, command at the band centre: moving within +-w/2 leaves the output still
    w = 0.4
    ys = run_operator(np.array([0.1, 0.19, -0.19, -0.05]), w, 0.0)
    np.testing.assert_array_equal(ys, 0.0)
    # pushing up beyond the edge drags the output at x - w/2
    ys = run_operator(np.array([0.3, 0.5, 0.7]), w, 0.0)
    np.testing.assert_allclose(ys, [0.1, 0.3, 0.5])
    # pushing down beyond the lower edge drags it at x + w/2
    ys = run_operator(np.array([-0.3, -0.6]), w, 0.0)
    np.testing.assert_allclose(ys, [-0.1, -0.4])


def test_reversal_waits_for_the_full_width() -> None:
    w = 0.4
    up = np.linspace(0.0, 1.0, 11)  # engaged on the upper edge: y = x - 0.2
    down = np.linspace(1.0, 0.0, 11)[1:]
    ys = run_operator(np.concatenate([up, down]), w, -0.2)
    np.testing.assert_allclose(ys[:11], up - 0.2, atol=1e-12)
    # after the reversal at x = 1 the output (0.8) holds while x >= 0.8 - w/2, then follows x + w/2
    down_ys = ys[11:]
    expected = np.where(down >= 0.6 - 1e-12, 0.8, down + 0.2)
    np.testing.assert_allclose(down_ys, expected, atol=1e-12)
    # the lost motion on reversal equals the width
    assert down_ys[-1] == pytest.approx(0.2)


def test_zero_width_is_identity() -> None:
    rng = np.random.default_rng(3)
    xs = rng.normal(size=(50, 5))
    act = BacklashActuation(np.zeros(5))
    act.reset(xs[0], rng)
    for x in xs:
        np.testing.assert_array_equal(act.apply(x), x)
    np.testing.assert_array_equal(act.gap, 0.0)


def test_actuation_initial_offset_inside_band_and_gap() -> None:
    rng = np.random.default_rng(0)
    act = BacklashActuation(W, initial="random")
    x0 = np.array([1.0, 0.5, 40.0, 0.0, 0.0])
    act.reset(x0, rng)
    assert np.all(np.abs(act.offset0) <= W / 2 + 1e-12)
    assert np.any(act.offset0 != 0.0)
    # a small command change inside the band leaves the true joints at the start
    y = act.apply(x0 + 0.001 * np.sign(act.offset0))
    np.testing.assert_allclose(y, x0 + act.offset0)
    y = act.apply(x0 + 2.0 * W)
    np.testing.assert_allclose(y, x0 + 2.0 * W - W / 2)
    np.testing.assert_allclose(act.gap, W / 2)
    center = BacklashActuation(W, initial="center")
    center.reset(x0, np.random.default_rng(0))
    np.testing.assert_array_equal(center.offset0, 0.0)


@pytest.mark.parametrize(
    ("widths", "initial", "match"),
    [
        (np.array([0.1, 0.1, 0.1, 0.1]), "random", "5 finite"),
        (np.array([0.1, -0.1, 0.1, 0.1, 0.1]), "random", ">= 0"),
        (np.array([0.1, np.nan, 0.1, 0.1, 0.1]), "random", "finite"),
        (np.zeros(5), "middle", "initial"),
    ],
)
def test_actuation_bad_input(widths: np.ndarray, initial: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        BacklashActuation(widths, initial)


def test_actuation_bad_command_shape() -> None:
    act = BacklashActuation(W)
    act.reset(np.zeros(5), np.random.default_rng(0))
    with pytest.raises(ValueError, match="shape"):
        act.apply(np.zeros(3))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"width_low": (0.1, 0.1, 0.1, 0.1)},
        {"width_low": (0.2, 0.0, 0.0, 0.0, 0.0), "width_high": (0.1, 0.1, 0.1, 0.1, 0.1)},
        {"width_low": (-0.1, 0.0, 0.0, 0.0, 0.0)},
        {"jc_gain_scale": (1.1, 0.9)},
        {"bend_length_scale": (0.0, 1.0)},
        {"sensing_latency": 2},
        {"initial": "edge"},
    ],
)
def test_config_rejects_bad_values(kwargs: dict) -> None:
    with pytest.raises(ConfigError):
        BacklashConfig(**kwargs)


def test_config_from_dict_rejects_unknown_keys() -> None:
    with pytest.raises(ConfigError, match="unknown BacklashConfig keys"):
        gym.make("OCTScanBacklash-v0", backlash={"widths": [0.1] * 5})


# ----------------------------------------------------------------------------- model errors
def test_perturb_robot_scales_lengths_and_rotates_jc() -> None:
    nom = RobotConfig()
    r = perturb_robot(nom, 1.1, 0.9, (1.05, 0.95), 0.1)
    assert r.bend_length == pytest.approx(nom.bend_length * 1.1)
    assert r.probe_length == pytest.approx(nom.probe_length * 0.9)
    jc = np.asarray(r.camera_jacobian)
    c, s = np.cos(0.1), np.sin(0.1)
    expected = np.array([[c, -s], [s, c]]) @ np.diag([15.4, 15.4]) @ np.diag([1.05, 0.95])
    np.testing.assert_allclose(jc[:2], expected)
    assert r.q_min == nom.q_min  # everything else untouched


def test_sample_episode_model_within_ranges() -> None:
    cfg = BacklashConfig()
    rng = np.random.default_rng(5)
    for _ in range(20):
        robot, act, draws = sample_episode_model(cfg, RobotConfig(), rng)
        w = np.asarray(draws["widths"])
        assert np.all(w >= np.asarray(cfg.width_low)) and np.all(w <= np.asarray(cfg.width_high))
        lo, hi = cfg.bend_length_scale
        assert lo * 18.5 <= robot.bend_length <= hi * 18.5
        assert cfg.jc_rotation[0] <= draws["jc_rotation_rad"] <= cfg.jc_rotation[1]
        np.testing.assert_array_equal(act.widths, w)


def test_ideal_config_draws_nominal_model() -> None:
    robot, act, _ = sample_episode_model(
        BacklashConfig.ideal(), RobotConfig(), np.random.default_rng(0)
    )
    np.testing.assert_allclose(
        np.asarray(robot.camera_jacobian), np.asarray(RobotConfig().camera_jacobian)
    )
    assert robot.bend_length == RobotConfig().bend_length
    np.testing.assert_array_equal(act.widths, 0.0)


# ----------------------------------------------------------------------------- env
def test_registered() -> None:
    assert "OCTScanBacklash-v0" in octscan_env.ENV_IDS
    assert "OCTScanBacklash-v0" in gym.registry
    env = gym.make("OCTScanBacklash-v0")
    assert env.spec is not None and env.spec.max_episode_steps == octscan_env.MAX_EPISODE_STEPS
    assert env.unwrapped.cfg.task.schedule == "gated"
    env.close()


def test_gymnasium_check_env() -> None:
    from gymnasium.utils.env_checker import check_env

    # the only advisory allowed is the [-1, 1] action recommendation (physical units by design,
    # RL uses RescaleAction: checked with warnings as errors below)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gym.make("OCTScanBacklash-v0").unwrapped, skip_render_check=True)
    messages = [str(w.message) for w in caught]
    assert all("symmetric and normalized" in m for m in messages), messages


def test_sb3_check_env_rescaled() -> None:
    pytest.importorskip("stable_baselines3")
    from gymnasium.wrappers import RescaleAction
    from stable_baselines3.common.env_checker import check_env

    one = np.ones(5, dtype=np.float32)
    env = RescaleAction(gym.make("OCTScanBacklash-v0"), -one, one)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, warn=True)


def rollout(seed: int, n: int = 50) -> tuple[list, list, dict]:
    env = gym.make("OCTScanBacklash-v0")
    obs, info0 = env.reset(seed=seed)
    rng = np.random.default_rng(123)
    lo, hi = env.action_space.low, env.action_space.high
    obs_seq, rewards = [obs], []
    for _ in range(n):
        obs, r, te, tr, _ = env.step(rng.uniform(lo, hi).astype(np.float32))
        obs_seq.append(obs)
        rewards.append(r)
        if te or tr:
            break
    return obs_seq, rewards, info0


def test_seeded_determinism_50_steps() -> None:
    a_obs, a_r, a_info = rollout(7)
    b_obs, b_r, b_info = rollout(7)
    assert a_info["backlash"] == b_info["backlash"]
    assert a_r == b_r
    for x, y in zip(a_obs, b_obs, strict=True):
        for k in x:
            np.testing.assert_array_equal(x[k], y[k])
    _, _, c_info = rollout(8)
    assert c_info["backlash"]["widths"] != a_info["backlash"]["widths"]


def test_true_draws_in_info_not_in_obs() -> None:
    env = gym.make("OCTScanBacklash-v0")
    obs, info = env.reset(seed=11)
    draws = info["backlash"]
    assert set(draws) >= {
        "widths",
        "bend_length_mm",
        "probe_length_mm",
        "jc_gains",
        "jc_rotation_rad",
    }
    assert len(info["backlash_offset0"]) == 5
    assert set(obs) == set(gym.make("OCTScan-v0").observation_space.spaces)
    flat = np.concatenate([np.ravel(v) for v in obs.values()])
    secret = np.concatenate(
        [draws["widths"], [draws["bend_length_mm"], draws["probe_length_mm"]], draws["jc_gains"]]
    )
    for s in secret:
        assert not np.any(np.isclose(flat, np.float32(s), rtol=0, atol=1e-7)), s
    obs, _, _, _, sinfo = env.step(np.zeros(5, dtype=np.float32))
    assert sinfo["backlash"] == draws
    # the base env's step info is all there
    for key in (
        "errors",
        "reward_terms",
        "action_clipped",
        "tracking",
        "coverage",
        "is_success",
        "gate",
    ):
        assert key in sinfo
    assert np.all(np.abs(sinfo["joint_gap"]) <= 0.5 * np.asarray(draws["widths"]) + 1e-9)


def test_backlash_moves_true_joints_less_than_commanded() -> None:
    env = gym.make(
        "OCTScanBacklash-v0",
        backlash={
            "width_low": (0.1, 0.1, 0.5, 0.1, 0.1),
            "width_high": (0.1, 0.1, 0.5, 0.1, 0.1),
            "initial": "center",
        },
    )
    env.reset(seed=0)
    base = env.unwrapped
    q0 = base.state.q_true.copy()
    env.step(np.array([0.04, 0.0, 0.0, 0.0, 0.0], dtype=np.float32))  # inside the half width 0.05
    assert base.state.q_true[0] == pytest.approx(q0[0])
    env.step(np.array([0.04, 0.0, 0.0, 0.0, 0.0], dtype=np.float32))  # 0.08 total: 0.03 beyond
    assert base.state.q_true[0] == pytest.approx(q0[0] + 0.03, abs=1e-6)


def test_ideal_backlash_env_matches_octscan_v0() -> None:
    kw = {"pixel_noise": 0.0, "q_noise": (0.0,) * 5, "schedule": "gated"}
    a = gym.make(
        "OCTScanBacklash-v0", backlash=BacklashConfig.ideal(), camera_estimate="true", **kw
    )
    b = gym.make("OCTScan-v0", **kw)
    a.reset(seed=3)
    b.reset(seed=3)
    # the backlash env draws from the RNG before the start noise, so compare the physics instead
    ua, ub = a.unwrapped, b.unwrapped
    ub.sim.reset(ua.state.q_cmd, np.random.default_rng(0))
    for _ in range(5):
        dq = np.array([0.05, -0.02, 0.5, 0.3, -0.2])
        sa = ua.sim.step(dq)
        sb = ub.sim.step(dq)
        np.testing.assert_allclose(sa.tip, sb.tip, atol=1e-9)
        np.testing.assert_allclose(sa.q_true, sb.q_true, atol=1e-12)


def test_commanded_camera_estimate_hides_camera_backlash() -> None:
    kw = {"pixel_noise": 0.0, "q_noise": (0.0,) * 5}
    env = gym.make(
        "OCTScanBacklash-v0",
        backlash={"width_low": (0.0, 0.0, 0.0, 0.1, 0.1), "width_high": (0.0, 0.0, 0.0, 0.1, 0.1)},
        camera_estimate="commanded",
        **kw,
    )
    obs, _ = env.reset(seed=1)
    for _ in range(3):
        obs, *_ = env.step(np.array([0, 0, 0, 2.0, 0], dtype=np.float32))
    s = env.unwrapped.state
    np.testing.assert_allclose(obs["q"][3:5], s.q_cmd[3:5], atol=1e-5)  # encoder estimate
    assert abs(s.q_true[3] - s.q_cmd[3]) > 0.5  # the true camera lags by J_c * w/2 ~ 0.77 mm
    true_env = gym.make(
        "OCTScanBacklash-v0",
        backlash={"width_low": (0.0, 0.0, 0.0, 0.1, 0.1), "width_high": (0.0, 0.0, 0.0, 0.1, 0.1)},
        camera_estimate="true",
        **kw,
    )
    obs_t, _ = true_env.reset(seed=1)
    for _ in range(3):
        obs_t, *_ = true_env.step(np.array([0, 0, 0, 2.0, 0], dtype=np.float32))
    np.testing.assert_allclose(obs_t["q"][3:5], true_env.unwrapped.state.q_true[3:5], atol=1e-5)


def test_board_camera_estimate_is_the_default_and_shifts_probe_px() -> None:
    """The backlash default: camera translation from the board (true + q_noise[3:5]); probe_px
    is the OCT point seen through that estimate, so its error is the camera error times fx / z."""
    env = gym.make("OCTScanBacklash-v0", pixel_noise=0.0)
    base = env.unwrapped
    assert base.cfg.perception.camera_estimate == "board"
    assert base.cfg.perception.q_noise[3:5] == (0.12, 0.12)
    obs, _ = env.reset(seed=4)
    cam_err, px_err = [], []
    for _ in range(40):
        obs, *_ = env.step(np.zeros(5, dtype=np.float32))
        s = base.state
        d = obs["q"][3:5] - s.q_true[3:5]  # (2,) [mm] camera estimate error
        shifted = s.tip + np.array([d[0], d[1], 0.0])
        np.testing.assert_allclose(obs["probe_px"], base.kin.project_point(shifted), atol=2e-3)
        cam_err.append(d)
        px_err.append(obs["probe_px"] - base.kin.project_point(s.tip))
    cam_err = np.array(cam_err)
    assert 0.06 < cam_err.std() < 0.25  # the documented 0.12 mm per axis
    assert np.abs(np.array(px_err)).max() > 0.1  # probe_px does carry it


def test_sensing_latency_returns_previous_features() -> None:
    env = gym.make(
        "OCTScanBacklash-v0", backlash={"sensing_latency": 1}, pixel_noise=0.0, q_noise=(0.0,) * 5
    )
    assert isinstance(env.unwrapped.sensing.perception, DelayedPerception)
    obs0, _ = env.reset(seed=2)
    obs1, *_ = env.step(np.array([0.1, 0, 0, 0, 0], dtype=np.float32))
    np.testing.assert_array_equal(obs1["probe_px"], obs0["probe_px"])  # one step late
    obs2, *_ = env.step(np.zeros(5, dtype=np.float32))
    assert not np.array_equal(obs2["probe_px"], obs1["probe_px"])


def test_bad_camera_estimate_rejected() -> None:
    with pytest.raises(ConfigError, match="camera_estimate"):
        gym.make("OCTScanBacklash-v0", camera_estimate="encoders")


def test_explicit_schedule_and_noise_respected() -> None:
    env = gym.make(
        "OCTScanBacklash-v0",
        config={"task": {"schedule": "timed"}, "perception": {"pixel_noise": 0.5}},
    )
    cfg = env.unwrapped.cfg
    assert cfg.task.schedule == "timed"
    assert cfg.perception.pixel_noise == 0.5
    cfg2 = gym.make("OCTScanBacklash-v0").unwrapped.cfg
    assert cfg2.perception.pixel_noise == dataclasses.replace(cfg2.perception).pixel_noise == 1.0


def _tracking_error(env: gym.Env, seeds: tuple[int, ...]) -> float:
    from baselines.servo import QPVisualServo

    pol = QPVisualServo.from_env(env, safety=False)  # the calibration is of the paper's servo
    means = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        pol.reset()
        errs = []
        while True:
            a, _ = pol.predict(obs)
            obs, _, te, tr, info = env.step(a)
            if info["tracking"]:
                errs.append(info["errors"]["image_px"])
            if te or tr:
                break
        means.append(np.mean(errs))
    return float(np.mean(means))


def test_qp_servo_runs_and_backlash_costs_it_pixels() -> None:
    """The paper's servo: backlash adds about 1 px to the noise floor; the commanded (encoder)
    camera estimate, blind to the camera play, adds several more."""
    seeds = (10_000, 10_001, 10_002)
    board = _tracking_error(gym.make("OCTScanBacklash-v0"), seeds)
    floor = _tracking_error(gym.make("OCTScanBacklash-v0", backlash=BacklashConfig.ideal()), seeds)
    commanded = _tracking_error(gym.make("OCTScanBacklash-v0", camera_estimate="commanded"), seeds)
    assert floor + 0.4 < board < 5.0
    assert board + 1.0 < commanded < 9.0


@pytest.mark.parametrize(
    "backlash",
    [
        {"width_low": [0.1] * 5, "width_high": [0.2] * 5},
        {"bend_length_scale": [0.9, 1.1]},
        {"initial": "center", "jc_rotation": [-0.05, 0.05]},
    ],
)
def test_the_ideal_robot_refuses_backlash_it_would_ignore(backlash: dict) -> None:
    """Widths and model errors on the ideal robot raise, naming the fields and the backlash ids
    (they used to be ignored); its one backlash setting, sensing_latency, and the no-op
    BacklashConfig.ideal() are accepted."""
    field = next(iter(backlash))
    with pytest.raises(ConfigError, match=rf"{field}=.*ideal robot has no tendon play.*backlash"):
        gym.make("OCTScan-v0", backlash=backlash)
    gym.make("OCTScan-v0", backlash={"sensing_latency": 1}).reset(seed=0)
    gym.make("OCTScan-v0", backlash=BacklashConfig.ideal()).reset(seed=0)
    gym.make("OCTScanBacklash-v0", backlash=backlash).reset(seed=0)
