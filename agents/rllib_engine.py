"""Scale-out training on Ray: the residual agent trained with RLlib's PPO (new API stack).

``train_rllib`` runs PPO with ``num_env_runners`` env-runner actors (on a local Ray started
here, or on the cluster at ``ray_address``); each runner steps the same residual-wrapped env as
the SB3 engine (:func:`agents.train.make_wrapped_env`), reseeded on every reset with an env seed
in the training range ``[0, 9000)`` (:class:`agents.train.SeedRangeWrapper`), its Dict features
flattened in key order (``FlattenObservation``). The trained RLModule's actor (encoder MLP +
mean rows of the pi head) is copied into a plain ``torch.nn.Sequential`` and shipped as a
``policy_format: "mlp"`` agent archive (:mod:`agents.mlp_policy`), which ``octscan evaluate``
loads without Ray or pickle. The copy is checked against RLlib's own deterministic actions
(``forward_inference`` + the inference action distribution) on training-seed observations.

The :class:`~agents.config.TrainConfig` YAML is shared with the SB3 engine: ``policy_kwargs.
net_arch`` gives the hidden layers (tanh, as SB3's PPO), the SB3-named ``algo_kwargs`` map to
RLlib's (``n_steps`` per runner -> train batch, ``batch_size`` -> minibatch, ``n_epochs``,
``learning_rate``, ``gamma``, ``gae_lambda``, ``clip_range``, ``ent_coef``, ``vf_coef``,
``max_grad_norm``); others are rejected.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents.agent_file import AGENT_SUFFIX, AgentFileError, save_mlp_agent, versions
from agents.config import TrainConfig, load_train_config, validate
from agents.mlp_policy import MlpAgent
from agents.rllib_export import export_gap, export_module
from agents.train import (
    TRAIN_SEEDS,
    SeedRangeWrapper,
    check_train_args,
    command_line,
    make_wrapped_env,
    write_json,
)
from octscan_env.config import from_dict
from octscan_env.errors import ConfigError

RLLIB_ALGOS = ("ppo",)
ENV_NAME = "octscan_residual"  # the env creator's name in Ray's registry
EXPORT_TOL = 1e-5  # max |action difference| between the exported MLP and RLlib
# SB3 PPO keyword -> PPOConfig.training keyword
PPO_KEYS = {
    "learning_rate": "lr",
    "batch_size": "minibatch_size",
    "n_epochs": "num_epochs",
    "gamma": "gamma",
    "gae_lambda": "lambda_",
    "clip_range": "clip_param",
    "ent_coef": "entropy_coeff",
    "vf_coef": "vf_loss_coeff",
    "max_grad_norm": "grad_clip",
}


def make_env(env_id: str, cfg: TrainConfig, seed: int) -> gym.Env:
    """The env an env runner steps: residual features (flat, key order), training seeds only."""
    env = SeedRangeWrapper(make_wrapped_env(env_id, cfg), *TRAIN_SEEDS, seed=seed)
    return gym.wrappers.FlattenObservation(env)


def env_creator(ctx: Any) -> gym.Env:
    """RLlib env creator: ``ctx`` (an ``EnvContext``) holds ``env_id``, ``cfg`` and ``seed``."""
    idx = [
        int(ctx["seed"]),
        int(getattr(ctx, "worker_index", 0)),
        int(getattr(ctx, "vector_index", 0)),
    ]
    stream = int(np.random.SeedSequence(idx).generate_state(1)[0])  # per-runner seed stream
    return make_env(ctx["env_id"], from_dict(TrainConfig, ctx["cfg"]), stream)


def ppo_training_kwargs(cfg: TrainConfig, num_env_runners: int) -> dict[str, Any]:
    """``PPOConfig.training`` keywords from the SB3-named ``algo_kwargs``."""
    kw = dict(cfg.algo_kwargs)
    bad = sorted(set(kw) - set(PPO_KEYS) - {"n_steps"})
    if bad:
        raise ConfigError(
            f"algo_kwargs {bad} are not supported by the rllib engine; use {sorted(PPO_KEYS)} "
            "or n_steps"
        )
    out = {PPO_KEYS[k]: v for k, v in kw.items() if k in PPO_KEYS}
    out["train_batch_size_per_learner"] = int(kw.get("n_steps", 1024)) * max(1, num_env_runners)
    if out.get("minibatch_size", 0) > out["train_batch_size_per_learner"]:  # RLlib's own check,
        raise ConfigError(  # made here, before Ray starts
            f"algo_kwargs batch_size {out['minibatch_size']} is larger than the train batch "
            f"(n_steps x env runners = {out['train_batch_size_per_learner']}); lower it or raise "
            "n_steps"
        )
    return out


def hidden_layers(cfg: TrainConfig) -> list[int]:
    """The actor's hidden layer sizes from ``policy_kwargs.net_arch`` (list, or ``{"pi": ...}``)."""
    pk = dict(cfg.policy_kwargs)
    bad = sorted(set(pk) - {"net_arch"})
    if bad:
        raise ConfigError(f"policy_kwargs {bad} are not supported by the rllib engine")
    arch = pk.get("net_arch", [64, 64])
    if isinstance(arch, dict):
        arch = arch.get("pi", [64, 64])
    if not (isinstance(arch, list | tuple) and all(isinstance(n, int) and n >= 1 for n in arch)):
        raise ConfigError(f"policy_kwargs.net_arch must be a list of ints, got {arch!r}")
    return [int(n) for n in arch]


