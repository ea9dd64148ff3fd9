"""The benchmark protocol: a fixed suite of named tasks on fixed held-out seed ranges.

Seed plan of the project (env seeds):

==================  ================  =====================================================
range               used by           note
==================  ================  =====================================================
``[0, 9000)``       training          ``agents.train.TRAIN_SEEDS``; demonstrations
                                      (``octscan dataset``) default to ``[5000, ...)``
``[9000, 10000)``   validation        the EvalCallback of training
``[10000, 20000)``  evaluation        ``octscan evaluate`` / ``octscan results``
``[20000, 25000)``  this benchmark    :data:`TASKS`, 1000 seeds per task; training refuses
                                      every seed ``>= 10000``
==================  ================  =====================================================

Every task runs ``episodes`` episodes on seeds ``task.seed, task.seed + 1, ...`` through
:func:`baselines.rollout.evaluate` and reports per-episode means with 95 % t-intervals
(:func:`baselines.metrics.episode_row` / :func:`~baselines.metrics.aggregate`).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import gymnasium as gym

if TYPE_CHECKING:
    from baselines.rollout import Policy

# the paper's servo + adaptive inverse backlash (estimated widths) + the image filter: the
# classical, non-privileged compensator under the shipped residual agent (its base policy)
ADAPTIVE_INVERSE = ("adaptive_inverse_filtered", {"safety": False})
# the paper's servo on the play-aware joint and image estimate + the inverse feed-forward
# (baselines.play_estimator; no privileged information)
PLAY_ESTIMATOR = ("play_estimator", {"safety": False})
# the same with the fused image measurement (tip_px averaged in, the board camera filtered; see
# baselines.play_estimator; camera_gain 0.3-0.5 measure alike on the selection seeds)
PLAY_ESTIMATOR_FUSED = ("play_estimator", {"safety": False, "tip_fusion": True, "camera_gain": 0.4})
# our safe servo (the default, with its safety layer) on the same play-aware estimate and
# inverse: the QP servo for random scenes on the backlash robot (no privileged information)
SAFE_PLAY_ESTIMATOR = ("play_estimator", {})
BUILTIN_BASES = {
    "qp-adaptive-inverse": ADAPTIVE_INVERSE,
    "qp-play-estimator": PLAY_ESTIMATOR,
    "qp-play-estimator-fused": PLAY_ESTIMATOR_FUSED,
    "qp-play-estimator-safe": SAFE_PLAY_ESTIMATOR,
}
BACKLASH_ONLY = ("inverse_backlash", "qp-inverse-backlash", *BUILTIN_BASES)
MODEL_SENSING_ONLY = ("qp-play-estimator-fused",)  # its fusion refuses the vision pipeline
SEED_SPAN = 1_000  # env seeds reserved per task (an upper bound on --episodes)
BENCHMARK_SEEDS = (20_000, 25_000)  # [low, high) of all benchmark seeds
BUILTIN = ("qp", "inverse_backlash", "qp-inverse-backlash", *BUILTIN_BASES, "random")


@dataclass(frozen=True)
class Task:
    """One benchmark task: an env (id + ``gym.make`` keywords) on a fixed seed range."""

    name: str
    env_id: str
    seed: int  # first env seed (held out)
    episodes: int  # default number of episodes
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)

    def seeds(self, episodes: int) -> list[int]:
        """``[first, last]`` seeds of ``episodes`` episodes (within the task's reserved span)."""
        if not 1 <= episodes <= SEED_SPAN:
            raise ValueError(f"episodes must be in [1, {SEED_SPAN}], got {episodes}")
        return [self.seed, self.seed + episodes - 1]

    @property
    def robot(self) -> str:
        return str(gym.spec(self.env_id).kwargs.get("robot", "ideal"))

    @property
    def sensing(self) -> str:
        return str(gym.spec(self.env_id).kwargs.get("sensing", "model"))


TASKS: tuple[Task, ...] = (
    Task("ideal", "OCTScan-v0", 20_000, 20),
    Task("backlash", "OCTScanBacklash-v0", 21_000, 20),
    Task("vision", "OCTScanVision-v0", 22_000, 10),
    Task("backlash-vision", "OCTScanBacklashVision-v0", 23_000, 10),
    Task("random-scenes", "OCTScanBacklash-v0", 24_000, 20, {"scenario": "random"}),
)
TASK_NAMES = tuple(t.name for t in TASKS)


def check_seed_plan(tasks: tuple[Task, ...] = TASKS) -> None:
    """Task seed spans lie in :data:`BENCHMARK_SEEDS`, pairwise disjoint, names unique."""
    lo, hi = BENCHMARK_SEEDS
    spans = sorted((t.seed, t.seed + SEED_SPAN, t.name) for t in tasks)
    if len({t.name for t in tasks}) != len(tasks):
        raise ValueError("benchmark task names must be unique")
    for (_, a1, a), (b0, _, b) in itertools.pairwise(spans):
        if a1 > b0:
            raise ValueError(f"seed spans of tasks {a!r} and {b!r} overlap")
    if spans[0][0] < lo or spans[-1][1] > hi:
        raise ValueError(f"task seeds must lie in [{lo}, {hi})")


check_seed_plan()


def get_tasks(names: str | list[str] | None = None) -> list[Task]:
    """The tasks of ``names`` (all when None; a single name: that one task), in suite order."""
    if names is None:
        return list(TASKS)
    given = names
    try:
        names = [names] if isinstance(names, str) else list(names)
    except TypeError:
        names = [given]  # type: ignore[list-item]  (refused below)
    if not all(isinstance(n, str) for n in names):
        raise ValueError(
            f"tasks must be a task name or a list of them (of {list(TASK_NAMES)}), got {given!r}"
        )
    unknown = sorted(set(names) - set(TASK_NAMES))
    if unknown:
        raise ValueError(f"unknown tasks {unknown}; the suite has {list(TASK_NAMES)}")
    return [t for t in TASKS if t.name in names]


def unavailable(task: Task) -> str | None:
    """Why ``task``'s env cannot be made here (e.g. a keyword this version lacks), else None."""
    import octscan_env  # noqa: F401  (registers the ids)
    from octscan_env.errors import OctscanError

    try:
        gym.make(task.env_id, **task.env_kwargs).close()
    except (OctscanError, TypeError) as exc:
        return f"not available: {exc}"
    return None


def policy_env(policy: str) -> str | None:
    """The env id an agent was trained on (None for the built-in policies)."""
    if policy in BUILTIN:
        return None
    from agents.agent_file import is_agent_file, read_metadata
    from agents.registry import resolve_model

    path = resolve_model(policy)
    if not is_agent_file(path):
        raise ValueError(f"{path}: the benchmark runs safe .agent.zip archives only")
    return str(read_metadata(path)["env_id"])


def policy_factory(
    policy: str, seed: int = 0, solver: str | None = None, force: bool = False
) -> Callable[[gym.Env], Policy]:
    """``qp`` | ``inverse_backlash`` | ``qp-adaptive-inverse`` | ``qp-play-estimator[-fused]`` |
    ``random``
    | an agent name or path -> ``make_policy(env)``; ``solver``: the servos' QP solver (None:
    their default)."""
    kw: dict[str, Any] = {} if solver is None else {"solver": solver}
    if policy == "qp":
        from baselines.servo import QPVisualServo

        return lambda env: QPVisualServo.from_env(env, **kw)
    if policy in ("inverse_backlash", "qp-inverse-backlash"):
        from baselines.inverse_backlash import InverseBacklashServo

        return lambda env: InverseBacklashServo.from_env(env, **kw)
    if policy in BUILTIN_BASES:
        from agents.residual import make_base_policy

        base, servo = BUILTIN_BASES[policy]
        return lambda env: make_base_policy(env, base, {**servo, **kw})
    if policy == "random":
        from baselines.rollout import RandomPolicy

        return lambda env: RandomPolicy(env.action_space, seed=seed)
    from agents.registry import resolve_model
    from agents.residual import load_policy

    path = resolve_model(policy)
    return lambda env: load_policy(path, env, force=force)


def not_applicable(policy: str, task: Task, force: bool = False) -> str | None:
    """Why ``policy`` is not evaluated on ``task`` ("n/a"), else None."""
    if policy in BACKLASH_ONLY and task.robot != "backlash":
        return "n/a: inverse backlash needs the backlash robot"
    if policy in MODEL_SENSING_ONLY and task.sensing != "model":
        return "n/a: the fused image measurement is for model sensing"
    own = policy_env(policy)
    if own is not None and own != task.env_id and not force:
        return f"n/a: agent trained on {own}, task env is {task.env_id} (--force to run)"
    return None


def run_task(
    task: Task, policy: str, episodes: int | None = None, progress: bool = True
) -> dict[str, Any]:
    """Evaluate ``policy`` on ``task``: ``{"task", "env_id", "seeds", "metrics", ...}``."""
    from baselines.metrics import aggregate, episode_row
    from baselines.rollout import evaluate

    n = task.episodes if episodes is None else episodes
    first = task.seeds(n)[0]
    _, records = evaluate(
        lambda: gym.make(task.env_id, **task.env_kwargs),
        policy_factory(policy, seed=first, force=True),  # not_applicable decided before
        n,
        first,
        progress=progress,
        desc=f"{policy} on {task.name}",
    )
    return {"metrics": aggregate([episode_row(r) for r in records]), "episodes": n}


def run_benchmark(
    policy: str,
    tasks: str | list[str] | None = None,
    episodes: int | None = None,
    force: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """The suite (or ``tasks``: a name or a list of names) for one policy; skipped tasks carry
    ``status`` and ``reason``."""
    import octscan_env  # noqa: F401

    out: list[dict[str, Any]] = []
    for task in get_tasks(tasks):
        n = task.episodes if episodes is None else episodes
        row: dict[str, Any] = {
            "task": task.name,
            "env_id": task.env_id,
            "env_kwargs": dict(task.env_kwargs),
            "seeds": task.seeds(n),
            "episodes": n,
            "status": "ok",
            "metrics": None,
        }
        reason = unavailable(task) or not_applicable(policy, task, force)
        if reason is not None:
            row.update(status=reason.split(":")[0], reason=reason)
        else:
            row.update(run_task(task, policy, n, progress))
        out.append(row)
    return {"policy": policy, "tasks": out}


__all__ = [
    "BENCHMARK_SEEDS",
    "SEED_SPAN",
    "TASKS",
    "Task",
    "get_tasks",
    "not_applicable",
    "policy_factory",
    "run_benchmark",
    "run_task",
    "unavailable",
]
