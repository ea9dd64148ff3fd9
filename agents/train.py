"""Train an SB3 agent (SAC / TD3 / PPO), residual on the QP servo by default, on an octscan env.

Training episodes use env seeds drawn in ``[0, 9000)``, the EvalCallback's validation episodes
seeds in ``[9000, 10000)``; held-out evaluation (``agents.results``, ``octscan evaluate``) uses
seeds >= 10000, so no backlash draw of the evaluation is ever seen in training.

A run writes, under ``out_dir``: ``<name>.agent.zip`` (the pickle-free agent to evaluate and
ship), ``<name>.zip`` (the SB3 model, pickled: for ``--resume`` only), ``<name>.json`` (metadata),
``<name>_curve.png`` and a run folder ``<name>_run[N]/`` (Monitor logs, EvalCallback logs,
checkpoints: each an SB3 zip + replay buffer + an ``.agent.zip``). Resuming writes a new run
folder (``_run2``, ...), never over an old one's logs. A run that fails removes what it created;
Ctrl-C saves a checkpoint and raises :class:`TrainingInterrupted`.
"""

from __future__ import annotations

import dataclasses
import json
import shlex
import shutil
import sys
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents.agent_file import AGENT_SUFFIX
from agents.config import ALGOS, TrainConfig, load_train_config, validate
from agents.errors import AgentFileError, PickleRefusedError
from agents.residual import ResidualWrapper, algo_class
from agents.seeds import HELD_OUT_SEED, TRAIN_SEEDS, VALID_SEEDS
from baselines.rollout import ZeroPolicy, run_episode
from octscan_env.config.base import require_int
from octscan_env.envs.registration import ENV_IDS
from octscan_env.errors import ConfigError, OctscanError


class TrainingInterrupted(OctscanError, KeyboardInterrupt):
    """Training stopped by Ctrl-C; :attr:`checkpoint` is the SB3 zip saved on the way out."""

    def __init__(self, checkpoint: Path) -> None:
        super().__init__(
            f"interrupted; checkpoint saved to {checkpoint} (resume with --resume and --trust-pickle: your own files)"
        )
        self.checkpoint = checkpoint


class TrainingFailed(OctscanError, RuntimeError):
    """Training stopped by an error after it had started: the run folder is kept and
    :attr:`checkpoint` is the state saved on the way out (resume with ``--resume``)."""

    def __init__(self, checkpoint: Path, error: BaseException) -> None:
        super().__init__(
            f"training stopped by {type(error).__name__}: {error}; checkpoint saved to "
            f"{checkpoint} (resume with --resume and --trust-pickle: your own files)"
        )
        self.checkpoint = checkpoint
        self.error = error


class SeedRangeWrapper(gym.Wrapper):
    """Reseeds every unseeded ``reset`` with an env seed drawn from ``[low, high)`` (own RNG)."""

    def __init__(
        self, env: gym.Env, low: int, high: int, seed: int, cycle: int | None = None
    ) -> None:
        super().__init__(env)
        if not 0 <= low < high:
            raise ValueError(f"seed range must satisfy 0 <= low < high, got [{low}, {high})")
        if cycle is not None and not 1 <= cycle <= high - low:
            raise ValueError(f"cycle must be in [1, {high - low}], got {cycle}")
        self.low, self.high = int(low), int(high)
        self.cycle = cycle  # None: random seeds; n: low, low + 1, ..., low + n - 1, low, ...
        self._rng = np.random.default_rng(seed)
        self._count = 0
        self.last_seed: int | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        if seed is not None:  # make_vec_env's first seeding only picks the stream
            self._rng = np.random.default_rng(seed)
        if self.cycle is None:
            self.last_seed = int(self._rng.integers(self.low, self.high))
        else:
            self.last_seed = self.low + self._count % self.cycle
            self._count += 1
        obs, info = self.env.reset(seed=self.last_seed, options=options)
        info["env_seed"] = self.last_seed
        return obs, info


