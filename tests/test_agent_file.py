"""Pickle-free agent archives, refusal of pickled zips, the model registry and its CLI."""

from __future__ import annotations

import builtins
import json
import pickle
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import octscan_env  # noqa: F401  (registers the env ids)
from agents.agent_file import (
    METADATA,
    WEIGHTS,
    AgentError,
    AgentFileError,
    AgentMismatchError,
    PickleRefusedError,
    load_agent,
    read_metadata,
    save_agent,
)
from agents.cli import main
from agents.registry import UnknownModelError, list_models, resolve_model
from agents.residual import ResidualPolicy, ResidualWrapper, load_policy
from octscan_env.errors import OctscanError

pytest.importorskip("stable_baselines3")
pytest.importorskip("safetensors")

ENV_ID = "OCTScanBacklash-v0"
META = {"env_id": ENV_ID, "residual": True, "scale": 0.4, "command": "pytest"}
SHIPPED = {
    "dagger_backlash",
    "pure_sac_backlash",
    "residual_sac_backlash",
    "residual_sac_backlash_100k",
    "residual_sac_backlash_filter",
    "residual_sac_backlash_full",
    "residual_sac_backlash_play",
    "residual_sac_backlash_random",
    "residual_sac_backlash_vision",
    "residual_sac_backlash_vision_qp",
}


def tiny_model(algo: str, residual: bool = True) -> Any:
    """An untrained SB3 model with small nets on the residual wrapper (random weights suffice)."""
    from agents.residual import algo_class

    env = ResidualWrapper(gym.make(ENV_ID), residual=residual)
    extra: dict[str, Any] = {"buffer_size": 100} if algo != "ppo" else {"n_steps": 64}
    kwargs: dict[str, Any] = {"net_arch": [16, 16]}
    if algo == "ppo":
        kwargs["log_std_init"] = -1.0
    return algo_class(algo)("MultiInputPolicy", env, policy_kwargs=kwargs, seed=0, **extra)


def rewrite(src: Path, dst: Path, **members: bytes | None) -> Path:
    """Copy an archive, replacing (bytes), adding, or dropping (``None``) members."""
    with zipfile.ZipFile(src) as zf:
        content = {n: zf.read(n) for n in zf.namelist()}
    content.update(members)
    with zipfile.ZipFile(dst, "w") as zf:
        for name, data in content.items():
            if data is not None:
                zf.writestr(name, data)
    return dst


@pytest.fixture(scope="module")
def sac_file(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, Path]:
    model = tiny_model("sac")
    return model, save_agent(model, tmp_path_factory.mktemp("agent") / "tiny", META)


# ----------------------------------------------------------------------------- round trip
@pytest.mark.parametrize("algo", ["sac", "td3", "ppo"])
def test_round_trip_gives_identical_actions(tmp_path: Path, algo: str) -> None:
    model = tiny_model(algo)
    path = save_agent(model, tmp_path / "m.zip", META)
    assert path.name == "m.agent.zip"
    policy, meta = load_agent(path, env=model.get_env())
    assert meta["algo"] == algo and meta["policy_class"] == "MultiInputPolicy"
    assert meta["feature_keys"] == sorted(model.observation_space.spaces)
    assert meta["training_command"] == "pytest" and meta["env_id"] == ENV_ID
    space = model.observation_space
    space.seed(1)
    for _ in range(50):
        obs = space.sample()
        a, _ = model.predict(obs, deterministic=True)
        b, _ = policy.predict(obs, deterministic=True)
        np.testing.assert_array_equal(a, b)
    with zipfile.ZipFile(path) as zf:
        assert sorted(zf.namelist()) == [METADATA, WEIGHTS]


def test_load_policy_matches_the_sb3_model_on_the_raw_env(sac_file: tuple[Any, Path]) -> None:
    model, path = sac_file
    raw_a, raw_b = gym.make(ENV_ID), gym.make(ENV_ID)
    ref = ResidualPolicy(model, raw_a, scale=0.4, residual=True)
    pol = load_policy(path, raw_b)
    obs_a, _ = raw_a.reset(seed=10_001)
    obs_b, _ = raw_b.reset(seed=10_001)
    for _ in range(20):
        dq_a, _ = ref.predict(obs_a)
        dq_b, _ = pol.predict(obs_b)
        np.testing.assert_array_equal(dq_a, dq_b)
        obs_a, *_ = raw_a.step(dq_a)
        obs_b, *_ = raw_b.step(dq_b)


