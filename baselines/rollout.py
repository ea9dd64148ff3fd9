"""The one rollout loop: any :class:`Policy` on any octscan env, per-step errors recorded."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from octscan_env.config.base import require_int
from octscan_env.errors import ConfigError

METRICS = ("orientation", "image_px", "depth_mm", "position_mm")
TRACE_KEYS = ("tip", "target", "tip_px", "target_px_ck", "camera", "axis", "q", "tip_depth")


@runtime_checkable
class Policy(Protocol):
    """stable-baselines3's ``predict`` protocol (as its ``PolicyPredictor``); every policy here
    (QP servo, inverse backlash, residual agents, random) follows it. A ``reset()`` method, when
    present, is called at the start of every episode."""

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]: ...


class StepHooks(Protocol):
    """Callbacks of :func:`run_episode` around every step."""

    def before_step(self, env: gym.Env, step: int) -> None: ...

    def after_step(self, env: gym.Env, info: dict[str, Any]) -> None: ...


class ZeroPolicy:
    """Always the zero action (e.g. a zero residual on top of a wrapped base policy)."""

    def __init__(self, shape: tuple[int, ...] = (5,)) -> None:
        self.shape = shape

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        return np.zeros(self.shape, dtype=np.float32), state


class RandomPolicy:
    """Uniform random actions from the env's action space, seeded; ``predict()`` protocol.

    The observation is ignored (any value is accepted), except that a batch (a Dict whose
    ``q`` is ``(N, 5)``, from a vector env) gets ``N`` actions."""

    def __init__(self, action_space: gym.spaces.Box, seed: int | None = None) -> None:
        self.action_space = action_space
        self.rng = np.random.default_rng(seed)

    def reset(self) -> None:
        pass

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        lo, hi = self.action_space.low, self.action_space.high
        q = observation.get("q") if isinstance(observation, Mapping) else None
        q = None if q is None else np.asarray(q)
        size = (q.shape[0], *lo.shape) if q is not None and q.ndim >= 2 else None  # batch: (N, 5)
        return self.rng.uniform(lo, hi, size).astype(np.float32), state


@dataclass
class EpisodeRecord:
    """One episode: per-step errors (tracking phase flagged) and, optionally, trajectories for figures."""

    seed: int
    steps: int = 0
    errors: dict[str, list[float]] = field(
        default_factory=lambda: {k: [] for k in (*METRICS, "depth_signed_mm")}
    )
    tracking: list[bool] = field(default_factory=list)
    coverage: float = 0.0
    finished: bool = False
    success: bool = False  # info["is_success"] at the end: finished, covered, no violation
    safety_violations: int = 0
    max_indentation: float = 0.0
    max_shaft_penetration: float = 0.0  # [mm] deepest point of the whole instrument
    max_commanded_penetration: float = 0.0  # [mm] deepest commanded, before the contact model
    visibility_relaxed: int = 0
    reward: float = 0.0
    trace: dict[str, list[Any]] = field(default_factory=dict)

    def tracking_errors(self, key: str) -> np.ndarray:
        e = np.asarray(self.errors[key])
        return e[np.asarray(self.tracking, dtype=bool)] if len(e) else e


def run_episode(
    env: gym.Env,
    policy: Policy,
    seed: int,
    record: bool = False,
    max_steps: int | None = None,
    hooks: StepHooks | None = None,
) -> EpisodeRecord:
    """Roll one episode out with ``policy``: the one rollout loop of the project.

    ``record`` keeps the trajectories needed by the figures; ``hooks`` sees every step (reports
    that collect more than the errors, or inject disturbances). ``max_steps`` (an int >= 1)
    ends the episode after that many steps; None: at the env's own end.
    """
    if max_steps is not None:
        require_int("max_steps", max_steps)
        if max_steps < 1:
            raise ConfigError(
                f"max_steps must be >= 1 (or None: run to the episode's end), got {max_steps}"
            )
    obs, _ = env.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset()
    base = env.unwrapped
    rec = EpisodeRecord(seed=seed)
    if record:
        rec.trace = {k: [] for k in TRACE_KEYS}
    start = True
    while True:
        if hooks is not None:
            hooks.before_step(env, rec.steps)
        action, _ = policy.predict(obs, episode_start=np.array([start]), deterministic=True)
        start = False
        obs, reward, terminated, truncated, info = env.step(action)
        rec.steps += 1
        rec.reward += float(reward)
        err = info["errors"]
        for k in rec.errors:
            rec.errors[k].append(float(err[k]))
        rec.tracking.append(bool(info["tracking"]))
        rec.safety_violations += int(info["safety_violation"])
        rec.max_indentation = max(rec.max_indentation, float(info["indentation_mm"]))
        rec.max_shaft_penetration = max(
            rec.max_shaft_penetration, float(info["shaft_penetration_mm"])
        )
        rec.max_commanded_penetration = max(
            rec.max_commanded_penetration, float(info["commanded_penetration_mm"])
        )
        rec.visibility_relaxed += int(
            getattr(policy, "last_info", {}).get("visibility_relaxed", False)
        )
        if hooks is not None:
            hooks.after_step(env, info)
        if record:
            s = base.state
            idx = info["target_index"]
            td = base.task.targets[idx]
            rec.trace["tip"].append(s.tip.copy())
            rec.trace["target"].append(td.copy())
            rec.trace["tip_px"].append(np.array(base.kin.project_point(s.tip_ck)))
            rec.trace["target_px_ck"].append(np.array(base.kin.project_point(td - s.camera)))
            rec.trace["camera"].append(s.camera[:2].copy())
            rec.trace["axis"].append(s.tip - 8.0 * s.direction)
            rec.trace["q"].append(s.q_true.copy())
            rec.trace["tip_depth"].append(float(s.tip_ck[2]))
        if terminated or truncated or (max_steps is not None and rec.steps >= max_steps):
            rec.coverage = float(info["coverage"])
            rec.finished = bool(info["path_finished"])
            rec.success = bool(info["is_success"])
            break
    return rec


def evaluate(
    make_env: Callable[[], gym.Env],
    make_policy: Callable[[gym.Env], Policy],
    episodes: int,
    seed: int,
    progress: bool = True,
    desc: str = "episodes",
) -> tuple[dict[str, Any], list[EpisodeRecord]]:
    """Evaluate over ``episodes`` seeded episodes (seeds ``seed, seed + 1, ...``): summary, records."""
    for name, v in (("episodes", episodes), ("seed", seed)):
        require_int(name, v)
    if episodes < 1:
        raise ConfigError(f"episodes must be >= 1, got {episodes}")
    if seed < 0:
        raise ConfigError(f"seed must be >= 0, got {seed}")
    if not (callable(make_env) and callable(make_policy)):
        raise ConfigError(
            "make_env and make_policy must be callables (e.g. lambda: gym.make(ID) and "
            "QPVisualServo.from_env), got "
            f"{type(make_env).__name__} and {type(make_policy).__name__}"
        )
    from tqdm.auto import tqdm

    env = make_env()
    policy = make_policy(env)
    records = [
        run_episode(env, policy, seed + i)
        for i in tqdm(range(episodes), desc=desc, disable=not progress, leave=False)
    ]
    env.close()
    from baselines.metrics import summarize

    return summarize(records), records
