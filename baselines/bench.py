"""Throughput and latency of the single env and the QP servo (medians over several runs),
beside gymnasium's Pendulum-v1 measured in the same run (the ratios carry across machines).

Run: ``octscan bench`` or ``python benchmarks/bench_core.py``; the random-scene reset cost:
``octscan bench --scenes`` or ``python benchmarks/bench_scenes.py``.
"""

from __future__ import annotations

import resource
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

import octscan_env  # noqa: F401  (registers the ids)
from baselines.bench_vector import _pendulum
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


def _paired(measure: Callable[[int], float], runs: int, steps: int) -> dict[str, float]:
    """Median steps/s of ``measure(run)`` and median ratio to Pendulum-v1 (unwrapped, random
    actions) measured right before each run: the pairs see the same machine load."""
    rates, ratios = [], []
    for r in range(runs):
        ref = _pendulum(max(steps, 5000), r, unwrapped=True)
        v = measure(r)
        rates.append(v)
        ratios.append(v / ref)
    return {"steps_per_s": float(np.median(rates)), "x_pendulum": float(np.median(ratios))}


def bench_core(
    runs: int = 5,
    steps: int = 2000,
    solvers: tuple[str, ...] = ("proxqp", "daqp", "quadprog"),
    progress: bool = True,
) -> dict[str, Any]:
    """Medians over ``runs`` runs of: env steps/s (gym.make and unwrapped, random actions),
    closed-loop steps/s with the QP servo per solver and with the paper's servo (no safety
    layer) on DAQP (each with its ratio to Pendulum-v1 measured in the same run), QP solve time
    median/p99 per solver [us]."""
    from tqdm.auto import tqdm

    if runs < 1 or steps < 1:
        raise ValueError(f"runs and steps must be >= 1, got {runs} and {steps}")
    if not solvers:
        raise ValueError("solvers must name at least one QP solver")
    out: dict[str, Any] = {"runs": runs, "steps_per_run": steps}
    bar = tqdm(total=5 + 2 * len(solvers), desc="bench", disable=not progress, leave=False)
    out["pendulum_v1_unwrapped_steps_per_s"] = float(
        np.median([_pendulum(max(steps, 5000), r, unwrapped=True) for r in range(runs)])
    )
    bar.update()
    out["env"] = {}
    for key, env in (
        ("OCTScan-v0, gym.make", gym.make("OCTScan-v0")),
        ("OCTScan-v0, unwrapped", gym.make("OCTScan-v0").unwrapped),
        ("OCTScanBacklash-v0, unwrapped", gym.make("OCTScanBacklash-v0").unwrapped),
    ):
        out["env"][key] = _paired(lambda r, e=env: _env_steps_per_s(e, steps, r), runs, steps)
        bar.update()
    out["closed_loop"] = {}
    for name in solvers:
        env = gym.make("OCTScan-v0")
        pol = QPVisualServo.from_env(env, solver=name)
        out["closed_loop"][name] = _paired(
            lambda r, e=env, p=pol: _closed_loop_steps_per_s(e, p, steps, r), runs, steps
        )
        bar.update()
    # the paper's servo (no safety layer) with DAQP, the fastest solver: issue 10's 0.1x target
    env = gym.make("OCTScan-v0")
    pol = QPVisualServo.from_env(env, solver="daqp", safety=False)
    out["closed_loop_paper_servo"] = {
        "daqp": _paired(
            lambda r, e=env, p=pol: _closed_loop_steps_per_s(e, p, steps, r), runs, steps
        )
    }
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


def _reset_costs(env: gym.Env, seeds: range) -> tuple[list[float], list[float], list[int]]:
    """Wall and CPU seconds and scene draws of one ``reset(seed)`` per seed."""
    wall, cpu, draws = [], [], []
    for s in seeds:
        t0, c0 = time.perf_counter(), time.process_time()
        _, info = env.reset(seed=s)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        draws.append(int(info["scene"]["draws"]))
    return wall, cpu, draws