def test_layout_mismatch_is_refused(sac_file: tuple[Any, Path]) -> None:
    _, path = sac_file
    with pytest.raises(AgentMismatchError, match="observation_space"):
        load_agent(path, env=ResidualWrapper(gym.make(ENV_ID), residual=False))
    other = gym.make(ENV_ID, config={"task": {"preview": 2}})
    with pytest.raises(AgentMismatchError, match="differ from the features"):
        load_policy(path, other)


# ----------------------------------------------------------------------------- malformed archives
def _meta(path: Path) -> dict[str, Any]:
    with zipfile.ZipFile(path) as zf:
        return json.loads(zf.read(METADATA))


def test_malformed_archives_raise_clear_errors(sac_file: tuple[Any, Path], tmp_path: Path) -> None:
    from safetensors.torch import load as st_load
    from safetensors.torch import save as st_save

    _, good = sac_file
    with zipfile.ZipFile(good) as zf:
        state = st_load(zf.read(WEIGHTS))
    key = next(iter(state))
    bad_shape = dict(state, **{key: state[key][:-1]})
    dropped = {k: v for k, v in state.items() if k != key}
    meta = _meta(good)
    cases: list[tuple[dict[str, bytes | None], str]] = [
        ({WEIGHTS: None}, "missing"),
        ({"extra.txt": b"hi"}, "unexpected"),
        ({METADATA: b"{not json"}, "not valid UTF-8 JSON"),
        ({METADATA: json.dumps([1, 2]).encode()}, "JSON object"),
        ({METADATA: json.dumps({**meta, "format_version": 99}).encode()}, "v1"),
        ({METADATA: json.dumps({**meta, "scale": -1}).encode()}, "scale"),
        ({METADATA: json.dumps({**meta, "algo": "a2c"}).encode()}, "algo"),
        (
            {METADATA: json.dumps({k: v for k, v in meta.items() if k != "env_id"}).encode()},
            "env_id",
        ),
        (
            {
                METADATA: json.dumps(
                    {**meta, "policy_kwargs": {"activation_fn": "os.system"}}
                ).encode()
            },
            "activation_fn",
        ),
        ({METADATA: json.dumps({**meta, "policy_class": "Evil"}).encode()}, "policy_class"),
        (
            {METADATA: json.dumps({**meta, "policy_kwargs": {"net_arch": [10**6] * 3}}).encode()},
            "sum to",
        ),
        ({WEIGHTS: st_save(bad_shape)}, f"tensor {key!r}"),
        ({WEIGHTS: st_save(dropped)}, "tensor names differ"),
        ({WEIGHTS: b"\x00" * 16}, "safetensors"),
    ]
    for i, (members, match) in enumerate(cases):
        with pytest.raises(AgentFileError, match=match):
            load_agent(rewrite(good, tmp_path / f"bad{i}.agent.zip", **members))
    (tmp_path / "empty.agent.zip").write_bytes(b"")
    with pytest.raises(AgentFileError, match="not a zip"):
        load_agent(tmp_path / "empty.agent.zip")
    with pytest.raises(FileNotFoundError):
        load_agent(tmp_path / "none.agent.zip")
    assert issubclass(AgentFileError, OctscanError)
    assert issubclass(AgentFileError, ValueError)


