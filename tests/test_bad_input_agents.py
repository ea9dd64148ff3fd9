"""Bad agent files and bad arguments of the policy APIs give clear errors (bad-input probe).

The bad agent files are shipped agents (``agents/models``) with an edited ``metadata.json``.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import octscan_env
from agents.agent_file import (
    METADATA,
    AgentFileError,
    AgentMismatchError,
    build_policy,
    load_agent,
    read_metadata,
)
from agents.registry import resolve_model
from agents.space_json import MAX_SPACE_SIZE, space_from_json
from octscan_env.errors import ConfigError, ObservationError

SHIPPED = "pure_sac_backlash"  # a plain SAC agent: no base policy to build


def edited(tmp_path: Path, name: str = SHIPPED, drop: tuple[str, ...] = (), **changes: Any) -> Path:
    """A copy of shipped agent ``name`` with ``changes`` set (``drop``: removed) in its metadata."""
    src = resolve_model(name)
    with zipfile.ZipFile(src) as zf:
        content = {n: zf.read(n) for n in zf.namelist()}
    meta = json.loads(content[METADATA])
    meta.update(changes)
    for key in drop:
        meta.pop(key, None)
    content[METADATA] = json.dumps(meta).encode()
    dst = tmp_path / f"bad_{len(list(tmp_path.iterdir()))}.agent.zip"
    with zipfile.ZipFile(dst, "w") as zf:
        for n, data in content.items():
            zf.writestr(n, data)
    return dst


def shipped_meta(name: str = SHIPPED) -> dict[str, Any]:
    with zipfile.ZipFile(resolve_model(name)) as zf:
        return json.loads(zf.read(METADATA))


def cli_error(args: list[str]) -> str:
    """The one-line error of ``octscan ARGS`` (never the "unexpected ... report it" kind)."""
    from agents.cli import main

    with pytest.raises(SystemExit) as exc:
        main(args)
    msg = str(exc.value.code)
    assert "unexpected" not in msg and "report" not in msg, msg
    return msg


# ----------------------------------------------------------------------------- 1. env_id
@pytest.mark.parametrize("env_id", ["Foo-v0", "CartPole-v1", ""])
def test_an_agent_file_of_a_non_octscan_env_id_is_refused_on_read(
    tmp_path: Path, env_id: str
) -> None:
    path = edited(tmp_path, env_id=env_id)
    with pytest.raises(AgentFileError, match="is not an octscan id") as exc:
        read_metadata(path)
    assert str(path) in str(exc.value)
    assert all(i in str(exc.value) for i in octscan_env.ENV_IDS)  # the ids it could be


def test_the_cli_refuses_an_agent_of_a_non_octscan_env_id(tmp_path: Path) -> None:
    for env_id in ("Foo-v0", "CartPole-v1"):
        path = edited(tmp_path, env_id=env_id)
        msg = cli_error(["evaluate", "--episodes", "1", "--policy", str(path)])
        assert f"env_id {env_id!r} is not an octscan id" in msg
        msg = cli_error(
            ["evaluate", "--episodes", "1", "--policy", str(path), "--env", "OCTScan-v0"]
        )
        assert "is not an octscan id" in msg


def test_load_policy_on_a_non_octscan_env_is_refused() -> None:
    from agents.residual import ResidualWrapper, load_policy

    env = gym.make("CartPole-v1")
    with pytest.raises(AgentMismatchError, match=r"needs an OCTScan env .*CartPoleEnv"):
        load_policy(SHIPPED, env, force=True)
    with pytest.raises(ConfigError, match="ResidualWrapper needs an OCTScan env"):
        ResidualWrapper(env)


# ----------------------------------------------------------------------------- 2. net_arch
@pytest.mark.parametrize(
    "net_arch",
    [
        [-5],
        [0],
        "abc",
        5,
        [128, "x"],
        [True],
        [1.5],
        {"pi": [64]},  # sac needs qf too
        {"pi": [64], "qf": [-1]},
        {"pi": [64], "qf": [64], "vf": [64]},
        {"pi": "abc", "qf": [64]},
    ],
)
def test_a_bad_net_arch_is_refused_on_read(tmp_path: Path, net_arch: Any) -> None:
    kwargs = {**shipped_meta()["policy_kwargs"], "net_arch": net_arch}
    path = edited(tmp_path, policy_kwargs=kwargs)
    with pytest.raises(AgentFileError, match=r"policy_kwargs\.net_arch") as exc:
        read_metadata(path)
    assert str(path) in str(exc.value)


def test_the_cli_refuses_a_bad_net_arch(tmp_path: Path) -> None:
    for arch in ([-5], "abc"):
        path = edited(tmp_path, policy_kwargs={"net_arch": arch, "use_sde": False})
        msg = cli_error(["evaluate", "--episodes", "1", "--policy", str(path)])
        assert "net_arch must be a list of layer widths" in msg


def test_a_good_dict_net_arch_passes_the_metadata_check(tmp_path: Path) -> None:
    sac = edited(tmp_path, policy_kwargs={"net_arch": {"pi": [16], "qf": [16, 16]}})
    assert read_metadata(sac)["policy_kwargs"]["net_arch"] == {"pi": [16], "qf": [16, 16]}
    ppo = shipped_meta("dagger_backlash")  # a bc agent of a ppo policy: pi / vf, either may lack
    assert ppo["policy_algo"] == "ppo"
    path = edited(tmp_path, "dagger_backlash", policy_kwargs={"net_arch": {"pi": [16]}})
    read_metadata(path)
    path = edited(tmp_path, "dagger_backlash", policy_kwargs={"net_arch": {"qf": [16]}})
    with pytest.raises(AgentFileError, match=r"unexpected keys \['qf'\]"):
        read_metadata(path)
    with pytest.raises(AgentFileError, match="tensor"):  # other widths: the weights do not fit
        load_agent(sac)


@pytest.mark.parametrize("net_arch", [[-5], "abc"])
def test_build_policy_turns_sb3_asserts_and_torch_errors_into_agent_file_errors(
    net_arch: Any,
) -> None:
    meta = {**shipped_meta(), "policy_kwargs": {"net_arch": net_arch}}  # past _check_metadata
    with pytest.raises(AgentFileError, match="cannot build MultiInputPolicy"):
        build_policy(meta)


# ----------------------------------------------------------------------------- 3. huge spaces
def _box(shape: list[int]) -> dict[str, Any]:
    return {"type": "Box", "shape": shape, "dtype": "float32", "low": -1.0, "high": 1.0}


@pytest.mark.parametrize(
    "space",
    [
        _box([1099511627776]),
        _box([2**20, 2**20]),
        _box([MAX_SPACE_SIZE + 1]),
        {"type": "Dict", "spaces": [[f"k{i}", _box([MAX_SPACE_SIZE // 2])] for i in range(3)]},
    ],
)
def test_a_huge_space_is_refused_before_any_allocation(tmp_path: Path, space: Any) -> None:
    with pytest.raises(AgentFileError, match="too large"):
        space_from_json(space, "observation_space")
    path = edited(tmp_path, observation_space=space)
    with pytest.raises(
        AgentFileError, match=r"observation_space\S* in the metadata is too large"
    ) as e:
        load_agent(path)
    assert str(path) in str(e.value)


def test_the_cli_refuses_a_huge_observation_space(tmp_path: Path) -> None:
    path = edited(tmp_path, observation_space=_box([1099511627776]))
    assert "too large" in cli_error(["evaluate", "--episodes", "1", "--policy", str(path)])


def test_a_negative_shape_and_a_policy_too_big_for_its_file_are_refused(tmp_path: Path) -> None:
    with pytest.raises(AgentFileError, match="negative dimension"):
        space_from_json(_box([-3]))
    # a space within the bound, but the first layer alone outgrows any weights member
    path = edited(tmp_path, observation_space=_box([MAX_SPACE_SIZE]))
    with pytest.raises(AgentFileError, match=r"parameters, more than a policy\.safetensors"):
        load_agent(path)


def test_the_shipped_agents_spaces_are_far_below_the_bound() -> None:
    from agents.registry import list_models

    for m in list_models():
        meta = read_metadata(m["path"])
        space = space_from_json(meta["observation_space"])
        assert gym.spaces.flatdim(space) < MAX_SPACE_SIZE // 1000


# ----------------------------------------------------------------------------- 4. from_dict
def test_a_config_with_missing_required_fields_is_a_config_error() -> None:
    from octscan_env.config import from_dict
    from octscan_env.config.sensing import Occluder

    with pytest.raises(ConfigError, match=r"Occluder needs the keys \['center', 'radius', 'start'"):
        gym.make("OCTScanVision-v0", vision={"occluders": [{}]})
    with pytest.raises(ConfigError, match=r"Occluder needs the keys \['start', 'frames'\]"):
        from_dict(Occluder, {"center": [1.0, 2.0], "radius": 3.0})
    with pytest.raises(ConfigError, match="Occluder needs the keys"):
        from_dict(Occluder, None)
    occ = from_dict(Occluder, {"center": [1.0, 2.0], "radius": 3.0, "start": 0, "frames": 2})
    assert occ.center == (1.0, 2.0)


# ----------------------------------------------------------------------------- 5. policy APIs
@pytest.fixture(scope="module")
def backlash_env_obs() -> tuple[gym.Env, dict[str, np.ndarray]]:
    env = gym.make("OCTScanBacklash-v0")
    obs, _ = env.reset(seed=0)
    return env, obs


@pytest.mark.parametrize(
    "bad", [None, [1, 2], np.zeros(50), {}, "obs", {"q": np.zeros(5)}], ids=repr
)
def test_the_filtered_servo_refuses_bad_observations(
    backlash_env_obs: tuple[gym.Env, dict[str, np.ndarray]], bad: Any
) -> None:
    from baselines.image_filter import FilteredServo
    from baselines.servo import QPVisualServo

    env, obs = backlash_env_obs
    pol = FilteredServo(QPVisualServo.from_env(env))
    with pytest.raises(ObservationError):
        pol.predict(bad)
    a, _ = pol.predict(obs)
    assert a.shape == (5,) and np.all(np.isfinite(a))


def test_the_filtered_servo_refuses_a_batch_and_a_nan_without_spoiling_its_state(
    backlash_env_obs: tuple[gym.Env, dict[str, np.ndarray]],
) -> None:
    from baselines.image_filter import FilteredServo
    from baselines.servo import QPVisualServo

    env, obs = backlash_env_obs
    pol = FilteredServo(QPVisualServo.from_env(env))
    ref, _ = FilteredServo(QPVisualServo.from_env(env)).predict(obs)
    with pytest.raises(ObservationError, match="single"):
        pol.predict({k: np.stack([v, v]) for k, v in obs.items()})
    with pytest.raises(ObservationError, match="probe_px"):
        pol.predict({**obs, "probe_px": np.array([np.nan, 1.0])})
    a, _ = pol.predict(obs)
    np.testing.assert_array_equal(a, ref)  # as on a fresh start: the NaN never entered it


def test_the_random_policy_ignores_its_observation() -> None:
    from baselines.rollout import RandomPolicy

    space = gym.spaces.Box(-1.0, 1.0, (5,), dtype=np.float32)
    for obs in ({}, None, [1, 2], np.zeros(50), {"q": np.zeros(5)}, {"q": 3.0}):
        a, _ = RandomPolicy(space, seed=0).predict(obs)
        assert a.shape == (5,) and space.contains(a)
    a, _ = RandomPolicy(space, seed=0).predict({"q": np.zeros((3, 5))})  # a vector env's batch
    assert a.shape == (3, 5)


@pytest.mark.parametrize("max_steps", [0, -1, 1.5, "3", True])
def test_run_episode_refuses_a_bad_max_steps(
    backlash_env_obs: tuple[gym.Env, dict[str, np.ndarray]], max_steps: Any
) -> None:
    from baselines.rollout import ZeroPolicy, run_episode

    env, _ = backlash_env_obs
    with pytest.raises(ConfigError, match="max_steps"):
        run_episode(env, ZeroPolicy(), seed=0, max_steps=max_steps)


def test_run_episode_runs_max_steps(
    backlash_env_obs: tuple[gym.Env, dict[str, np.ndarray]],
) -> None:
    from baselines.rollout import ZeroPolicy, run_episode

    env, _ = backlash_env_obs
    assert run_episode(env, ZeroPolicy(), seed=0, max_steps=1).steps == 1
    assert run_episode(env, ZeroPolicy(), seed=0, max_steps=np.int64(3)).steps == 3


def test_benchmark_tasks_may_be_one_name_and_nothing_else() -> None:
    from agents.benchmark import get_tasks, run_benchmark

    assert [t.name for t in get_tasks("ideal")] == ["ideal"]
    assert [t.name for t in get_tasks(("backlash", "ideal"))] == ["ideal", "backlash"]
    for bad in (3, [1], ["ideal", None]):
        with pytest.raises(ValueError, match="tasks must be a task name or a list"):
            get_tasks(bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"unknown tasks \['nope'\]"):
        get_tasks("nope")
    res = run_benchmark("qp", "ideal", 1, progress=False)
    assert [t["task"] for t in res["tasks"]] == ["ideal"] and res["tasks"][0]["status"] == "ok"


@pytest.mark.parametrize("flat", ["no", 0, 1, None, "true"])
def test_flat_features_must_be_a_bool(tmp_path: Path, flat: Any) -> None:
    path = edited(tmp_path, "residual_sac_backlash", flat_features=flat)
    with pytest.raises(AgentFileError, match=r"flat_features'\] must be true or false"):
        read_metadata(path)


def test_load_policy_refuses_a_non_bool_flat_features_of_any_metadata(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import agents.agent_file
    from agents.residual import load_policy

    model, meta = load_agent(resolve_model("residual_sac_backlash"))
    # as an SB3 zip's sidecar metadata, which the agent-file check does not see
    monkeypatch.setattr(
        agents.agent_file, "load_agent", lambda p: (model, {**meta, "flat_features": "no"})
    )
    with pytest.raises(AgentFileError, match="flat_features must be true or false, got 'no'"):
        load_policy("residual_sac_backlash", gym.make("OCTScanBacklash-v0"))
