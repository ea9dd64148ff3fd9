"""Behaviour cloning from a Minari demonstration dataset into a safe ``.agent.zip``.

The clone is a *pure* policy (no QP servo at run time): an SB3 PPO ``MultiInputPolicy`` whose
deterministic action (the Gaussian mean) is regressed, by mean squared error, on the
demonstrator's action ``dq / dq_max`` (clipped to ``[-1, 1]``), from the agent features of
:class:`agents.residual.ResidualFeatures` (``with_base_action=False``), recomputed by replaying
every episode's raw observations in order (``play_state`` depends on the command history). At
run time :class:`agents.residual.ResidualPolicy` with ``residual=False`` applies
``dq = clip(a * dq_max)``: exactly the action the clone was fitted to. The value head is unused
(left untrained). Saved with metadata ``algo: "bc"``, ``policy_algo: "ppo"``.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents.residual import ResidualFeatures, ResidualWrapper


def episode_arrays(
    episodes: Iterable[tuple[Iterable[dict[str, np.ndarray]], np.ndarray]], env: gym.Env
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """``(features, targets)`` of episodes given as (raw observations in order, actions ``(T, 5)``):
    agent features ``{key: (N, d)}`` and actions ``dq / dq_max`` clipped to [-1, 1], ``(N, 5)``."""
    feats = ResidualFeatures(env, with_base_action=False)
    rows: dict[str, list[np.ndarray]] = {k: [] for k in feats.space.spaces}
    targets: list[np.ndarray] = []
    for observations, actions in episodes:
        feats.reset()
        for o in observations:
            for k, v in feats(o).items():
                rows[k].append(v)
        targets.append(np.clip(np.asarray(actions, dtype=float) / feats.dq_max, -1.0, 1.0))
    if not targets:
        raise ValueError("no episode to learn from")
    x = {k: np.stack(v).astype(np.float32) for k, v in rows.items()}
    return x, np.concatenate(targets).astype(np.float32)


def dataset_arrays(dataset: Any, env: gym.Env) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """:func:`episode_arrays` of a Minari dataset (observations ``{key: (T + 1, d)}``)."""

    def steps(ep: Any) -> Iterable[dict[str, np.ndarray]]:
        return (
            {k: np.asarray(v[t]) for k, v in ep.observations.items()}
            for t in range(len(ep.actions))
        )

    return episode_arrays(((steps(ep), ep.actions) for ep in dataset.iterate_episodes()), env)


def new_model(env: gym.Env, net_arch: tuple[int, ...], seed: int) -> Any:
    """An untrained SB3 PPO model whose policy is the clone (pure features of ``env``)."""
    from stable_baselines3 import PPO

    return PPO(
        "MultiInputPolicy",
        ResidualWrapper(env, residual=False),
        policy_kwargs={"net_arch": list(net_arch)},
        device="cpu",
        seed=seed,
    )


def fit(
    policy: Any,
    x: dict[str, np.ndarray],
    y: np.ndarray,
    epochs: int,
    batch_size: int,
    lr: float,
    seed: int,
) -> list[float]:
    """Adam on the MSE of the policy's deterministic action; returns the loss of every epoch."""
    import torch
    from tqdm.auto import tqdm

    gen = torch.Generator().manual_seed(seed)
    xt = {k: torch.as_tensor(v) for k, v in x.items()}
    yt = torch.as_tensor(y)
    params = [
        *policy.features_extractor.parameters(),
        *policy.mlp_extractor.policy_net.parameters(),
        *policy.action_net.parameters(),
    ]
    opt = torch.optim.Adam(params, lr=lr)
    policy.set_training_mode(True)
    losses = []
    n = len(yt)
    bar = tqdm(range(epochs), desc="bc epochs", leave=False)
    for _ in bar:
        perm = torch.randperm(n, generator=gen)
        total = 0.0
        for i in range(0, n, batch_size):
            idx = perm[i : i + batch_size]
            latent = policy.mlp_extractor.forward_actor(
                policy.extract_features({k: v[idx] for k, v in xt.items()})
            )
            loss = torch.nn.functional.mse_loss(policy.action_net(latent), yt[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
        losses.append(total / n)
        bar.set_postfix(mse=f"{losses[-1]:.4f}")
    policy.set_training_mode(False)
    return losses


def check_agent_output(out: str | Path) -> None:
    """``out`` names an agent file (``PATH.agent.zip``) or a directory: a ``.zip`` name without
    ``.agent.zip`` is refused (it would become a directory), as an existing non-directory."""
    from agents.agent_file import AGENT_SUFFIX

    p = Path(out).expanduser()
    if p.name.endswith(AGENT_SUFFIX):
        return
    if p.suffix.lower() == ".zip":
        raise ValueError(
            f"--out {out}: an agent file name must end in {AGENT_SUFFIX} (e.g. "
            f"{p.name.removesuffix(p.suffix)}{AGENT_SUFFIX}); or give a directory"
        )
    if p.exists() and not p.is_dir():
        raise ValueError(
            f"--out {out}: exists and is not a directory (give a directory or PATH{AGENT_SUFFIX})"
        )


def agent_output(out: str | Path, env_id: str, prefix: str = "bc") -> Path:
    """The file an imitation run writes: ``out`` itself when it ends in ``.agent.zip``, else
    ``out/<prefix>_<env>.agent.zip`` (``out`` a directory)."""
    from agents.agent_file import AGENT_SUFFIX

    check_agent_output(out)
    p = Path(out).expanduser()
    if p.name.endswith(AGENT_SUFFIX):
        return p
    return p / f"{prefix}_{env_id.removesuffix('-v0').lower()}{AGENT_SUFFIX}"


def train_bc(
    dataset_name: str,
    out: str | Path,
    epochs: int = 30,
    batch_size: int = 256,
    lr: float = 1e-3,
    net_arch: tuple[int, ...] = (256, 256),
    seed: int = 0,
    command: str | None = None,
    threads: int = 1,
) -> Path:
    """Clone the dataset's policy; writes ``out`` (a directory -> ``DIR/bc_<env>.agent.zip``)."""
    import minari
    import torch

    from agents.agent_file import save_agent

    check_agent_output(out)  # before any work
    t0 = time.perf_counter()
    torch.manual_seed(seed)
    torch.set_num_threads(threads)  # a small MLP: more threads only contend on a shared machine
    ds = minari.load_dataset(dataset_name)
    env = ds.recover_environment()
    env_id = env.spec.id if env.spec is not None else "unknown"
    x, y = dataset_arrays(ds, env)
    model = new_model(env, net_arch, seed)
    losses = fit(model.policy, x, y, epochs, batch_size, lr, seed)
    p = agent_output(out, env_id)
    meta = {
        "algo": "bc",
        "env_id": env_id,
        "env_kwargs": dict(env.spec.kwargs) if env.spec is not None else {},
        "residual": False,
        "scale": 1.0,
        "dataset": dataset_name,
        "dataset_episodes": int(ds.total_episodes),
        "samples": len(y),
        "epochs": epochs,
        "batch_size": batch_size,
        "lr": lr,
        "seed": seed,
        "final_mse": losses[-1],
        "wall_time_s": time.perf_counter() - t0,
        "command": command,
    }
    env.close()
    return save_agent(model, p, meta)


__all__ = [
    "agent_output",
    "check_agent_output",
    "dataset_arrays",
    "episode_arrays",
    "fit",
    "new_model",
    "train_bc",
]