# ----------------------------------------------------------------------------- pickle payloads
class _Evil:
    """Unpickling this creates ``marker`` (stands in for arbitrary code)."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self) -> tuple[Any, tuple[str, str]]:
        return (builtins.open, (self.marker, "w"))


def test_pickle_payloads_never_run(sac_file: tuple[Any, Path], tmp_path: Path) -> None:
    probe = tmp_path / "probe"
    pickle.loads(pickle.dumps(_Evil(probe)))  # the payload is live: unpickling runs it
    assert probe.exists()
    marker = tmp_path / "PWNED"
    payload = pickle.dumps(_Evil(marker))
    _, good = sac_file
    archives = {
        "weights": rewrite(good, tmp_path / "a.agent.zip", **{WEIGHTS: payload}),
        "extra data": rewrite(good, tmp_path / "b.agent.zip", data=payload),
        "policy.pt": rewrite(
            good, tmp_path / "c.agent.zip", **{WEIGHTS: None, "policy.pt": payload}
        ),
        "metadata": rewrite(good, tmp_path / "d.agent.zip", **{METADATA: payload}),
    }
    sb3_like = tmp_path / "e.zip"
    with zipfile.ZipFile(sb3_like, "w") as zf:
        zf.writestr("data", payload)
        zf.writestr("policy.pth", payload)
    env = gym.make(ENV_ID)
    for what, path in archives.items():
        with pytest.raises(AgentFileError):
            load_agent(path)
        with pytest.raises(AgentFileError):
            load_policy(path, env)
        assert not marker.exists(), what
    with pytest.raises(PickleRefusedError, match="--trust-pickle"):
        load_policy(sb3_like, env)
    assert not marker.exists()


# ----------------------------------------------------------------------------- plain SB3 zips
def test_plain_sb3_zip_needs_trust(tmp_path: Path) -> None:
    model = tiny_model("sac")
    bare = tmp_path / "bare.zip"
    model.save(str(bare))
    env = gym.make(ENV_ID)
    with pytest.raises(PickleRefusedError, match="--trust-pickle"):
        load_policy(bare, env)
    with pytest.warns(UserWarning) as rec:
        pol = load_policy(bare, env, trust_pickle=True)
    messages = " ".join(str(w.message) for w in rec)
    assert "arbitrary code" in messages and "no metadata bare.json" in messages
    assert pol.residual is True and pol.scale == 0.5  # inferred / the training default
    side = tmp_path / "side.zip"
    model.save(str(side))
    side.with_suffix(".json").write_text(
        json.dumps({"algo": "sac", "scale": 0.2, "residual": True})
    )
    with pytest.warns(UserWarning, match="pickle"):
        assert load_policy(side, env, trust_pickle=True).scale == 0.2
    with pytest.raises(SystemExit, match="--trust-pickle"):
        main(["evaluate", "--policy", str(bare), "--env", ENV_ID, "--episodes", "1"])


def test_trusted_loading_is_caught_by_the_no_pickle_guard(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The guard of the next test really intercepts SB3's loading path."""
    path = tmp_path / "m.zip"
    tiny_model("td3").save(str(path))
    _forbid_pickle(monkeypatch)
    with pytest.raises(AssertionError, match="pickle used"), pytest.warns(UserWarning):
        load_policy(path, gym.make(ENV_ID), trust_pickle=True)


