"""DAgger on top of behaviour cloning: the clone's own states, labelled by the QP servo.

Plain BC (:mod:`agents.bc`) only sees the demonstrator's states and drifts where it has never
been (compounding error). DAgger (Ross et al., 2011) rolls the current clone out, asks the
expert (the QP servo, run beside it on the same observations) what it would have done in every
visited state, adds those labels to the data and refits. Rounds of rollouts use training seeds
after the demonstrations' (:data:`DAGGER_SEED`, checked against the training range).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents.bc import (
    agent_output,
    check_agent_output,
    dataset_arrays,
    episode_arrays,
    fit,
    new_model,
)
from agents.dataset import check_demo_seeds

DAGGER_SEED = 6_000  # first env seed of the DAgger rollouts (training range, after the demos)


class LabellingPolicy:
    """Acts with ``learner``; records every observation with ``expert``'s action for it."""

    def __init__(self, learner: Any, expert: Any) -> None:
        self.learner = learner
        self.expert = expert
        self.episodes: list[tuple[list[dict[str, np.ndarray]], list[np.ndarray]]] = []

    def reset(self) -> None:
        self.learner.reset()
        self.expert.reset()
        self.episodes.append(([], []))

    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        label, _ = self.expert.predict(observation)
        obs, labels = self.episodes[-1]
        obs.append({k: np.array(v) for k, v in observation.items()})
        labels.append(np.asarray(label, dtype=float))
        return self.learner.predict(observation, state, episode_start, deterministic)


def dagger_round(model: Any, env: gym.Env, episodes: int, seed: int) -> tuple[dict, np.ndarray]:
    """Roll the clone out on ``episodes`` seeds; the visited states with the QP's labels."""
    from agents.residual import ResidualPolicy
    from baselines.rollout import run_episode
    from baselines.servo import QPVisualServo

    check_demo_seeds(seed, episodes)
    pol = LabellingPolicy(
        ResidualPolicy(model, env, scale=1.0, residual=False), QPVisualServo.from_env(env)
    )
    for i in range(episodes):
        run_episode(env, pol, seed + i)
    return episode_arrays(((o, np.stack(a)) for o, a in pol.episodes), env)


def train_dagger(
    dataset_name: str,
    out: str | Path,
    rounds: int = 3,
    episodes: int = 40,
    epochs: int = 30,
    round_epochs: int = 10,
    seed: int = 0,
    command: str | None = None,
    batch_size: int = 256,
    lr: float = 1e-3,
) -> Path:
    """BC on the dataset, then ``rounds`` DAgger rounds of ``episodes`` rollouts each (every fit
    with minibatches of ``batch_size`` and Adam's ``lr``); writes ``out`` (a directory ->
    ``DIR/dagger_<env>.agent.zip``)."""
    import minari
    import torch
    from tqdm.auto import tqdm

    from agents.agent_file import save_agent

    check_agent_output(out)  # before any work
    t0 = time.perf_counter()
    torch.manual_seed(seed)
    torch.set_num_threads(1)
    ds = minari.load_dataset(dataset_name)
    env = ds.recover_environment()
    x, y = dataset_arrays(ds, env)
    model = new_model(env, (256, 256), seed)
    losses = fit(model.policy, x, y, epochs, batch_size, lr, seed)
    for r in tqdm(range(rounds), desc="dagger rounds", leave=False):
        xr, yr = dagger_round(model, env, episodes, DAGGER_SEED + r * episodes)
        x = {k: np.concatenate([x[k], xr[k]]) for k in x}
        y = np.concatenate([y, yr])
        losses = fit(model.policy, x, y, round_epochs, batch_size, lr, seed + r + 1)
    meta = {
        "algo": "bc",
        "imitation": "dagger",
        "env_id": env.spec.id,
        "residual": False,
        "scale": 1.0,
        "dataset": dataset_name,
        "dagger_rounds": rounds,
        "dagger_episodes_per_round": episodes,
        "dagger_seeds": [DAGGER_SEED, DAGGER_SEED + rounds * episodes - 1],
        "samples": len(y),
        "epochs": epochs,
        "round_epochs": round_epochs,
        "batch_size": batch_size,
        "lr": lr,
        "final_mse": losses[-1],
        "seed": seed,
        "wall_time_s": time.perf_counter() - t0,
        "command": command,
    }
    path = agent_output(out, env.spec.id, prefix="dagger")
    env.close()
    return save_agent(model, path, meta)


__all__ = ["DAGGER_SEED", "LabellingPolicy", "dagger_round", "train_dagger"]