def bench_scenes(
    runs: int = 3,
    resets: int = 20,
    env_ids: tuple[str, ...] = ("OCTScan-v0", "OCTScanBacklash-v0"),
    seed: int = 0,
    progress: bool = True,
) -> dict[str, Any]:
    """Cost of a random-scene ``reset`` (``scenario="random"``: scene draws and their
    whole-path feasibility sweeps) per id: medians over ``runs`` runs of ``resets`` resets each
    (seeds ``seed + 1 + k``; the env's first reset is not timed), with the Pendulum-v1 steps one
    reset costs, Pendulum timed right before each run (that ratio carries across machines)."""
    from tqdm.auto import tqdm

    if runs < 1 or resets < 1:
        raise ValueError(f"runs and resets must be >= 1, got {runs} and {resets}")
    out: dict[str, Any] = {"runs": runs, "resets_per_run": resets, "seed": seed, "ids": {}}
    bar = tqdm(total=runs * len(env_ids), desc="bench scenes", disable=not progress, leave=False)
    for env_id in env_ids:
        env = gym.make(env_id, scenario="random")
        env.reset(seed=seed)  # imports, caches and the first allocations: not a typical reset
        walls, cpus, ratios, draws = [], [], [], []
        for r in range(runs):
            ref = _pendulum(5000, r, unwrapped=True)
            w, c, d = _reset_costs(env, range(seed + 1 + r * resets, seed + 1 + (r + 1) * resets))
            walls.append(float(np.median(w)))
            cpus.append(float(np.median(c)))
            ratios.append(float(np.median(w)) * ref)
            draws += d
            bar.update()
        env.close()
        out["ids"][env_id] = {
            "reset_s": float(np.median(walls)),  # median over runs of the per-run median
            "reset_cpu_s": float(np.median(cpus)),
            "pendulum_steps_per_reset": float(np.median(ratios)),
            "draws_mean": float(np.mean(draws)),
            "reset_s_runs": walls,
        }
    bar.close()
    return out


def format_scenes(res: dict[str, Any]) -> str:
    lines = [
        f"random-scene reset (medians of {res['runs']} runs x {res['resets_per_run']} resets; "
        "a reset costs as much as this many Pendulum-v1 steps, timed right before each run)"
    ]
    for k, v in res["ids"].items():
        lines.append(
            f"  {k:<22}: {1e3 * v['reset_s']:7.1f} ms per reset ({1e3 * v['reset_cpu_s']:.1f} ms "
            f"CPU), {v['draws_mean']:.2f} draws, {v['pendulum_steps_per_reset']:8.0f} Pendulum-v1 "
            "steps"
        )
    return "\n".join(lines)


def format_bench(res: dict[str, Any]) -> str:
    def row(label: str, v: dict[str, float]) -> str:
        return (
            f"  {label:<45}: {v['steps_per_s']:8.0f} steps/s  {v['x_pendulum']:5.3f} x Pendulum-v1"
        )

    lines = [f"octscan bench (medians of {res['runs']} runs x {res['steps_per_run']} steps)"]
    ref = res["pendulum_v1_unwrapped_steps_per_s"]
    lines.append(f"  {'Pendulum-v1 random actions, unwrapped':<45}: {ref:8.0f} steps/s")
    for k, v in res["env"].items():
        lines.append(row(f"{k}, random actions", v))
    for k, v in res["closed_loop"].items():
        lines.append(row(f"closed loop with QP servo ({k})", v))
    for k, v in res.get("closed_loop_paper_servo", {}).items():
        lines.append(row(f"closed loop with the paper's servo ({k})", v))
    for k, v in res["qp_solve_us"].items():
        lines.append(f"  QP solve {k:8s}: median {v['median']:6.1f} us, p99 {v['p99']:6.1f} us")
    lines.append(f"  fastest solver: {res['fastest_solver']}; peak RSS {res['peak_rss_mb']:.0f} MB")
    return "\n".join(lines)


__all__ = ["bench_core", "bench_scenes", "format_bench", "format_scenes"]