def ppo_config(
    env_id: str, cfg: TrainConfig, num_env_runners: int, seed: int, num_envs_per_env_runner: int = 1
) -> Any:
    """The ``PPOConfig`` of a run (RLlib's new API stack, default RLModule)."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.tune.registry import register_env

    register_env(ENV_NAME, env_creator)
    model = DefaultModelConfig(
        fcnet_hiddens=hidden_layers(cfg), fcnet_activation="tanh", vf_share_layers=False
    )
    return (
        PPOConfig()
        .environment(ENV_NAME, env_config={"env_id": env_id, "cfg": cfg.to_dict(), "seed": seed})
        .env_runners(
            num_env_runners=num_env_runners, num_envs_per_env_runner=num_envs_per_env_runner
        )
        .training(**ppo_training_kwargs(cfg, num_env_runners))
        .rl_module(model_config=model)
        .debugging(seed=seed)
    )


def sample_observations(env_id: str, cfg: TrainConfig, n: int, seed: int) -> list[dict]:
    """``n`` Dict observations of the zero-residual policy on training-range episodes."""
    env = SeedRangeWrapper(make_wrapped_env(env_id, cfg), *TRAIN_SEEDS, seed=seed)
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    while len(out) < n:
        obs, _, terminated, truncated, _ = env.step(zero)
        if terminated or truncated:
            obs, _ = env.reset()
        out.append(obs)
    env.close()
    return out


def init_near_zero(algo: Any, gain: float) -> None:
    """Scale the pi head's output layer by ``gain`` (zero bias): the start policy ~ the QP servo."""
    import torch
    from ray.rllib.core import DEFAULT_MODULE_ID

    def _scale(learner: Any) -> None:
        last = [
            m
            for m in learner.module[DEFAULT_MODULE_ID].pi.modules()
            if isinstance(m, torch.nn.Linear)
        ][-1]
        with torch.no_grad():
            last.weight.mul_(gain)
            last.bias.zero_()

    algo.learner_group.foreach_learner(_scale)
    algo.env_runner_group.sync_weights(
        from_worker_or_learner_group=algo.learner_group, inference_only=True
    )


