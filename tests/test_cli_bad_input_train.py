"""Bad input to ``octscan train``, ``bc`` and ``benchmark`` (the bad-input probe's findings): each
is one ``octscan: error:`` line saying what to do, found before any expensive work (no env built,
no Ray started, no training, nothing written); the documented default commands still run."""

from __future__ import annotations

import argparse
import re
import shlex
from pathlib import Path
from typing import Any

import pytest
from cli_helpers import fails, listing

from agents.cli import build_parser, main
from octscan_env.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]


class Reached(BaseException):
    """Raised by a patched stage: the command got past every check to that stage (not an
    ``Exception``: the command line's error handling lets it through)."""


def _fails_cleanly(argv: list[str], d: Path, capsys: pytest.CaptureFixture[str]) -> str:
    before = listing(d)
    line = fails(argv, capsys)
    assert listing(d) == before, "files left behind"
    return line


def _no_envs(monkeypatch: pytest.MonkeyPatch) -> None:
    """Building an env is the first expensive step: every check must come before it."""
    import gymnasium as gym

    def make(*args: Any, **kwargs: Any) -> Any:
        raise Reached("an env was built")

    monkeypatch.setattr(gym, "make", make)


def _capture(
    monkeypatch: pytest.MonkeyPatch, target: Any, name: str, result: Any = Path("saved.zip")
) -> dict[str, Any]:
    """Replace ``target.name`` by a recorder of its arguments (returning ``result``)."""
    seen: dict[str, Any] = {}

    def record(*args: Any, **kwargs: Any) -> Any:
        seen.update(kwargs, args=args)
        return result

    monkeypatch.setattr(target, name, record)
    return seen


# ----------------------------------------------------------------------------- 1: engines
SB3_ONLY = [
    (["--threads", "4"], "--threads"),
    (["--threads", "1"], "--threads"),  # given, even with the default value
    (["--replay-buffer", "b.pkl"], "--replay-buffer"),
    (["--trust-pickle"], "--trust-pickle"),
    (["--no-progress-bar"], "--no-progress-bar"),
    (["--progress-bar"], "--progress-bar"),
]
RLLIB_ONLY = [
    (["--num-env-runners", "3"], "--num-env-runners"),
    (["--num-env-runners", "2"], "--num-env-runners"),
    (["--ray-address", "1.2.3.4:6379"], "--ray-address"),
]