def load_config(config_path: str | Path | None, algo: str) -> TrainConfig:
    """The run's :class:`TrainConfig`: defaults overridden by the YAML (unknown keys rejected)."""
    return load_train_config(config_path, algo)


def init_near_zero(model: Any, algo: str, gain: float, log_std: float) -> None:
    """Scale the actor's output layer so the initial policy is ~ the base policy (zero residual)."""
    import torch

    with torch.no_grad():
        if algo == "sac":
            layers = [model.actor.mu, model.actor.log_std]
        elif algo == "td3":
            layers = [model.actor.mu[-2]]
        else:
            layers = [model.policy.action_net]
        for layer in layers:
            layer.weight.mul_(gain)
            layer.bias.zero_()
        if algo == "sac":
            model.actor.log_std.bias.fill_(log_std)
        if algo == "td3":
            model.actor_target.load_state_dict(model.actor.state_dict())


def make_wrapped_env(env_id: str, cfg: TrainConfig) -> ResidualWrapper:
    """The env as the agent sees it: residual (or pure-RL) features and [-1, 1] actions."""
    import octscan_env  # noqa: F401  (registers the ids in subprocesses)

    return ResidualWrapper(
        gym.make(env_id, **dict(cfg.env_kwargs)),
        scale=cfg.scale,
        residual=cfg.residual,
        residual_penalty=cfg.residual_penalty,
        servo_kwargs=dict(cfg.servo_kwargs),
        base_policy=cfg.base_policy,
        features=cfg.features,
        flat=cfg.flat_features,
    )


def make_env_fn(
    env_id: str, cfg: TrainConfig, seed_range: tuple[int, int], seed: int, cycle: int | None = None
) -> Any:
    def _make() -> gym.Env:
        return SeedRangeWrapper(make_wrapped_env(env_id, cfg), *seed_range, seed=seed, cycle=cycle)

    return _make


def base_policy_return(env_id: str, cfg: TrainConfig, episodes: int) -> float:
    """Mean training-reward return of the QP servo alone (zero residual) on the validation seeds."""
    env = make_wrapped_env(env_id, dataclasses.replace(cfg, residual=True))
    zero = ZeroPolicy()
    total = sum(run_episode(env, zero, VALID_SEEDS[0] + i).reward for i in range(episodes))
    env.close()
    return total / episodes


@dataclass(frozen=True)
class RunPaths:
    """Where one run writes (``run_dir`` is new for every run, resumed ones included)."""

    out: Path
    name: str
    run_dir: Path

    @property
    def monitor(self) -> Path:
        return self.run_dir / "monitor"

    @property
    def checkpoints(self) -> Path:
        return self.run_dir / "checkpoints"

    @property
    def model_zip(self) -> Path:
        return self.out / f"{self.name}.zip"

    @property
    def agent_zip(self) -> Path:
        return self.out / f"{self.name}{AGENT_SUFFIX}"

    @property
    def curve_png(self) -> Path:
        return self.out / f"{self.name}_curve.png"


def new_run_paths(out_dir: str | Path, name: str) -> RunPaths:
    """A fresh run folder ``<name>_run``, ``<name>_run2``, ... (never an existing one)."""
    out = Path(out_dir)
    k = 1
    while True:
        run_dir = out / (f"{name}_run" if k == 1 else f"{name}_run{k}")
        if not run_dir.exists():
            return RunPaths(out, name, run_dir)
        k += 1


def replay_buffer_for(ckpt: Path, explicit: str | Path | None = None) -> Path | None:
    """The replay buffer to resume with: the one named, else the CheckpointCallback's buffer of
    the checkpoint's own step count (``<prefix>_replay_buffer_<N>_steps.pkl``), else none."""
    if explicit is not None:
        p = Path(explicit)
        if not p.is_file():
            raise FileNotFoundError(f"replay buffer {p} does not exist")
        return p
    parts = ckpt.stem.rsplit("_", 2)  # <prefix>_<N>_steps
    if len(parts) == 3 and parts[2] == "steps":
        same = ckpt.with_name(f"{parts[0]}_replay_buffer_{parts[1]}_steps.pkl")
        if same.exists():
            return same
    return None


