"""Throughput and latency of OCTScan-v0 and the QP servo (medians over several runs).

Run: ``octscan bench`` or ``python benchmarks/bench_core.py``.
"""

from __future__ import annotations

import resource
import time
from typing import Any

import gymnasium as gym
import numpy as np

import octscan_env  # noqa: F401  (registers the ids)
from baselines.qp import make_solver
from baselines.servo import QPVisualServo


def _env_steps_per_s(env: gym.Env, steps: int, seed: int) -> float:
    rng = np.random.default_rng(seed)
    lo, hi = env.action_space.low, env.action_space.high
    actions = rng.uniform(lo, hi, size=(steps, 5)).astype(
        np.float32
    )  # pre-drawn: time the env only
    env.reset(seed=seed)
    t0 = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t0)


def _closed_loop_steps_per_s(env: gym.Env, policy: QPVisualServo, steps: int, seed: int) -> float:
    obs, _ = env.reset(seed=seed)
    t0 = time.perf_counter()
    for _ in range(steps):
        a, _ = policy.predict(obs)
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            obs, _ = env.reset()
            policy.reset()
    return steps / (time.perf_counter() - t0)


def _record_problems(n: int, seed: int) -> list[Any]:
    env = gym.make("OCTScan-v0")
    pol = QPVisualServo.from_env(env, solver="daqp")
    obs, _ = env.reset(seed=seed)
    problems = []
    for _ in range(n):
        problems.append(pol.build_problem(obs)[0])
        a, _ = pol.predict(obs)
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            obs, _ = env.reset()
    return problems


def _solve_times_us(solver_name: str, problems: list[Any]) -> np.ndarray:
    solver = make_solver(solver_name)
    times = np.empty(len(problems))
    for i, p in enumerate(problems):  # consecutive problems: the warm start sees a real trajectory
        t0 = time.perf_counter()
        solver.solve(p)
        times[i] = time.perf_counter() - t0
    return times * 1e6


def bench_core(
    runs: int = 5,
    steps: int = 2000,
    solvers: tuple[str, ...] = ("proxqp", "daqp", "quadprog"),
    progress: bool = True,
) -> dict[str, Any]:
    """Medians over ``runs`` runs of: env steps/s (gym.make and unwrapped, random actions),
    closed-loop steps/s with the QP servo per solver, QP solve time median/p99 per solver [us]."""
    from tqdm.auto import tqdm

    out: dict[str, Any] = {"runs": runs, "steps_per_run": steps}
    bar = tqdm(total=2 + 2 * len(solvers), desc="bench", disable=not progress, leave=False)
    for key, env in (
        ("env_steps_per_s_gym_make", gym.make("OCTScan-v0")),
        ("env_steps_per_s_unwrapped", gym.make("OCTScan-v0").unwrapped),
    ):
        out[key] = float(np.median([_env_steps_per_s(env, steps, r) for r in range(runs)]))
        bar.update()
    out["closed_loop_steps_per_s"] = {}
    for name in solvers:
        env = gym.make("OCTScan-v0")
        pol = QPVisualServo.from_env(env, solver=name)
        rates = [_closed_loop_steps_per_s(env, pol, steps, r) for r in range(runs)]
        out["closed_loop_steps_per_s"][name] = float(np.median(rates))
        bar.update()
    problems = _record_problems(1000, 0)
    out["qp_solve_us"] = {}
    for name in solvers:
        per_run = [_solve_times_us(name, problems) for _ in range(runs)]
        out["qp_solve_us"][name] = {
            "median": float(np.median([np.median(t) for t in per_run])),
            "p99": float(np.median([np.percentile(t, 99) for t in per_run])),
        }
        bar.update()
    bar.close()
    out["fastest_solver"] = min(out["qp_solve_us"], key=lambda k: out["qp_solve_us"][k]["median"])
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return out


def format_bench(res: dict[str, Any]) -> str:
    lines = [f"octscan bench (medians of {res['runs']} runs x {res['steps_per_run']} steps)"]
    lines.append(
        f"  OCTScan-v0 random actions, gym.make : {res['env_steps_per_s_gym_make']:8.0f} steps/s"
    )
    lines.append(
        f"  OCTScan-v0 random actions, unwrapped: {res['env_steps_per_s_unwrapped']:8.0f} steps/s"
    )
    for k, v in res["closed_loop_steps_per_s"].items():
        lines.append(f"  closed loop with QP servo ({k:8s}): {v:8.0f} steps/s")
    for k, v in res["qp_solve_us"].items():
        lines.append(f"  QP solve {k:8s}: median {v['median']:6.1f} us, p99 {v['p99']:6.1f} us")
    lines.append(f"  fastest solver: {res['fastest_solver']}; peak RSS {res['peak_rss_mb']:.0f} MB")
    return "\n".join(lines)


__all__ = ["bench_core", "format_bench"]
