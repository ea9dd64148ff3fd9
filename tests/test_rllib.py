"""RLlib engine: env seeding and flattening, MLP export vs RLlib's actions, 2-env-runner runs."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ray.rllib")
torch = pytest.importorskip("torch")

from agents.agent_file import (  # noqa: E402
    METADATA,
    WEIGHTS,
    AgentFileError,
    load_agent,
    read_metadata,
    save_mlp_agent,
)
from agents.cli import main  # noqa: E402
from agents.config import load_train_config  # noqa: E402
from agents.mlp_policy import MlpAgent, flatten_features  # noqa: E402
from agents.residual import load_policy  # noqa: E402
from agents.rllib_engine import (  # noqa: E402
    hidden_layers,
    make_env,
    ppo_config,
    ppo_training_kwargs,
    sample_observations,
    train_rllib,
)
from agents.rllib_export import (  # noqa: E402
    export_gap,
    export_module,
    linear_chain,
    rllib_actions,
)
from agents.train import TRAIN_SEEDS, SeedRangeWrapper, make_wrapped_env  # noqa: E402
from octscan_env.errors import ConfigError  # noqa: E402

ENV_ID = "OCTScanBacklash-v0"
TINY = """\
policy_kwargs:
  net_arch: [16, 16]
algo_kwargs:
  n_steps: 500
  batch_size: 250
  n_epochs: 2
"""


@pytest.fixture(scope="module")
def tiny_yaml(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("rllib") / "tiny.yaml"
    p.write_text(TINY)
    return p


@pytest.fixture(scope="module")
def random_module(tiny_yaml: Path):
    """An untrained default PPO RLModule (random weights: non-trivial actions), built without Ray."""
    cfg = load_train_config(tiny_yaml, "ppo")
    env = make_env(ENV_ID, cfg, 0)
    module = ppo_config(ENV_ID, cfg, 0, 0).get_rl_module_spec(env=env).build()
    env.close()
    return module, cfg


def test_env_runner_env_flattens_in_key_order_on_training_seeds(tiny_yaml: Path) -> None:
    cfg = load_train_config(tiny_yaml, "ppo")
    flat_env = make_env(ENV_ID, cfg, seed=7)
    dict_env = SeedRangeWrapper(make_wrapped_env(ENV_ID, cfg), *TRAIN_SEEDS, seed=7)
    keys = list(dict_env.observation_space.spaces)
    for reset_seed in (123_456, None, None):  # RLlib seeds the first reset with its own number
        x, info = flat_env.reset(seed=reset_seed)
        d, info_d = dict_env.reset(seed=reset_seed)
        assert TRAIN_SEEDS[0] <= info["env_seed"] < TRAIN_SEEDS[1]
        assert info["env_seed"] == info_d["env_seed"]
        np.testing.assert_array_equal(x, flatten_features(d, keys))
    assert flat_env.observation_space.shape == (
        sum(s.shape[0] for s in dict_env.observation_space.values()),
    )


def test_sb3_named_settings_map_to_rllib(tiny_yaml: Path) -> None:
    cfg = load_train_config(tiny_yaml, "ppo")
    kw = ppo_training_kwargs(cfg, num_env_runners=2)
    assert kw["train_batch_size_per_learner"] == 1000  # n_steps per runner x runners
    assert kw["minibatch_size"] == 250 and kw["num_epochs"] == 2 and kw["gamma"] == 0.98
    assert hidden_layers(cfg) == [16, 16]
    bad = tiny_yaml.with_name("bad.yaml")
    bad.write_text(TINY + "  use_sde: true\n")
    with pytest.raises(ConfigError, match="use_sde"):
        ppo_training_kwargs(load_train_config(bad, "ppo"), 2)


def test_flat_features_refused_before_ray_starts(tiny_yaml: Path, tmp_path: Path) -> None:
    """The SB3 engine's flat_features is refused with what to do, before Ray is started."""
    import ray

    flat = tiny_yaml.with_name("flat.yaml")
    flat.write_text("flat_features: true\n" + tiny_yaml.read_text())
    with pytest.raises(ConfigError, match="remove it from the config"):
        train_rllib(config_path=flat, out_dir=tmp_path, timesteps=100)
    assert not ray.is_initialized()


def test_exported_mlp_matches_rllib_actions(random_module) -> None:
    module, cfg = random_module
    obs = sample_observations(ENV_ID, cfg, 100, seed=1)
    keys = list(obs[0])
    x = np.stack([flatten_features(o, keys) for o in obs])  # (100, 50)
    ref = rllib_actions(module, x)  # (100, 5)
    assert ref.shape == (100, 5) and float(ref.std()) > 1e-2  # a non-trivial comparison
    env = make_wrapped_env(ENV_ID, cfg)
    net, mlp = export_module(module, 5)
    agent = MlpAgent(net, keys, env.observation_space, env.action_space, mlp["output"])
    assert mlp["sizes"] == [50, 16, 16, 5] and mlp["activations"] == ["tanh", "tanh"]
    assert export_gap(module, agent, obs) <= 1e-5
    # the mean rows only: the log-std rows of the pi head are dropped
    with torch.no_grad():
        module.pi.net.mlp[0].bias[5:].add_(3.0)
    assert export_gap(module, agent, obs) <= 1e-5