MAX_N_ENVS = 1024  # in-process SB3 envs (each with its monitor file); more is a typo, not a run


def resume_refusal(ckpt: str | Path) -> str:
    return (
        f"--resume {ckpt}: resuming loads the SB3 checkpoint zip (and its replay buffer .pkl) "
        "with pickle, which can run arbitrary code. If these are your own files, written by "
        "`octscan train`, pass --trust-pickle (trust_pickle=True)"
    )


def checkpoint_steps(ckpt: str | Path) -> tuple[str, int]:
    """Algorithm and step count of an SB3 checkpoint zip, from its ``data`` JSON (no unpickling)."""
    from agents.sb3_zip import algo_from_data, sb3_data

    data = sb3_data(ckpt)  # AgentFileError when the zip has no readable 'data'
    steps = data.get("num_timesteps", 0)
    return algo_from_data(ckpt, data), steps if isinstance(steps, int) else 0


def check_resume(
    resume: str | Path | None,
    replay_buffer: str | Path | None,
    algo: str,
    timesteps: int,
    trust_pickle: bool,
) -> None:
    """Everything about ``resume`` that can be told without unpickling it."""
    if resume is None:
        if replay_buffer is not None:
            raise ConfigError("--replay-buffer is for --resume: name the checkpoint to resume too")
        return
    if not Path(resume).is_file():
        raise FileNotFoundError(f"--resume {resume}: no such checkpoint file")
    if not zipfile.is_zipfile(resume):
        raise AgentFileError(f"--resume {resume}: not a zip archive (corrupt checkpoint?)")
    ckpt_algo, steps = checkpoint_steps(resume)
    if ckpt_algo != algo:
        raise ConfigError(
            f"--resume {resume}: a {ckpt_algo.upper()} checkpoint; resume it with --algo "
            f"{ckpt_algo}, not {algo}"
        )
    if timesteps <= steps:
        raise ConfigError(
            f"--timesteps {timesteps}: with --resume it is the total to reach, and the checkpoint "
            f"is already at {steps} steps; ask for more than {steps}"
        )
    if not trust_pickle:
        raise PickleRefusedError(resume_refusal(resume))


def too_many_envs(n_envs: int, engine: str = "sb3", name: str = "n_envs") -> str | None:
    """Why ``n_envs`` Python envs (per env runner with ``engine="rllib"``) are refused, or None;
    ``name``: how the caller spells the option (``--n-envs`` on the command line)."""
    if n_envs <= MAX_N_ENVS:
        return None
    if engine == "rllib":
        per, more = "envs per env runner", "for more, add env runners (--num-env-runners)"
    else:
        per, more = (
            "in-process envs",
            "for more, use the batched env (gym.make_vec, agents.vec_adapter)",
        )
    return f"{name} {n_envs}: at most {MAX_N_ENVS} {per} (each one is a Python env); {more}"


def check_train_args(
    algo: str, timesteps: int, n_envs: int, seed: int, engine: str = "sb3"
) -> None:
    if algo not in ALGOS:
        raise ConfigError(f"algo must be one of {list(ALGOS)}, got {algo!r}")
    for name, v in (("timesteps", timesteps), ("n_envs", n_envs), ("seed", seed)):
        require_int(name, v)
    if timesteps < 1 or n_envs < 1:
        raise ConfigError(f"timesteps and n_envs must be >= 1, got {timesteps}, {n_envs}")
    too_many = too_many_envs(n_envs, engine)
    if too_many:
        raise ConfigError(too_many)
    if not 0 <= seed < TRAIN_SEEDS[1]:
        raise ConfigError(
            f"training seed must be in [0, {TRAIN_SEEDS[1]}) (held-out evaluation uses >= {HELD_OUT_SEED})"
        )