def start_ray(ray_address: str | None, num_env_runners: int) -> bool:
    """Connect to ``ray_address`` (default: ``$RAY_ADDRESS``), or start a local Ray sized for the
    runners (+1 for the learner); ``False`` when Ray was already running (then left running)."""
    import ray

    if ray.is_initialized():
        return False
    ray_address = ray_address or os.environ.get("RAY_ADDRESS") or None
    if ray_address is None:
        ray.init(  # "local": a new instance, even when a cluster runs on this machine
            address="local",
            num_cpus=num_env_runners + 1,
            include_dashboard=False,
            log_to_driver=False,
        )
    else:
        ray.init(address=ray_address, log_to_driver=False)
    return True


def _learn(algo: Any, timesteps: int) -> tuple[int, list[list[float]]]:
    """``algo.train()`` until ``timesteps`` env steps are sampled; ``(steps, curve)`` with the
    curve as ``[steps, mean episode return]`` rows (NaN-free: iterations without an episode end
    are left out)."""
    from ray.rllib.utils.metrics import (
        ENV_RUNNER_RESULTS,
        EPISODE_RETURN_MEAN,
        NUM_ENV_STEPS_SAMPLED_LIFETIME,
    )

    steps, curve = 0, []
    while steps < timesteps:
        res = algo.train()
        runners = res.get(ENV_RUNNER_RESULTS, {})
        steps = int(
            runners.get(NUM_ENV_STEPS_SAMPLED_LIFETIME, res.get(NUM_ENV_STEPS_SAMPLED_LIFETIME, 0))
        )
        ret = runners.get(EPISODE_RETURN_MEAN)
        if ret is not None and np.isfinite(ret):
            curve.append([steps, round(float(ret), 3)])
    return steps, curve


def _metadata(
    env_id: str, cfg: TrainConfig, call: dict[str, Any], steps: int, wall: float
) -> dict[str, Any]:
    import ray

    return {
        "engine": "rllib",
        "algo": call["algo"],
        "env_id": env_id,
        "residual": cfg.residual,
        "scale": cfg.scale,
        "residual_penalty": cfg.residual_penalty,
        "env_kwargs": cfg.to_dict()["env_kwargs"],
        "servo_kwargs": cfg.to_dict()["servo_kwargs"],
        "train_config": cfg.to_dict(),
        "seed": call["seed"],
        "num_env_runners": call["num_env_runners"],
        "ray_address": call["ray_address"],
        "train_seeds": list(TRAIN_SEEDS),
        "command": command_line(),
        "timesteps": steps,
        "wall_time_s": round(wall, 1),
        "steps_per_s": round(steps / wall, 1) if wall > 0 else None,
        "call": call,
        "versions": {**versions(), "ray": ray.__version__},
    }


def _train_and_export(
    config: Any, cfg: TrainConfig, call: dict[str, Any], out: Path, name: str
) -> Path:
    """Build the algorithm (env-runner actors), train, export; the wall time includes the build."""
    t0 = time.perf_counter()
    trainer = config.build_algo()
    try:
        init_near_zero(trainer, cfg.init_gain)
        steps, curve = _learn(trainer, call["timesteps"])
        wall = time.perf_counter() - t0
        meta = _metadata(call["env_id"], cfg, call, steps, wall) | {"curve": curve}
        return _export(trainer.get_module(), call["env_id"], cfg, call["seed"], out, name, meta)
    finally:
        trainer.stop()


