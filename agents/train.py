"""Train an SB3 agent (SAC / TD3 / PPO), residual on the QP servo by default, on an octscan env.

Training episodes use env seeds drawn in ``[0, 9000)``, the EvalCallback's validation episodes
seeds in ``[9000, 10000)``; held-out evaluation (``agents.results``) uses seeds >= 10000, so no
backlash draw of the evaluation is ever seen in training.
"""

from __future__ import annotations

import json
import platform
import shlex
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents.agent_file import AGENT_SUFFIX, save_agent
from agents.residual import ResidualWrapper, algo_class, metadata_path
from baselines.rollout import ZeroPolicy, run_episode

TRAIN_SEEDS = (0, 9_000)  # env seeds of training episodes [low, high)
VALID_SEEDS = (9_000, 10_000)  # env seeds of the EvalCallback episodes
HELD_OUT_SEED = 10_000  # evaluation seeds start here

DEFAULTS: dict[str, Any] = {
    "residual": True,  # False: pure RL (no base policy)
    "scale": 0.5,  # residual authority, fraction of dq_max
    "residual_penalty": 0.1,  # reward weight on -||a||^2/5
    "env_kwargs": {},
    "servo_kwargs": {},
    "policy_kwargs": {"net_arch": [128, 128]},
    "algo_kwargs": {},
    "eval_freq": 5_000,  # [steps] total over the vector env
    "n_eval_episodes": 5,
    "checkpoint_freq": 10_000,  # [steps] total over the vector env
    "vec_env": "dummy",  # "dummy" | "subproc"
    # residual RL starts at the base policy: the actor's last layer is scaled by init_gain (mean
    # residual ~ 0) and SAC's log-std bias set to init_log_std (small initial exploration)
    "init_gain": 0.01,
    "init_log_std": -3.0,
    "action_noise_sigma": 0.1,  # TD3 Gaussian exploration noise (fraction of the [-1, 1] range)
}

ALGO_DEFAULTS: dict[str, dict[str, Any]] = {
    "sac": {
        "learning_rate": 3e-4,
        "buffer_size": 100_000,
        "batch_size": 256,
        "learning_starts": 1_000,
        "gamma": 0.98,
        "tau": 0.01,
        "ent_coef": "auto_0.05",
    },
    "td3": {
        "learning_rate": 1e-3,
        "buffer_size": 100_000,
        "batch_size": 256,
        "learning_starts": 1_000,
        "gamma": 0.98,
    },
    "ppo": {
        "learning_rate": 3e-4,
        "n_steps": 1024,
        "batch_size": 256,
        "gamma": 0.98,
        "n_epochs": 10,
    },
}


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


def load_config(config_path: str | Path | None, algo: str) -> dict[str, Any]:
    """Defaults, overridden by the YAML file (unknown keys rejected)."""
    cfg = json.loads(json.dumps(DEFAULTS))
    cfg["algo_kwargs"] = dict(ALGO_DEFAULTS[algo])
    if config_path is None:
        return cfg
    import yaml

    data = yaml.safe_load(Path(config_path).read_text()) or {}
    if not isinstance(data, dict):
        raise ValueError(f"{config_path}: the YAML must be a mapping, got {type(data).__name__}")
    unknown = sorted(set(data) - set(cfg))
    if unknown:
        raise ValueError(f"{config_path}: unknown keys {unknown}; valid keys are {sorted(cfg)}")
    for k, v in data.items():
        if k == "algo_kwargs":
            cfg[k].update(v or {})
        else:
            cfg[k] = v
    return cfg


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


def make_env_fn(
    env_id: str,
    cfg: dict[str, Any],
    seed_range: tuple[int, int],
    seed: int,
    cycle: int | None = None,
) -> Any:
    def _make() -> gym.Env:
        import octscan_env  # noqa: F401  (registers the ids in subprocesses)

        env = gym.make(env_id, **cfg["env_kwargs"])
        env = ResidualWrapper(
            env,
            scale=cfg["scale"],
            residual=cfg["residual"],
            residual_penalty=cfg["residual_penalty"],
            servo_kwargs=cfg["servo_kwargs"],
        )
        return SeedRangeWrapper(env, *seed_range, seed=seed, cycle=cycle)

    return _make