def train(
    algo: str = "sac",
    env_id: str = "OCTScanBacklash-v0",
    timesteps: int = 50_000,
    seed: int = 0,
    config_path: str | Path | None = None,
    out_dir: str | Path = "runs",
    n_envs: int = 1,
    resume: str | Path | None = None,
    name: str | None = None,
    progress_bar: bool = True,
    replay_buffer: str | Path | None = None,
    threads: int = 1,
    trust_pickle: bool = False,
) -> Path:
    """Train and save the run's files (module docstring); returns the SB3 zip's path.

    ``threads``: torch's intra-op threads. The agents' MLPs are small: one thread trains fastest
    (8k SAC steps of ``residual_sac.yaml`` took 23 s on 1 thread and 130 s on 2 on the shared
    2-core machine, the threads contending with the envs).

    ``resume``: a checkpoint zip to continue from, with its replay buffer (``replay_buffer``, or
    the one saved with that checkpoint's step count); ``timesteps`` is then the total to reach.
    Both files are SB3 pickles: refused (:class:`PickleRefusedError`) unless ``trust_pickle``.
    """
    check_train_args(algo, timesteps, n_envs, seed)
    if isinstance(threads, bool) or not (isinstance(threads, int) and threads >= 1):
        raise ConfigError(f"threads must be an int >= 1, got {threads!r}")
    if env_id not in ENV_IDS:
        raise ConfigError(f"env_id must be one of the OCTScan ids {list(ENV_IDS)}, got {env_id!r}")
    if Path(out_dir).exists() and not Path(out_dir).is_dir():
        raise ConfigError(f"out_dir {out_dir} exists and is not a directory")
    cfg = load_config(config_path, algo)
    validate(cfg, algo, env_id, n_envs=n_envs)
    check_resume(resume, replay_buffer, algo, timesteps, trust_pickle)
    kind = "residual" if cfg.residual else "pure"
    paths = new_run_paths(out_dir, name or f"{kind}_{algo}_{env_id.split('-')[0].lower()}")
    created_out = not paths.out.exists()
    written: list[Path] = []
    import torch

    from agents.train_run import TrainRun

    torch.set_num_threads(threads)
    run = TrainRun(algo, env_id, cfg, seed, n_envs, paths, progress_bar, written, threads)
    try:
        run.build(resume, replay_buffer)
        wall = run.learn(timesteps)
        run.finish(wall, timesteps, config_path, resume)
    except (TrainingInterrupted, TrainingFailed):  # the run folder holds the saved checkpoint
        raise
    except BaseException:
        _remove_created(paths, written, created_out)
        raise
    finally:
        run.close()
    return paths.model_zip


def _remove_created(paths: RunPaths, written: list[Path], created_out: bool) -> None:
    """Leave nothing behind after a failed run: its run folder and the files it wrote."""
    shutil.rmtree(paths.run_dir, ignore_errors=True)
    for p in written:
        p.unlink(missing_ok=True)
    if created_out and paths.out.exists() and not any(paths.out.iterdir()):
        paths.out.rmdir()


def command_line() -> str:
    return " ".join(shlex.quote(a) for a in sys.argv)


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Atomic write (temp file + rename): a crash never leaves half a file."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2))
    tmp.replace(path)


def warn_no_buffer(ckpt: Path) -> None:
    warnings.warn(
        f"no replay buffer saved with {ckpt.name}: resuming with an empty buffer "
        "(name one with --replay-buffer)",
        stacklevel=3,
    )


__all__ = [
    "HELD_OUT_SEED",
    "TRAIN_SEEDS",
    "VALID_SEEDS",
    "SeedRangeWrapper",
    "TrainingFailed",
    "TrainingInterrupted",
    "algo_class",
    "load_config",
    "train",
]