@pytest.mark.parametrize(("extra", "flag"), SB3_ONLY)
def test_rllib_refuses_the_sb3_options(
    extra: list[str], flag: str, work: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["train", "--engine", "rllib", "--algo", "ppo", "--timesteps", "10", *extra]
    line = _fails_cleanly(argv, work, capsys)
    assert f"{flag} is an option of --engine sb3; --engine rllib does not use it" in line


@pytest.mark.parametrize(("extra", "flag"), RLLIB_ONLY)
def test_sb3_refuses_the_rllib_options(
    extra: list[str], flag: str, work: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    line = _fails_cleanly(["train", "--timesteps", "10", *extra], work, capsys)
    assert f"{flag} is an option of --engine rllib; --engine sb3 does not use it" in line


@pytest.fixture
def no_ray(monkeypatch: pytest.MonkeyPatch) -> None:
    """``start_ray`` raises :class:`Reached`: a run gets no further than every check."""
    pytest.importorskip("ray.rllib")
    import agents.rllib_engine as engine

    def start_ray(*args: Any, **kwargs: Any) -> bool:
        raise Reached("start_ray: every check passed")

    monkeypatch.setattr(engine, "start_ray", start_ray)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--out", "afile"], "--out afile: exists and is not a directory"),
        (["--out", "afile/runs"], "--out afile/runs: afile is not a directory"),
        (["--n-envs", "100000"], "--n-envs 100000: at most 1024 envs per env runner"),
        (["--seed", "9000"], "--seed 9000: training seeds must be in [0, 9000)"),
        (["--config", "missing.yaml"], "--config missing.yaml: no such file"),
        (["--config", "neg.yaml"], "policy_kwargs.net_arch must be a list of layer widths"),
        (["--config", "env.yaml"], "--config env.yaml"),
        (["--algo", "sac"], "--engine rllib trains ['ppo']; pass --algo ppo"),
        (["--resume", "x.zip"], "--resume is not supported with --engine rllib"),
    ],
)
def test_rllib_runs_the_same_preflight(
    extra: list[str],
    message: str,
    work: Path,
    no_ray: None,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    (work / "afile").write_text("x")
    (work / "neg.yaml").write_text("policy_kwargs: {net_arch: [-5]}\n")
    (work / "env.yaml").write_text("env_kwargs: {psi_deg: .nan}\n")
    _no_envs(monkeypatch)
    argv = ["train", "--engine", "rllib", "--algo", "ppo", "--timesteps", "10", *extra]
    assert message in _fails_cleanly(argv, work, capsys)


def test_rllib_defaults_reach_ray(work: Path, no_ray: None) -> None:
    """The README's command passes every check (and builds its config) up to Ray's start."""
    argv = "train --engine rllib --algo ppo --num-env-runners 2 --timesteps 100000 --out runs"
    with pytest.raises(Reached):
        main(argv.split())
    assert not (work / "runs").exists()


def test_train_rllib_bounds_the_envs_per_runner_and_checks_out(tmp_path: Path) -> None:
    """The library call too: the real ``num_envs_per_env_runner``, not 1, is bounded."""
    from agents.rllib_engine import train_rllib

    with pytest.raises(ConfigError, match="n_envs 100000: at most 1024"):
        train_rllib(num_envs_per_env_runner=100000, out_dir=tmp_path, timesteps=10)
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(ConfigError, match="exists and is not a directory"):
        train_rllib(out_dir=afile, timesteps=10)


def test_rllib_minibatch_larger_than_the_train_batch_is_refused_before_ray(
    work: Path, no_ray: None, capsys: pytest.CaptureFixture[str]
) -> None:
    (work / "big.yaml").write_text("algo_kwargs: {n_steps: 100, batch_size: 512}\n")
    argv = ["train", "--engine", "rllib", "--algo", "ppo", "--num-env-runners", "2"]
    line = _fails_cleanly([*argv, "--config", "big.yaml", "--timesteps", "10"], work, capsys)
    assert "batch_size 512 is larger than the train batch (n_steps x env runners = 200)" in line


def _readme_commands(prefix: str) -> list[list[str]]:
    """The arguments of the README's ``octscan <prefix> ...`` command lines."""
    text = (ROOT / "README.md").read_text().replace("\\\n", " ")
    found = re.findall(rf"^\s*octscan {prefix}\b[^\n`#]*", text, flags=re.M)
    found += re.findall(rf"`octscan {prefix}\b[^`\n]*`", text)
    out = []
    for cmd in found:
        words = shlex.split(cmd.strip("` "))[2:]  # after "octscan <prefix>"
        if not any("|" in w or "[" in w for w in words):  # a synopsis, not a command
            out.append(words)
    return out


def test_readme_train_commands_keep_their_defaults(
    work: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every documented train command parses and reaches the trainer with the same settings as
    before (threads 1, progress bar on, 2 env runners, local Ray)."""
    pytest.importorskip("stable_baselines3")
    import agents.rllib_engine as engine
    import agents.train as training

    commands = _readme_commands("train")
    assert len(commands) >= 4, commands
    for argv in commands:
        argv = [str(ROOT / a) if a.startswith("agents/configs/") else a for a in argv]
        argv = [a for a in argv if a not in ("--resume", "--trust-pickle") and ".zip" not in a]
        argv += ["--out", str(work / "runs")]  # last one wins: not the repo's runs/
        sb3 = _capture(monkeypatch, training, "train")
        rllib = _capture(monkeypatch, engine, "cmd_train_rllib", result=0)
        assert main(["train", *argv]) == 0, argv
        if "rllib" in argv:
            args = rllib["args"][0]
            assert args.num_env_runners == int(argv[argv.index("--num-env-runners") + 1])
            assert args.ray_address == (
                argv[argv.index("--ray-address") + 1] if "--ray-address" in argv else None
            )
        else:
            assert sb3["threads"] == 1 and sb3["progress_bar"] is True, sb3
            assert sb3["trust_pickle"] is False and sb3["replay_buffer"] is None
    assert not (work / "runs").exists()


def test_default_train_command_is_unchanged(work: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import agents.rllib_engine as engine
    import agents.train as training

    sb3 = _capture(monkeypatch, training, "train")
    assert main(["train"]) == 0
    assert sb3 == {
        "args": (),
        "algo": "sac",
        "env_id": "OCTScanBacklash-v0",
        "timesteps": 50_000,
        "seed": 0,
        "config_path": None,
        "out_dir": "runs",
        "n_envs": 1,
        "resume": None,
        "progress_bar": True,
        "replay_buffer": None,
        "threads": 1,
        "trust_pickle": False,
    }
    rllib = _capture(monkeypatch, engine, "train_rllib")
    assert main(["train", "--engine", "rllib", "--algo", "ppo"]) == 0
    assert rllib["num_env_runners"] == 2 and rllib["ray_address"] is None
    assert rllib["num_envs_per_env_runner"] == 1


# ----------------------------------------------------------------------------- 2: YAML values
BAD_VALUES = [
    ("policy_kwargs: {net_arch: [-5]}", "policy_kwargs.net_arch must be a list of layer widths"),
    ("policy_kwargs: {net_arch: abc}", "policy_kwargs.net_arch must be a list of layer widths"),
    ("policy_kwargs: {net_arch: [64, 1.5]}", "got [64, 1.5]"),
    ("policy_kwargs: {net_arch: [true]}", "policy_kwargs.net_arch must be"),
    ("policy_kwargs: {net_arch: {pi: [64]}}", "with the keys pi and qf"),
    ("policy_kwargs: {net_arch: {pi: [64], qf: [0]}}", "policy_kwargs.net_arch.qf must be"),
    ("policy_kwargs: {net_arch: [100000]}", "the layer widths sum to 100000 > 8192"),
    ("policy_kwargs: {activation_fn: tanh}", "policy_kwargs.activation_fn takes a Python class"),
    ("policy_kwargs: {nosuch: 1}", "unknown policy_kwargs for sac ['nosuch']"),
    ("policy_kwargs: {n_critics: 0}", "policy_kwargs.n_critics must be in [1, 10], got 0"),
    ("policy_kwargs: {use_sde: yes please}", "policy_kwargs.use_sde must be true or false"),
    ("algo_kwargs: {learning_rate: abc}", "algo_kwargs.learning_rate must be a real number"),
    ("algo_kwargs: {learning_rate: 0}", "algo_kwargs.learning_rate must be > 0, got 0"),
    ("algo_kwargs: {learning_rate: -1.0e-3}", "algo_kwargs.learning_rate must be > 0"),
    ("algo_kwargs: {learning_rate: .inf}", "algo_kwargs.learning_rate must be finite"),
    ("algo_kwargs: {learning_rate: .nan}", "algo_kwargs.learning_rate must be finite"),
    ("algo_kwargs: {batch_size: 0, learning_starts: 1}", "algo_kwargs.batch_size must be >= 1"),
    ("algo_kwargs: {batch_size: 2.5}", "algo_kwargs.batch_size must be an integer"),
    ("algo_kwargs: {batch_size: true}", "algo_kwargs.batch_size must be an integer"),
    ("algo_kwargs: {buffer_size: 0}", "algo_kwargs.buffer_size must be in [1, 10000000]"),
    ("algo_kwargs: {buffer_size: 1000000000000}", "algo_kwargs.buffer_size must be in"),
    ("algo_kwargs: {learning_starts: -1}", "algo_kwargs.learning_starts must be >= 0"),
    ("algo_kwargs: {gamma: 1.5}", "algo_kwargs.gamma must be in [0, 1], got 1.5"),
    ("algo_kwargs: {gamma: '0.9'}", "algo_kwargs.gamma must be a real number"),
    ("algo_kwargs: {tau: 0}", "algo_kwargs.tau must be in (0, 1], got 0"),
    ("algo_kwargs: {train_freq: 0}", "algo_kwargs.train_freq must be an integer >= 1"),
    ("algo_kwargs: {train_freq: [1, hour]}", "algo_kwargs.train_freq must be"),
    ("algo_kwargs: {gradient_steps: 0}", "algo_kwargs.gradient_steps must be >= 1 (or -1"),
    ("algo_kwargs: {ent_coef: -0.1}", "algo_kwargs.ent_coef must be >= 0"),
    ("algo_kwargs: {ent_coef: auto_0}", "algo_kwargs.ent_coef must be a number >= 0, 'auto'"),
    ("algo_kwargs: {ent_coef: often}", "algo_kwargs.ent_coef must be a number >= 0, 'auto'"),
    ("algo_kwargs: {n_steps: 3}", "algo_kwargs.n_steps 3: SB3's n-step returns need flat"),
]


@pytest.mark.parametrize(("yaml", "message"), BAD_VALUES)
def test_bad_sb3_values_are_refused_before_any_env(
    yaml: str,
    message: str,
    work: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    (work / "c.yaml").write_text(yaml + "\n")
    _no_envs(monkeypatch)
    argv = ["train", "--timesteps", "20", "--config", "c.yaml", "--no-progress-bar"]
    line = _fails_cleanly(argv, work, capsys)
    assert line.startswith("octscan: error: --config c.yaml: "), line
    assert message in line, line


@pytest.mark.parametrize(
    ("algo", "yaml", "message"),
    [
        ("ppo", "algo_kwargs: {batch_size: 1}", "batch_size must be >= 2 for ppo"),
        ("ppo", "algo_kwargs: {n_steps: 1}", "n_steps x n_envs must be >= 2 for ppo, got 1 x 1"),
        ("ppo", "algo_kwargs: {n_epochs: 0}", "algo_kwargs.n_epochs must be >= 1"),
        ("ppo", "algo_kwargs: {clip_range: 0}", "algo_kwargs.clip_range must be > 0"),
        ("ppo", "algo_kwargs: {gae_lambda: 2}", "algo_kwargs.gae_lambda must be in [0, 1]"),
        ("ppo", "algo_kwargs: {target_kl: -1}", "algo_kwargs.target_kl must be > 0"),
        ("ppo", "policy_kwargs: {net_arch: {pi: [64], qf: [64]}}", "the keys pi and/or vf"),
        ("td3", "algo_kwargs: {policy_delay: 0}", "algo_kwargs.policy_delay must be >= 1"),
    ],
)
def test_bad_values_of_each_algorithm(algo: str, yaml: str, message: str, tmp_path: Path) -> None:
    from agents.config import load_train_config, validate

    (tmp_path / "c.yaml").write_text(yaml + "\n")
    with pytest.raises(ConfigError) as exc:
        validate(load_train_config(tmp_path / "c.yaml", algo), algo, "OCTScanBacklash-v0")
    assert message in str(exc.value)


def test_good_sb3_values_pass(tmp_path: Path) -> None:
    """The shipped configs, the defaults and the other forms SB3 takes still validate."""
    from agents.config import load_train_config, validate

    for p in sorted((ROOT / "agents" / "configs").glob("*.yaml")):
        algo = next((a for a in ("ppo", "td3") if a in p.name), "sac")
        validate(load_train_config(p, algo), algo, "OCTScanBacklash-v0", n_envs=4)
    for algo in ("sac", "td3", "ppo"):
        validate(load_train_config(None, algo), algo, "OCTScanBacklash-v0")
    good = {
        "sac": [
            "algo_kwargs: {ent_coef: auto, gradient_steps: -1, train_freq: [2, episode]}",
            "algo_kwargs: {ent_coef: 0.1, learning_rate: 1, gamma: 1, tau: 1}",
            "policy_kwargs: {net_arch: {pi: [64], qf: [64, 64]}, n_critics: 1}",
            "flat_features: true\nalgo_kwargs: {n_steps: 3}",
        ],
        "ppo": [
            "policy_kwargs: {net_arch: {pi: [32]}, ortho_init: false}\nalgo_kwargs: {n_steps: 2}"
        ],
    }
    for algo, texts in good.items():
        for text in texts:
            (tmp_path / "c.yaml").write_text(text + "\n")
            cfg = load_train_config(tmp_path / "c.yaml", algo)
            validate(cfg, algo, "OCTScanBacklash-v0")
    assert cfg.algo_kwargs["n_steps"] == 2
    (tmp_path / "c.yaml").write_text("algo_kwargs: {train_freq: [2, episode]}\n")
    cfg = load_train_config(tmp_path / "c.yaml", "sac")
    assert cfg.algo_kwargs["train_freq"] == (2, "episode")  # the tuple SB3 takes
    with pytest.raises(ConfigError, match="in episodes needs one training env"):
        validate(cfg, "sac", "OCTScanBacklash-v0", n_envs=2)


def test_batch_size_zero_does_not_train(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The library call refuses it too (it used to train on empty minibatches, exit 0)."""
    import agents.train as training

    _no_envs(monkeypatch)
    cfg = tmp_path / "c.yaml"
    cfg.write_text("algo_kwargs: {batch_size: 0, learning_starts: 1}\n")
    with pytest.raises(ConfigError, match="batch_size must be >= 1"):
        training.train(timesteps=20, config_path=cfg, out_dir=tmp_path / "runs")
    assert not (tmp_path / "runs").exists()


# ----------------------------------------------------------------------------- 3: the YAML file
def test_config_that_is_not_utf8_or_a_directory(
    work: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    (work / "bin.yaml").write_bytes(b"a\xff\xfe\x00: 1\n")
    (work / "confdir").mkdir()
    _no_envs(monkeypatch)
    for engine in (["--engine", "sb3"], ["--engine", "rllib", "--algo", "ppo"]):
        line = _fails_cleanly(["train", *engine, "--config", "bin.yaml"], work, capsys)
        assert "--config bin.yaml: not a UTF-8 text file (byte 0xff at position 1)" in line
        line = _fails_cleanly(["train", *engine, "--config", "confdir"], work, capsys)
        assert "--config confdir: is a directory; give a YAML file" in line
    from agents.config import load_train_config

    with pytest.raises(ConfigError, match=r"bin.yaml: not a UTF-8 text file"):
        load_train_config(work / "bin.yaml", "sac")
    with pytest.raises(ConfigError, match=r"confdir: is a directory"):
        load_train_config(work / "confdir", "sac")


# ----------------------------------------------------------------------------- 4: bc
@pytest.fixture
def no_dataset(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every local dataset 'exists' (the checks after it run against the fakes of the test)."""
    import agents.cli_data as cli_data

    monkeypatch.setattr(cli_data, "_check_local_dataset", lambda name: None)


def test_dagger_gets_the_batch_size_and_learning_rate(
    work: Path, no_dataset: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    import agents.bc as bc
    import agents.dagger as dagger

    seen = _capture(monkeypatch, dagger, "train_dagger")
    argv = ["bc", "--dataset", "t/d-v0", "--dagger-rounds", "2", "--batch-size", "7"]
    assert main([*argv, "--lr", "0.01"]) == 0
    assert seen["batch_size"] == 7 and seen["lr"] == 0.01
    assert seen["rounds"] == 2 and seen["episodes"] == 40  # the default rollouts per round
    assert main([*argv, "--dagger-episodes", "3"]) == 0 and seen["episodes"] == 3
    plain = _capture(monkeypatch, bc, "train_bc")
    assert main(["bc", "--dataset", "t/d-v0", "--batch-size", "9", "--lr", "0.5"]) == 0
    assert plain["batch_size"] == 9 and plain["lr"] == 0.5


def test_train_dagger_fits_with_them(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The library uses them (it had 256 and 1e-3 written in): stopped at the first fit."""
    minari = pytest.importorskip("minari")
    import agents.dagger as dagger

    class Dataset:
        def recover_environment(self) -> Any:
            return None

    fits: list[tuple[int, float]] = []

    def fit(policy: Any, x: Any, y: Any, epochs: int, batch_size: int, lr: float, seed: int):
        fits.append((batch_size, lr))
        raise Reached("fit")

    monkeypatch.setattr(minari, "load_dataset", lambda name: Dataset())
    monkeypatch.setattr(dagger, "dataset_arrays", lambda ds, env: ({}, []))
    monkeypatch.setattr(dagger, "new_model", lambda env, arch, seed: argparse.Namespace(policy=0))
    monkeypatch.setattr(dagger, "fit", fit)
    with pytest.raises(Reached):
        dagger.train_dagger("t/d-v0", tmp_path, batch_size=5, lr=0.25)
    assert fits == [(5, 0.25)]
    with pytest.raises(ValueError, match=r"must end in \.agent\.zip"):
        dagger.train_dagger("t/d-v0", tmp_path / "x.zip")  # refused before any work
    assert fits == [(5, 0.25)]


def test_dagger_episodes_needs_dagger_rounds(
    work: Path, no_dataset: None, capsys: pytest.CaptureFixture[str]
) -> None:
    for extra in ([], ["--dagger-rounds", "0"]):
        argv = ["bc", "--dataset", "t/d-v0", "--dagger-episodes", "5", *extra]
        line = _fails_cleanly(argv, work, capsys)
        assert "--dagger-episodes 5 is for DAgger: give --dagger-rounds N" in line


@pytest.mark.parametrize(
    ("out", "message"),
    [
        ("afile", "--out afile: exists and is not a directory"),
        ("afile/x", "--out afile/x: afile is not a directory"),
        ("afile/x.agent.zip", "--out afile/x.agent.zip: afile is not a directory"),
        ("newdir/model.zip", "--out newdir/model.zip: an agent file name must end in .agent.zip"),
        ("m.ZIP", "--out m.ZIP: an agent file name must end in .agent.zip"),
        ("adir.agent.zip", "--out adir.agent.zip: is a directory"),
    ],
)
def test_bc_checks_out_before_training(
    out: str,
    message: str,
    work: Path,
    no_dataset: None,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    import agents.bc as bc
    import agents.dagger as dagger

    (work / "afile").write_text("x")
    (work / "adir.agent.zip").mkdir()
    monkeypatch.setattr(bc, "train_bc", lambda *a, **k: pytest.fail("trained"))
    monkeypatch.setattr(dagger, "train_dagger", lambda *a, **k: pytest.fail("trained"))
    for extra in ([], ["--dagger-rounds", "1"]):
        line = _fails_cleanly(["bc", "--dataset", "t/d-v0", "--out", out, *extra], work, capsys)
        assert message in line, line


def test_bc_out_is_checked_before_the_dataset(
    work: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A bad --out is reported first; good ones get as far as the (missing) dataset."""
    line = _fails_cleanly(["bc", "--dataset", "t/none-v0", "--out", "m.zip"], work, capsys)
    assert "must end in .agent.zip" in line
    for out in ("runs/bc", "runs/bc.agent.zip", "."):
        line = _fails_cleanly(["bc", "--dataset", "t/none-v0", "--out", out], work, capsys)
        assert "no local Minari dataset 't/none-v0'" in line


def test_agent_output_names(tmp_path: Path) -> None:
    """A directory gets ``<prefix>_<env>.agent.zip`` (DAgger's too, as --out documents)."""
    from agents.bc import agent_output

    assert agent_output(tmp_path, "OCTScanBacklash-v0") == tmp_path / "bc_octscanbacklash.agent.zip"
    assert agent_output(tmp_path / "runs", "OCTScan-v0", prefix="dagger") == (
        tmp_path / "runs" / "dagger_octscan.agent.zip"
    )
    assert agent_output(tmp_path / "a.agent.zip", "OCTScan-v0") == tmp_path / "a.agent.zip"
    with pytest.raises(ValueError, match=r"must end in \.agent\.zip"):
        agent_output(tmp_path / "a.zip", "OCTScan-v0")


def test_readme_bc_commands_still_run(
    work: Path, no_dataset: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    import agents.bc as bc
    import agents.dagger as dagger

    plain = _capture(monkeypatch, bc, "train_bc")
    assert main(shlex.split("bc --dataset octscan/backlash-qp-v0 --out runs/bc.agent.zip")) == 0
    assert plain["args"] == ("octscan/backlash-qp-v0", "runs/bc.agent.zip")
    assert (plain["epochs"], plain["batch_size"], plain["lr"]) == (30, 256, 1e-3)
    seen = _capture(monkeypatch, dagger, "train_dagger")
    argv = "bc --dataset octscan/backlash-qp-v0 --out runs/bc.agent.zip --dagger-rounds 3"
    assert main(argv.split()) == 0
    assert (seen["rounds"], seen["episodes"], seen["batch_size"], seen["lr"]) == (3, 40, 256, 1e-3)
    assert main(["bc", "--dataset", "octscan/backlash-qp-v0"]) == 0  # --out runs/bc: a directory
    assert not (work / "runs").exists()


# ----------------------------------------------------------------------------- 5: leaderboard
@pytest.fixture
def no_leaderboard(monkeypatch: pytest.MonkeyPatch) -> dict[str, Any]:
    import agents.leaderboard as lb

    seen: dict[str, Any] = {}

    def leaderboard(*args: Any, **kwargs: Any) -> dict[str, Any]:
        seen["args"] = args
        return {"markdown": "| board |"}

    monkeypatch.setattr(lb, "leaderboard", leaderboard)
    return seen


@pytest.mark.parametrize(
    ("extra", "given"),
    [
        (["--policy", "qp"], "--policy"),
        (["--json", "o.json"], "--json"),
        (["--force"], "--force"),
        (["--policy", "qp", "--json", "o.json", "--force"], "--policy, --json, --force"),
    ],
)
def test_leaderboard_refuses_single_policy_options(
    extra: list[str],
    given: str,
    work: Path,
    no_leaderboard: dict[str, Any],
    capsys: pytest.CaptureFixture[str],
) -> None:
    line = _fails_cleanly(["benchmark", "--leaderboard", "b.md", *extra], work, capsys)
    assert "--leaderboard runs every row" in line and "writes b.json" in line
    assert line.endswith(f"leave out {given}")
    assert not no_leaderboard


def test_leaderboard_json_path_is_checked(
    work: Path, no_leaderboard: dict[str, Any], capsys: pytest.CaptureFixture[str]
) -> None:
    (work / "b.json").mkdir()
    line = _fails_cleanly(["benchmark", "--leaderboard", "b.md"], work, capsys)
    assert "--leaderboard's JSON b.json: is a directory" in line
    assert not no_leaderboard


def test_readme_leaderboard_command_still_runs(
    work: Path, no_leaderboard: dict[str, Any], capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["benchmark", "--leaderboard", "docs/results/leaderboard.md"]
    assert main(argv) == 0
    assert no_leaderboard["args"] == ("docs/results/leaderboard.md", None, None)
    assert main([*argv, "--tasks", "ideal", "--episodes", "2", "--threads", "1"]) == 0
    assert no_leaderboard["args"] == ("docs/results/leaderboard.md", ["ideal"], 2)
    assert "| board |" in capsys.readouterr().out


# ----------------------------------------------------------------------------- 6: --help
def _subparsers() -> dict[str, argparse.ArgumentParser]:
    for action in build_parser()._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    raise AssertionError("no subcommands")


@pytest.mark.parametrize("command", ["train", "bc", "benchmark", "dataset"])
def test_help_says_each_default_once(command: str) -> None:
    sub = _subparsers()[command]
    text = sub.format_help()
    options = re.split(r"\n  (?=-)", text.split("options:", 1)[1])
    for block in options:
        assert block.count("default") <= 1, block
    if command == "train":
        for flag in ("--replay-buffer", "--ray-address", "--threads", "--num-env-runners"):
            (block,) = [b for b in options if b.startswith(flag)]
            assert "(default: None)" not in block, block
        (block,) = [b for b in options if b.startswith("--threads")]
        assert "(default: 1;" in block  # still says its default
    if command == "benchmark":
        (block,) = [b for b in options if b.startswith("--episodes")]
        assert "(default: None)" not in block and "20 per model-mode task" in " ".join(
            block.split()
        )
