"""Demonstrations as Minari datasets: any policy's episodes through the one rollout loop.

``collect_dataset`` wraps the env in Minari's ``DataCollector`` and rolls the policy out with
:func:`baselines.rollout.run_episode`; the dataset holds the raw env observations, the actions
(physical joint increments), rewards, terminations/truncations and, as infos, the per-step errors
of ``info["errors"]`` as flat float keys (``ep.infos["image_px"]``: ``(T + 1,)``, NaN at reset,
where the env reports none; flat because Minari 0.5's arrow reader does not rebuild nested info
dicts). Datasets go to
``MINARI_DATASETS_PATH`` (default ``~/.minari/datasets``), stored in Minari's arrow format.

Seeds: demonstrations are training data, so they must come from the training range
(``agents.train.TRAIN_SEEDS``, ``[0, 9000)``); the default :data:`DEMO_SEED` = 5000 leaves 4000
episodes before the validation seeds. Held-out seeds (``>= 9000``: validation, evaluation and the
benchmark suite) are refused.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from baselines.rollout import Policy, run_episode

DEMO_SEED = 5_000  # first env seed of a demonstration dataset (inside the training range)
ERROR_KEYS = ("orientation", "image_px", "depth_mm", "depth_signed_mm", "position_mm", "gap_mm")


def error_info(info: dict[str, Any]) -> dict[str, float]:
    """``info["errors"]`` as floats of fixed keys (NaN where absent)."""
    err = info.get("errors", {})
    return {k: float(err.get(k, np.nan)) for k in ERROR_KEYS}


def _callback_class() -> type:
    from minari import StepDataCallback

    class ErrorsStepData(StepDataCallback):
        """Keep only the errors of the infos (Minari needs infos of one fixed structure)."""

        def __call__(self, env: gym.Env, **kwargs: Any) -> Any:
            data = super().__call__(env, **kwargs)
            data["info"] = error_info(kwargs.get("info") or {})
            return data

    return ErrorsStepData


def check_demo_seeds(seed: int, episodes: int) -> None:
    """Demonstration seeds must lie in the training range (never a held-out seed)."""
    from agents.train import TRAIN_SEEDS

    lo, hi = TRAIN_SEEDS
    if seed < lo or seed + episodes > hi:
        raise ValueError(
            f"demonstration seeds [{seed}, {seed + episodes}) must lie in the training range "
            f"[{lo}, {hi}); validation, evaluation and benchmark seeds are held out"
        )


def check_dataset_id(name: str) -> None:
    """Raise ``ValueError`` unless ``name`` is a Minari id ``NAMESPACE/NAME-vN`` (namespace
    optional, at least 2 characters) that no local dataset uses yet: checked before any episode
    is rolled out, so a bad name does not cost the collection."""
    import os

    from minari.dataset.minari_dataset import parse_dataset_id
    from minari.storage.datasets_root_dir import get_dataset_path

    hint = "e.g. octscan/backlash-qp-v0 (namespace optional, at least 2 characters)"
    try:
        parse_dataset_id(name)
    except (TypeError, ValueError):  # minari raises TypeError on a missing version
        raise ValueError(
            f"--name {name!r} is not a Minari dataset id NAMESPACE/NAME-vN, {hint}"
        ) from None
    path = get_dataset_path(name)
    if os.path.exists(path):
        raise ValueError(
            f"a Minari dataset {name!r} already exists at {path}; pick another name or version, "
            "or delete it (minari delete)"
        )


def collect_dataset(
    env_id: str,
    make_policy: Callable[[gym.Env], Policy],
    episodes: int,
    name: str,
    seed: int = DEMO_SEED,
    env_kwargs: dict[str, Any] | None = None,
    algorithm_name: str | None = None,
    progress: bool = True,
) -> Any:
    """Roll ``episodes`` seeded episodes (``seed, seed + 1, ...``) out into Minari dataset ``name``.

    Returns the ``minari.MinariDataset``; ``name`` is ``NAMESPACE/NAME-vN`` (Minari's id syntax).
    """
    import minari
    from minari import DataCollector
    from tqdm.auto import tqdm

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    check_demo_seeds(seed, episodes)
    check_dataset_id(name)
    env = DataCollector(
        gym.make(env_id, **(env_kwargs or {})),
        step_data_callback=_callback_class(),
        record_infos=True,
        data_format="arrow",
    )
    policy = make_policy(env)
    for i in tqdm(range(episodes), desc=f"dataset {name}", disable=not progress, leave=False):
        rec = run_episode(env, policy, seed + i)
        if rec.steps == 0:
            raise RuntimeError(f"episode with seed {seed + i} has no step")
    ds = env.create_dataset(
        dataset_id=name,
        algorithm_name=algorithm_name,
        author="octscan developers",
        code_permalink="https://github.com/octscan/octscan",
        description=f"{algorithm_name or 'policy'} on {env_id}, env seeds {seed}..{seed + episodes - 1}",
    )
    env.close()
    if not isinstance(ds, minari.MinariDataset):  # pragma: no cover - minari API guard
        raise TypeError(f"minari returned {type(ds).__name__}")
    return ds


__all__ = [
    "DEMO_SEED",
    "ERROR_KEYS",
    "check_dataset_id",
    "check_demo_seeds",
    "collect_dataset",
    "error_info",
]
