"""The layers, from the source: which package may import what; one composed env for every id."""

from __future__ import annotations

import ast
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import octscan_env
from octscan_env.config import EnvConfig
from octscan_env.envs import PRESETS, ROBOT_MODELS, SENSING_MODES, OCTScanEnv

ROOT = Path(octscan_env.__file__).resolve().parent
# sub-package -> top-level modules it must not import
FORBIDDEN = {
    "config": {"gymnasium", "baselines", "agents", "torch", "stable_baselines3"},
    "sim": {"gymnasium", "baselines", "agents", "torch", "stable_baselines3"},
    "sensors": {"gymnasium", "baselines", "agents", "torch", "stable_baselines3"},
    "perception": {"gymnasium", "baselines", "agents", "torch", "stable_baselines3"},
    "envs": {"baselines", "agents", "torch", "stable_baselines3"},
}
# octscan_env layers may import only the layers listed (besides themselves); errors and the
# qpsolvers import shim belong to no layer
ALLOWED_INTERNAL = {
    "config": {"config", "errors"},
    "sim": {"config", "errors", "qpsolvers_import", "sim"},
    "sensors": {"config", "errors", "sim", "sensors"},
    "perception": {"config", "errors", "qpsolvers_import", "sim", "sensors", "perception"},
}


def _imports(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


@pytest.mark.parametrize("layer", sorted(FORBIDDEN))
def test_layer_imports(layer: str) -> None:
    files = sorted((ROOT / layer).rglob("*.py"))
    assert files, f"no modules in octscan_env/{layer}"
    for f in files:
        for name in _imports(f):
            top = name.split(".")[0]
            assert top not in FORBIDDEN[layer], f"{f.relative_to(ROOT)} imports {name}"
            if top == "octscan_env" and layer in ALLOWED_INTERNAL:
                sub = name.split(".")[1] if "." in name else ""
                assert sub in ALLOWED_INTERNAL[layer], f"{f.relative_to(ROOT)} imports {name}"


def test_presets_are_one_class() -> None:
    types = {type(gym.make(env_id).unwrapped) for env_id in octscan_env.ENV_IDS}
    assert types == {OCTScanEnv}
    assert set(PRESETS) == set(octscan_env.ENV_IDS)


@pytest.mark.parametrize("robot", sorted(ROBOT_MODELS))
@pytest.mark.parametrize("sensing", sorted(SENSING_MODES))
def test_composition_equals_preset(robot: str, sensing: str) -> None:
    """gym.make(any id, robot=, sensing=) gives the preset of that pair, bit for bit."""
    preset = next(i for i, kw in PRESETS.items() if kw == {"robot": robot, "sensing": sensing})
    a = gym.make("OCTScan-v0", robot=robot, sensing=sensing)
    b = gym.make(preset)
    oa, _ = a.reset(seed=7)
    ob, _ = b.reset(seed=7)
    a.action_space.seed(7)
    for _ in range(15):
        act = 0.5 * a.action_space.sample()
        oa, ra, *_ = a.step(act)
        ob, rb, *_ = b.step(act)
        assert ra == rb
    assert oa.keys() == ob.keys()
    assert all(np.array_equal(oa[k], ob[k]) for k in oa)
    assert a.unwrapped.cfg == b.unwrapped.cfg


@pytest.mark.parametrize("env_id", ["OCTScanVision-v0", "OCTScanBacklash-v0"])
def test_config_schedule_is_honoured(env_id: str) -> None:
    """The preset's default schedule (gated) gives way to the config's and to the keyword."""
    assert gym.make(env_id).unwrapped.cfg.task.schedule == "gated"
    env = gym.make(env_id, config={"task": {"schedule": "timed"}})
    assert env.unwrapped.cfg.task.schedule == "timed"
    env = gym.make(env_id, config={"task": {"schedule": "timed"}}, schedule="gated")
    assert env.unwrapped.cfg.task.schedule == "gated"


def test_robot_defaults_yield_to_config() -> None:
    env = gym.make("OCTScanBacklash-v0", config={"perception": {"pixel_noise": 0.5}})
    assert env.unwrapped.cfg.perception.pixel_noise == 0.5
    assert env.unwrapped.cfg.perception.q_noise == (0.005, 0.005, 0.05, 0.12, 0.12)
    assert gym.make("OCTScan-v0").unwrapped.cfg.perception.pixel_noise == 0.0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"robot": "rigid"}, "robot must be one of"),
        ({"sensing": "lidar"}, "sensing must be one of"),
        ({"sensing": "vision", "camera_estimate": "commanded"}, "camera_estimate"),
        ({"colour": "red"}, "unknown keyword"),
        # the id's preset passes robot= and sensing=: a config saying otherwise is a conflict,
        # not silently overridden (nor an invalid value silently dropped)
        ({"config": {"robot_model": "backlash"}}, "conflicts with robot='ideal'"),
        ({"config": {"robot_model": "nope"}}, "conflicts with robot='ideal'"),
        ({"config": {"sensing": "vision"}}, "conflicts with sensing='model'"),
        ({"config": EnvConfig(robot_model="backlash")}, "conflicts with robot='ideal'"),
        ({"robot": "ideal", "config": {"robot_model": "backlash"}}, "conflicts with robot="),
    ],
)
def test_bad_composition(kwargs: dict, match: str) -> None:
    with pytest.raises(octscan_env.ConfigError, match=match):
        gym.make("OCTScan-v0", **kwargs)


def test_a_config_agreeing_with_the_preset_is_accepted() -> None:
    assert (
        gym.make("OCTScan-v0", config={"robot_model": "ideal"}).unwrapped.cfg.robot_model == "ideal"
    )
    env = gym.make("OCTScan-v0", robot="backlash", config={"robot_model": "backlash"})
    assert env.unwrapped.cfg.robot_model == "backlash"
    assert OCTScanEnv(config={"robot_model": "backlash"}).cfg.robot_model == "backlash"


def test_the_servo_imports_qpsolvers_without_jax() -> None:
    """qpsolvers imports jax (~2 s) to probe a jaxopt backend that cannot load without jaxopt;
    ``import_qpsolvers`` skips that, with the same solvers available, and jax still imports."""
    import importlib.util
    import subprocess
    import sys

    if importlib.util.find_spec("jax") is None or importlib.util.find_spec("jaxopt") is not None:
        pytest.skip("needs jax installed without jaxopt (octscan[data])")
    code = (
        "import sys, baselines.servo, qpsolvers\n"
        "print('jax' in sys.modules, sorted(qpsolvers.available_solvers))\n"
        "import jax.numpy\n"
        "print(jax.numpy.zeros(2).shape)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    first, second = out.stdout.splitlines()
    assert first.startswith("False"), out.stdout
    assert {"daqp", "proxqp", "quadprog"} <= set(eval(first.split(" ", 1)[1])), out.stdout
    assert second == "(2,)"
