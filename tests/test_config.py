"""Bad configuration values raise ValueError with a message that says what is wrong."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import pytest

import octscan_env
import octscan_env.envs
from octscan_env.config import (
    CameraConfig,
    ContactConfig,
    EnvConfig,
    OCTConfig,
    PathConfig,
    PerceptionConfig,
    RenderConfig,
    RobotConfig,
    SurfaceConfig,
    TaskConfig,
    VisionConfig,
    from_dict,
)
from octscan_env.errors import ConfigError, OctscanError, UnreachableError


@pytest.mark.parametrize(
    ("factory", "match"),
    [
        (lambda: RobotConfig(bend_length=-1.0), "bend_length"),
        (lambda: RobotConfig(probe_length=0.0), "probe_length"),
        (lambda: RobotConfig(sheath_radius=-0.1), "sheath_radius"),
        (
            lambda: RobotConfig(q_min=(0, -2.1, 0, -30, -30), q_max=(-1, 2.1, 100, 30, 30)),
            "inverted",
        ),
        (lambda: RobotConfig(dq_max=(0.1, 0.1, 0.0, 2, 2)), "dq_max"),
        (lambda: RobotConfig(q_min=(-4.71, -2.1, -5.0, -30, -30)), "insertion"),
        (
            lambda: SurfaceConfig(normal=(0.0, 0.0, -2.0)),
            "unit vector.*normalised: \\(0.0, 0.0, -1.0\\)",
        ),
        (lambda: SurfaceConfig(normal=(0.0, 0.0, 1.0)), "toward the camera"),
        (lambda: SurfaceConfig(kind="sphere"), "kind"),
        (lambda: CameraConfig(fx=-1.0), "fx"),
        (lambda: CameraConfig(visibility_rect=(100, 0, 50, 10)), "visibility_rect"),
        (lambda: PathConfig(radius=0.0), "radius"),
        (lambda: PathConfig(kind="polyline"), "polyline"),
        (lambda: OCTConfig(eta=(0.2, 2.0, -0.1)), "eta"),
        (lambda: OCTConfig(range_mm=0.0), "range"),
        (lambda: ContactConfig(kappa=1.5), "kappa"),
        (lambda: PerceptionConfig(psi_convention="quarter"), "psi_convention"),
        (lambda: PerceptionConfig(psi_deg=200.0, psi_convention="half"), "psi_deg"),
        (lambda: TaskConfig(schedule="fast"), "schedule"),
        # more ChArUco squares than the dictionary has markers (was a cv2.error at construction)
        (
            lambda: RenderConfig(board_squares=(30, 30)),
            "need 450 ArUco ids, and DICT_4X4_250 has 250",
        ),
        (
            lambda: VisionConfig(hsv_low=((90, 120, 60), (105, 120, 60))),
            r"hsv_low \(90, 120, 60\) must be <= hsv_high",
        ),
    ],
)
def test_invalid_values_raise(factory, match: str) -> None:
    with pytest.raises(ValueError, match=match) as exc:
        factory()
    assert isinstance(exc.value, ConfigError) and isinstance(exc.value, OctscanError)


def test_unknown_keys_rejected() -> None:
    with pytest.raises(ConfigError, match="unknown RobotConfig keys"):
        from_dict(EnvConfig, {"robot": {"bend_lenght": 18.0}})
    with pytest.raises(ConfigError, match="unknown EnvConfig keys"):
        from_dict(EnvConfig, {"robots": {}})


def test_from_dict_builds_nested_configs() -> None:
    cfg = from_dict(
        EnvConfig,
        {
            "surface": {"kind": "cylinder", "radius": 80.0},
            "robot": {"q_max": [6.28, 2.1, 100, 30, 30]},
        },
    )
    assert cfg.surface.radius == 80.0 and cfg.robot.q_max[2] == 100
    assert dataclasses.replace(cfg) == cfg


def test_configs_are_frozen() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        RobotConfig().bend_length = 3.0  # type: ignore[misc]


def test_unreachable_start_is_rejected() -> None:
    with pytest.raises(UnreachableError, match=r"start pose.*not reached"):
        gym.make("OCTScan-v0", surface={"point": [0.0, 0.0, 300.0]})


def test_start_outside_image_is_rejected() -> None:
    with pytest.raises(ValueError, match=r"cannot be scanned.*(visibility rectangle|not reached)"):
        gym.make("OCTScan-v0", path={"kind": "line", "start_xy": [-80.0, 0.0]})


def test_bad_render_mode() -> None:
    with pytest.raises(ValueError, match="render_mode"):
        octscan_env.envs.OCTScanEnv(render_mode="human")


def test_default_gate_is_the_papers_in_millimetres() -> None:
    """e_i,t = 7.9 px is the paper's 10 px at its 8.25 px/mm (1.21 mm) at our camera's scale
    along the default path (fx / z of the targets, ~6.3-6.5 px/mm)."""
    import gymnasium as gym

    import octscan_env  # noqa: F401

    u = gym.make("OCTScanBacklashVision-v0").unwrapped
    px_per_mm = (u.cfg.camera.fx / u.task.targets[:, 2]).mean()
    gate_mm = u.cfg.task.e_i_threshold / px_per_mm
    assert abs(gate_mm - 10.0 / 8.25) < 0.1


def test_an_optional_tuple_takes_a_list_as_yaml_and_json_give_it() -> None:
    """``q_noise`` (``tuple | None``): a list from YAML/JSON was refused, and the JSON round trip
    of a config with it set failed."""
    import json

    env = gym.make("OCTScan-v0", config={"perception": {"q_noise": [0.01] * 5}})
    cfg = env.unwrapped.cfg
    assert cfg.perception.q_noise == (0.01,) * 5
    assert from_dict(EnvConfig, json.loads(json.dumps(dataclasses.asdict(cfg)))) == cfg
    assert (
        gym.make("OCTScan-v0", q_noise=[0.02] * 5).unwrapped.cfg.perception.q_noise == (0.02,) * 5
    )
    with pytest.raises(ConfigError, match=r"q_noise must have 5 elements, got 4.*\(or None\)$"):
        gym.make("OCTScan-v0", q_noise=[0.01] * 4)


def test_model_error_ranges_are_checked_at_construction() -> None:
    """A backlash model-error range whose corner gives an invalid true robot is refused by
    gym.make (single and batched), not at the reset that draws it; the ideal robot, which
    would ignore it, refuses it."""
    bad = {"backlash": {"probe_length_scale": [0.97, 10.0]}}  # a 25 mm probe up to 250 mm
    with pytest.raises(ConfigError, match=r"probe_length_scale=10\.0.*probe_length must be in"):
        gym.make("OCTScanBacklash-v0", config=bad)
    with pytest.raises(ConfigError, match="narrow those BacklashConfig ranges"):
        gym.make_vec("OCTScanBacklash-v0", 2, vectorization_mode="vector_entry_point", config=bad)
    with pytest.raises(ConfigError, match="ideal robot has no tendon play"):
        gym.make("OCTScan-v0", config=bad)  # it would ignore it
    ok = {"backlash": {"probe_length_scale": [0.97, 7.9]}}  # up to 197.5 mm: inside the range
    gym.make("OCTScanBacklash-v0", config=ok).reset(seed=0)