# ----------------------------------------------------------------------------- shipped agents
def _forbid_pickle(monkeypatch: pytest.MonkeyPatch) -> None:
    import cloudpickle
    import torch

    def boom(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("pickle used")

    class Unpickler(pickle.Unpickler):
        """Still a class: modules imported later may subclass it (torch._dynamo does on its first
        import, which building an SB3 policy's optimizer triggers); any instance fails."""

        def __init__(self, *args: Any, **kwargs: Any) -> None:
            boom()

    for mod, names in ((pickle, ("load", "loads")), (cloudpickle, ("load", "loads"))):
        for name in names:
            monkeypatch.setattr(mod, name, boom)
    monkeypatch.setattr(pickle, "Unpickler", Unpickler)
    monkeypatch.setattr(torch, "load", boom)


def test_shipped_agents_load_without_pickle(monkeypatch: pytest.MonkeyPatch) -> None:
    _forbid_pickle(monkeypatch)
    envs: dict[str, gym.Env] = {}
    for m in list_models():
        env = envs.setdefault(m["env_id"], gym.make(m["env_id"]))  # each on its own env id
        pol = load_policy(m["name"], env)
        obs, _ = env.reset(seed=10_000)
        dq, _ = pol.predict(obs)
        assert dq.shape == (5,) and np.all(np.isfinite(dq))
        assert pol.residual is m["residual"]


def test_list_models() -> None:
    models = {m["name"]: m for m in list_models()}
    assert set(models) == SHIPPED
    sac = models["residual_sac_backlash"]
    assert sac["algo"] == "sac" and sac["residual"] is True and sac["env_id"] == ENV_ID
    assert sac["aliases"] == ["residual_sac"] and sac["wall_time_s"] > 0
    assert "octscan train --algo sac" in sac["training_command"]
    assert sac["held_out"]["seeds"][0] >= 10_000 and "image_px_mean" in sac["held_out"]["metrics"]
    meta = read_metadata(sac["path"])
    assert meta["base_policy"] == "play_estimator" and meta["servo_kwargs"]["tip_fusion"] is True
    assert meta["flat_features"] is True and meta["wall_time_s"] <= 900  # the budget
    assert not read_metadata(models["residual_sac_backlash_play"]["path"]).get("flat_features")
    old = read_metadata(models["residual_sac_backlash_filter"]["path"])
    assert old["base_policy"] == "adaptive_inverse_filtered"
    vis = models["residual_sac_backlash_vision"]
    assert vis["env_id"] == "OCTScanBacklashVision-v0" and vis["aliases"] == ["residual_sac_vision"]
    assert "--env OCTScanBacklashVision-v0" in vis["training_command"] and vis["wall_time_s"] > 0
    assert read_metadata(vis["path"])["base_policy"] == "adaptive_inverse"
    assert read_metadata(models["residual_sac_backlash_vision_qp"]["path"])["base_policy"] == "qp"
    rnd = models["residual_sac_backlash_random"]
    assert rnd["aliases"] == ["residual_sac_random"] and rnd["residual"] is True
    assert "residual_sac_small_random.yaml" in rnd["training_command"]
    assert read_metadata(rnd["path"])["env_kwargs"]["scenario"] == "random"
    pure = models["pure_sac_backlash"]
    assert pure["residual"] is False and pure["aliases"] == ["pure_sac"]
    bc = models["dagger_backlash"]
    assert bc["algo"] == "bc" and bc["residual"] is False and bc["aliases"] == ["dagger"]
    assert "octscan bc --dataset" in bc["training_command"]
    for m in models.values():
        assert Path(m["path"]).is_file() and m["size_bytes"] < 2 * 2**20
        assert read_metadata(m["path"])["format"] == "octscan-agent"
    shipped_dir = Path(next(iter(models.values()))["path"]).parent
    assert not [p for p in shipped_dir.glob("*.zip") if not p.name.endswith(".agent.zip")]


def test_resolve_model_from_another_cwd(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    p = resolve_model("residual_sac")
    assert p.is_absolute() and p.name == "residual_sac_backlash.agent.zip" and p.is_file()
    assert resolve_model("dagger_backlash").name == "dagger_backlash.agent.zip"
    with pytest.raises(UnknownModelError, match="residual_sac"):
        resolve_model("no_such_model")
    with pytest.raises(FileNotFoundError):
        resolve_model("missing.agent.zip")
    (tmp_path / "local.agent.zip").write_bytes(b"x")
    assert resolve_model("local.agent.zip") == Path("local.agent.zip")
    assert issubclass(UnknownModelError, OctscanError)
    assert issubclass(AgentError, OctscanError)


# ----------------------------------------------------------------------------- CLI
def test_listing_models_needs_no_torch() -> None:
    import subprocess
    import sys

    code = (
        f"import sys; from agents.registry import list_models; assert len(list_models()) == {len(SHIPPED)}; "
        "assert 'torch' not in sys.modules and 'stable_baselines3' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_cli_models_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "models.json"
    assert main(["models", "--json", str(out)]) == 0
    assert {m["name"] for m in json.loads(out.read_text())} == SHIPPED
    assert "residual_sac" in capsys.readouterr().out


def test_cli_evaluate_by_name(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    argv = ["evaluate", "--policy", "residual_sac", "--episodes", "1", "--seed", "10000"]
    assert main([*argv, "--env", ENV_ID, "--json", "r.json"]) == 0
    res = json.loads((tmp_path / "r.json").read_text())
    assert res["policy"] == "residual_sac" and res["episodes"] == 1
    assert np.isfinite(res["metrics"]["image_px"]["avg"])
    with pytest.raises(SystemExit, match="--force"):
        main([*argv, "--env", "OCTScan-v0"])
    assert main([*argv, "--env", "OCTScan-v0", "--force"]) == 0
    with pytest.raises(SystemExit, match="shipped model"):
        main([*argv[:2], "nonsense_model", "--env", ENV_ID])