def test_only_linear_activation_chains_export() -> None:
    nn = torch.nn
    linears, acts = linear_chain([nn.Sequential(nn.Linear(3, 4), nn.ReLU()), [nn.Linear(4, 2)]])
    assert len(linears) == 2 and acts == ["relu"]
    for bad in ([nn.Linear(3, 4), nn.Linear(4, 2)], [nn.Linear(3, 4), nn.LayerNorm(4)], []):
        with pytest.raises(AgentFileError, match="cannot export"):
            linear_chain([bad])


def test_mlp_archive_round_trip_and_validation(random_module, tmp_path: Path) -> None:
    module, cfg = random_module
    env = make_wrapped_env(ENV_ID, cfg)
    net, mlp = export_module(module, 5)
    meta = {"algo": "ppo", "env_id": ENV_ID, "residual": True, "scale": cfg.scale}
    path = save_mlp_agent(net, mlp, env.observation_space, env.action_space, tmp_path / "a", meta)
    assert path.name == "a.agent.zip" and read_metadata(path)["policy_format"] == "mlp"
    pol = load_policy(path, env)
    obs = sample_observations(ENV_ID, cfg, 20, seed=2)
    x = np.stack([flatten_features(o, pol.model.feature_keys) for o in obs])
    np.testing.assert_allclose(pol.model.actions(x), rllib_actions(module, x), atol=1e-5)
    good = json.loads(zipfile.ZipFile(path).read(METADATA))
    weights = zipfile.ZipFile(path).read(WEIGHTS)
    cases = [
        ({**good, "mlp": {**mlp, "activations": ["tanh"]}}, "per hidden layer"),
        ({**good, "mlp": {**mlp, "sizes": [50, 10**5, 5]}}, "sum to"),
        ({**good, "mlp": {**mlp, "output": "exp"}}, "output"),
        ({**good, "policy_format": "onnx"}, "policy_format"),
        ({**good, "feature_keys": good["feature_keys"][::-1]}, "feature_keys"),
    ]
    for i, (m, match) in enumerate(cases):
        bad = tmp_path / f"bad{i}.agent.zip"
        with zipfile.ZipFile(bad, "w") as zf:
            zf.writestr(METADATA, json.dumps(m))
            zf.writestr(WEIGHTS, weights)
        with pytest.raises(AgentFileError, match=match):
            load_agent(bad)


def _check_run(agent_zip: Path, runners: int, timesteps: int) -> dict:
    meta = read_metadata(agent_zip)
    side = json.loads(
        agent_zip.with_name(agent_zip.name.replace(".agent.zip", ".json")).read_text()
    )
    for m in (meta, side):
        assert m["engine"] == "rllib" and m["algo"] == "ppo" and m["env_id"] == ENV_ID
        assert m["num_env_runners"] == runners and m["timesteps"] >= timesteps
        assert m["wall_time_s"] > 0 and m["command"] and m["train_seeds"] == list(TRAIN_SEEDS)
        assert m["export_check"]["observations"] == 100
        assert m["export_check"]["max_abs_action_diff"] <= 1e-5
    assert meta["policy_format"] == "mlp" and meta["mlp"]["sizes"] == [50, 16, 16, 5]
    return meta


def test_train_rllib_two_env_runners(tiny_yaml: Path, tmp_path: Path) -> None:
    import ray

    path = train_rllib(
        env_id=ENV_ID,
        timesteps=2000,
        num_env_runners=2,
        config_path=tiny_yaml,
        out_dir=tmp_path,
        seed=3,
    )
    assert not ray.is_initialized()  # the Ray this call started is shut down
    assert path == tmp_path / "residual_ppo_rllib_octscanbacklash.agent.zip"
    meta = _check_run(path, runners=2, timesteps=2000)
    assert meta["call"]["ray_address"] is None and len(meta["curve"]) >= 1


def test_cli_train_rllib_then_evaluate(tiny_yaml: Path, tmp_path: Path, capsys) -> None:
    import ray

    out = tmp_path / "runs"
    argv = ["train", "--engine", "rllib", "--algo", "ppo", "--num-env-runners", "2"]
    argv += ["--timesteps", "2000", "--config", str(tiny_yaml), "--out", str(out), "--seed", "4"]
    assert main(argv) == 0
    assert not ray.is_initialized()
    path = out / "residual_ppo_rllib_octscanbacklash.agent.zip"
    assert f"saved {path}" in capsys.readouterr().out
    _check_run(path, runners=2, timesteps=2000)
    res = tmp_path / "eval.json"
    argv = ["evaluate", "--policy", str(path), "--env", ENV_ID, "--episodes", "1"]
    assert main([*argv, "--seed", "10000", "--json", str(res)]) == 0
    ev = json.loads(res.read_text())
    assert ev["metrics"]["steps"]["avg"] > 0 and np.isfinite(ev["metrics"]["image_px"]["avg"])
    with pytest.raises(SystemExit, match="--algo ppo"):
        main(["train", "--engine", "rllib", "--algo", "sac", "--out", str(out)])