def _monitor_returns(monitor_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """Episode returns and cumulative steps from SB3 Monitor CSVs (no pandas needed)."""
    import csv

    rows: list[tuple[float, float, float]] = []
    for f in sorted(monitor_dir.glob("*monitor.csv")):
        with f.open() as fh:
            fh.readline()  # the JSON header line
            rows += [(float(d["t"]), float(d["r"]), float(d["l"])) for d in csv.DictReader(fh)]
    rows.sort()
    if not rows:
        return np.empty(0), np.empty(0)
    arr = np.asarray(rows)  # (n, 3) wall time, return, length
    return arr[:, 1], np.cumsum(arr[:, 2])


def plot_curve(
    runs: Sequence[tuple[Path, int]],
    eval_npzs: Sequence[Path],
    out_png: Path,
    title: str,
    reference: tuple[str, float] | None = None,
) -> None:
    """Training returns (Monitor CSVs of each ``(monitor_dir, step_offset)``, e.g. a run and its
    resumed continuation) and the EvalCallback's validation returns, against environment steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    parts = [_monitor_returns(d) for d, _ in runs]
    r = np.concatenate([p[0] for p in parts]) if parts else np.empty(0)
    t = (
        np.concatenate([p[1] + off for p, (_, off) in zip(parts, runs, strict=True)])
        if parts
        else r
    )
    lows: list[float] = []
    if len(r):
        k = max(1, min(20, len(r) // 5))
        smooth = np.convolve(r, np.ones(k) / k, mode="valid")
        ax.plot(t, r, ".", alpha=0.3, label="training episodes")
        ax.plot(t[k - 1 :], smooth, "-", label=f"training (mean of {k})")
        lows.append(float(np.percentile(r, 10)))
    for i, npz in enumerate(p for p in eval_npzs if p.exists()):
        d = np.load(npz)
        mean = d["results"].mean(1)
        ax.errorbar(
            d["timesteps"],
            mean,
            yerr=d["results"].std(1),
            fmt="o-",
            color="C2",
            label="validation (EvalCallback)" if i == 0 else None,
        )
        lows.append(float(mean.min()))
    if reference is not None:
        ax.axhline(reference[1], color="k", ls="--", lw=1, label=reference[0])
        lows.append(reference[1])
    if lows:  # the first random-exploration episodes would squash the rest of the curve
        top = ax.get_ylim()[1]
        ax.set_ylim(min(lows) - 0.05 * abs(top - min(lows)), top)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episode return (training reward)")
    ax.set_title(title)
    if ax.get_legend_handles_labels()[0]:
        ax.legend()
    fig.tight_layout()
    fig.savefig(out_png, dpi=90)
    plt.close(fig)


def base_policy_return(env_id: str, cfg: dict[str, Any], episodes: int) -> float:
    """Mean training-reward return of the QP servo alone (zero residual) on the validation seeds."""
    env = ResidualWrapper(
        gym.make(env_id, **cfg["env_kwargs"]),
        scale=cfg["scale"],
        residual=True,
        residual_penalty=cfg["residual_penalty"],
        servo_kwargs=cfg["servo_kwargs"],
    )
    zero = ZeroPolicy()
    total = sum(run_episode(env, zero, VALID_SEEDS[0] + i).reward for i in range(episodes))
    env.close()
    return total / episodes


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
) -> Path:
    """Train and save ``<out_dir>/<name>.zip`` + ``.json`` metadata + ``_curve.png`` + the pickle-free
    ``<name>.agent.zip`` (:func:`agents.agent_file.save_agent`); returns the SB3 zip's path.

    ``resume``: a checkpoint zip to continue from (its replay buffer ``*_replay_buffer_*.pkl`` is
    loaded when one sits next to it); ``timesteps`` is then the total to reach.
    """
    if algo not in ALGO_DEFAULTS:
        raise ValueError(f"algo must be one of {sorted(ALGO_DEFAULTS)}, got {algo!r}")
    if timesteps < 1 or n_envs < 1:
        raise ValueError(f"timesteps and n_envs must be >= 1, got {timesteps}, {n_envs}")
    if not 0 <= seed < TRAIN_SEEDS[1]:
        raise ValueError(
            f"training seed must be in [0, {TRAIN_SEEDS[1]}) (held-out evaluation uses >= {HELD_OUT_SEED})"
        )
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback, EvalCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    cfg = load_config(config_path, algo)
    kind = "residual" if cfg["residual"] else "pure"
    name = name or f"{kind}_{algo}_{env_id.split('-')[0].lower()}"
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    run_dir = out / f"{name}_run"
    monitor_dir = run_dir / "monitor"
    monitor_dir.mkdir(parents=True, exist_ok=True)
    vec_cls = SubprocVecEnv if cfg["vec_env"] == "subproc" and n_envs > 1 else DummyVecEnv
    venv = make_vec_env(
        make_env_fn(env_id, cfg, TRAIN_SEEDS, seed),
        n_envs=n_envs,
        seed=seed,
        monitor_dir=str(monitor_dir),
        vec_env_cls=vec_cls,
    )
    # the same validation episodes at every evaluation (n episodes + the vector env's auto-reset)
    n_eval = int(cfg["n_eval_episodes"])
    eval_env = make_vec_env(
        make_env_fn(env_id, cfg, VALID_SEEDS, seed + 1, cycle=n_eval + 1), n_envs=1, seed=seed + 1
    )
    cls = algo_class(algo)
    algo_kwargs = dict(cfg["algo_kwargs"])
    policy_kwargs = dict(cfg["policy_kwargs"])  # SB3 adds keys to it
    if algo == "ppo" and cfg["residual"]:
        policy_kwargs.setdefault("log_std_init", float(cfg["init_log_std"]))
    if algo == "td3" and "action_noise" not in algo_kwargs:
        from stable_baselines3.common.noise import NormalActionNoise

        sigma = float(cfg["action_noise_sigma"])
        algo_kwargs["action_noise"] = NormalActionNoise(np.zeros(5), sigma * np.ones(5))
    if resume is not None:
        model = cls.load(str(resume), env=venv, device="cpu", tensorboard_log=str(run_dir / "tb"))
        buffer = _replay_buffer_for(Path(resume))
        if buffer is not None and hasattr(model, "load_replay_buffer"):
            model.load_replay_buffer(str(buffer))
        start_steps = int(model.num_timesteps)
        remaining = max(0, timesteps - start_steps)
        reset_num = False
    else:
        model = cls(
            "MultiInputPolicy",
            venv,
            seed=seed,
            verbose=0,
            device="cpu",
            tensorboard_log=str(run_dir / "tb"),
            policy_kwargs=policy_kwargs,
            **algo_kwargs,
        )
        if cfg["residual"]:
            init_near_zero(model, algo, float(cfg["init_gain"]), float(cfg["init_log_std"]))
        start_steps = 0
        remaining = timesteps
        reset_num = True
    per_env = lambda steps: max(1, int(steps) // n_envs)  # noqa: E731  callbacks count vector steps
    callbacks = CallbackList(
        [
            EvalCallback(
                eval_env,
                n_eval_episodes=n_eval,
                eval_freq=per_env(cfg["eval_freq"]),
                best_model_save_path=str(run_dir / "best"),
                log_path=str(run_dir / "eval"),
                deterministic=True,
            ),
            CheckpointCallback(
                save_freq=per_env(cfg["checkpoint_freq"]),
                save_path=str(run_dir / "checkpoints"),
                name_prefix=name,
                save_replay_buffer=algo != "ppo",
            ),
        ]
    )
    t0 = time.perf_counter()
    model.learn(
        total_timesteps=remaining,
        callback=callbacks,
        progress_bar=progress_bar,
        reset_num_timesteps=reset_num,
        tb_log_name=name,
    )
    wall = time.perf_counter() - t0
    zip_path = out / f"{name}.zip"
    model.save(str(zip_path))
    meta = {
        "algo": algo,
        "env_id": env_id,
        "residual": bool(cfg["residual"]),
        "scale": float(cfg["scale"]),
        "residual_penalty": float(cfg["residual_penalty"]),
        "env_kwargs": cfg["env_kwargs"],
        "servo_kwargs": cfg["servo_kwargs"],
        "policy_kwargs": cfg["policy_kwargs"],
        "algo_kwargs": {k: v for k, v in algo_kwargs.items() if k != "action_noise"},
        "init_gain": cfg["init_gain"],
        "init_log_std": cfg["init_log_std"],
        "seed": seed,
        "timesteps": int(model.num_timesteps),
        "n_envs": n_envs,
        "wall_time_s": round(wall, 1),
        "steps_per_s": round(remaining / wall, 1) if wall > 0 else None,
        "steps_this_run": remaining,
        "train_seeds": list(TRAIN_SEEDS),
        "validation_seeds": list(VALID_SEEDS),
        "resumed_from": None if resume is None else str(resume),
        "command": " ".join(shlex.quote(a) for a in sys.argv),
        "call": {
            "algo": algo,
            "env_id": env_id,
            "timesteps": timesteps,
            "seed": seed,
            "config_path": None if config_path is None else str(config_path),
            "n_envs": n_envs,
        },
        "best_model": str(run_dir / "best" / "best_model.zip"),
        "python": platform.python_version(),
        "versions": _versions(),
        "feature_keys": list(
            ResidualWrapper(
                gym.make(env_id, **cfg["env_kwargs"]), residual=cfg["residual"]
            ).observation_space.spaces
        ),
    }
    metadata_path(zip_path).write_text(json.dumps(meta, indent=2))
    runs = [(monitor_dir, start_steps)]
    evals = [run_dir / "eval" / "evaluations.npz"]
    if resume is not None:  # the curve of the run the checkpoint came from, before this one
        prev = Path(resume).parent.parent
        runs.insert(0, (prev / "monitor", 0))
        evals.insert(0, prev / "eval" / "evaluations.npz")
    ref = None
    if cfg["residual"]:
        qp = base_policy_return(env_id, cfg, n_eval)
        meta["qp_validation_return"] = qp
        metadata_path(zip_path).write_text(json.dumps(meta, indent=2))
        ref = ("QP servo alone (validation)", qp)
    save_agent(model, out / f"{name}{AGENT_SUFFIX}", meta)  # the pickle-free archive to ship
    plot_curve(runs, evals, out / f"{name}_curve.png", f"{name} on {env_id}", ref)
    venv.close()
    eval_env.close()
    return zip_path


def _replay_buffer_for(ckpt: Path) -> Path | None:
    """The CheckpointCallback's buffer saved with ``<prefix>_<N>_steps.zip``, else the newest one."""
    stem = ckpt.stem  # <prefix>_<N>_steps
    parts = stem.rsplit("_", 2)
    if len(parts) == 3 and parts[2] == "steps":
        same = ckpt.with_name(f"{parts[0]}_replay_buffer_{parts[1]}_steps.pkl")
        if same.exists():
            return same
    found = sorted(ckpt.parent.glob("*replay_buffer*.pkl"), key=lambda p: p.stat().st_mtime)
    return found[-1] if found else None


def _versions() -> dict[str, str]:
    import gymnasium
    import stable_baselines3
    import torch

    return {
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "gymnasium": gymnasium.__version__,
    }


__all__ = [
    "HELD_OUT_SEED",
    "TRAIN_SEEDS",
    "VALID_SEEDS",
    "SeedRangeWrapper",
    "load_config",
    "train",
]