def train_rllib(
    algo: str = "ppo",
    env_id: str = "OCTScanBacklash-v0",
    timesteps: int = 50_000,
    num_env_runners: int = 2,
    ray_address: str | None = None,
    config_path: str | Path | None = None,
    out_dir: str | Path = "runs",
    seed: int = 0,
    name: str | None = None,
    num_envs_per_env_runner: int = 1,
) -> Path:
    """Train with RLlib and write ``<name>.agent.zip`` (``policy_format: "mlp"``) and
    ``<name>.json`` (training command, wall time, engine ``"rllib"``, return curve, export
    check) under ``out_dir``; returns the agent archive's path. Ray is shut down afterwards
    when this call started it."""
    if algo not in RLLIB_ALGOS:
        raise ValueError(f"the rllib engine supports algo {list(RLLIB_ALGOS)}, got {algo!r}")
    if num_env_runners < 0:
        raise ValueError(f"num_env_runners must be >= 0, got {num_env_runners}")
    check_train_args(algo, timesteps, num_envs_per_env_runner, seed, engine="rllib")
    if Path(out_dir).exists() and not Path(out_dir).is_dir():
        raise ConfigError(f"out_dir {out_dir} exists and is not a directory")
    cfg = load_train_config(config_path, algo)
    validate(cfg, algo, env_id, n_envs=num_envs_per_env_runner)
    if cfg.flat_features:
        raise ConfigError(
            "flat_features is an SB3-engine setting; the rllib engine always flattens the "
            "features itself: remove it from the config"
        )
    # config errors before Ray starts
    config = ppo_config(env_id, cfg, num_env_runners, seed, num_envs_per_env_runner)
    kind = "residual" if cfg.residual else "pure"
    name = name or f"{kind}_{algo}_rllib_{env_id.split('-')[0].lower()}"
    call = {
        "algo": algo,
        "env_id": env_id,
        "timesteps": timesteps,
        "seed": seed,
        "config_path": None if config_path is None else str(config_path),
        "num_env_runners": num_env_runners,
        "num_envs_per_env_runner": num_envs_per_env_runner,
        "ray_address": ray_address,
    }
    started = start_ray(ray_address, num_env_runners)
    try:
        return _train_and_export(config, cfg, call, Path(out_dir), name)
    finally:
        if started:
            import ray

            ray.shutdown()


def _export(
    module: Any,
    env_id: str,
    cfg: TrainConfig,
    seed: int,
    out: Path,
    name: str,
    meta: dict[str, Any],
) -> Path:
    """Write the archive + JSON after checking the MLP copy against RLlib (nothing on failure)."""
    obs = sample_observations(env_id, cfg, 100, seed)
    env = make_wrapped_env(env_id, cfg)
    obs_space, act_space = env.observation_space, env.action_space
    env.close()
    net, mlp = export_module(module, int(act_space.shape[0]))
    agent = MlpAgent(net, list(obs_space.spaces), obs_space, act_space, mlp["output"])
    gap = export_gap(module, agent, obs)
    if not gap <= EXPORT_TOL:
        raise AgentFileError(
            f"the exported MLP differs from RLlib's actions by {gap:.3g} > {EXPORT_TOL}"
        )
    meta = meta | {"export_check": {"observations": len(obs), "max_abs_action_diff": gap}}
    meta["feature_keys"] = list(obs_space.spaces)
    out.mkdir(parents=True, exist_ok=True)
    path = save_mlp_agent(net, mlp, obs_space, act_space, out / f"{name}{AGENT_SUFFIX}", meta)
    write_json(out / f"{name}.json", meta)
    return path


def check_rllib_args(args: Any) -> None:
    """The ``train`` arguments the rllib engine cannot take (before any other check)."""
    if args.algo not in RLLIB_ALGOS:
        raise ConfigError(f"--engine rllib trains {list(RLLIB_ALGOS)}; pass --algo ppo")
    if args.resume is not None:
        raise ConfigError("--resume is not supported with --engine rllib")


def cmd_train_rllib(args: Any) -> int:
    """``octscan train --engine rllib ...`` (the ``train`` subcommand's parsed arguments, after
    :func:`check_rllib_args` and the command's preflight, :mod:`agents.cli.training`)."""
    path = train_rllib(
        algo=args.algo,
        env_id=args.env,
        timesteps=args.timesteps,
        num_env_runners=args.num_env_runners,
        ray_address=args.ray_address,
        config_path=args.config,
        out_dir=args.out,
        seed=args.seed,
        num_envs_per_env_runner=args.n_envs,
    )
    print(f"saved {path}")
    return 0


__all__ = [
    "RLLIB_ALGOS",
    "check_rllib_args",
    "cmd_train_rllib",
    "env_creator",
    "ppo_config",
    "train_rllib",
]
