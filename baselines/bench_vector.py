"""Throughput of the batched env and the batched QP servo against N, beside Pendulum-v1.

Library of ``octscan bench --vector`` and ``python benchmarks/bench_vector.py --json out.json
--plot out.png``. Each (id, N) is
measured in a fresh process (so its peak RSS is its own), medians over ``--runs`` runs; each run
is paired with Pendulum-v1 (gymnasium, unwrapped, random actions) timed right before it in the
same process, and the ratio is the median of the per-run ratios.
"""

from __future__ import annotations

import platform
import resource
import statistics
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

IDS = ("OCTScan-v0", "OCTScanBacklash-v0")
RANDOM_NS = (1, 16, 256, 1024, 4096, 16384)
SERVO_NS = (1, 16, 256, 1024)
SOLVERS = ("proxqp", "active_set")  # BatchedQPServo solvers


def _rss_mb() -> float:
    """Peak RSS [MB] of this process's own memory: Linux's VmHWM (``ru_maxrss`` also keeps the
    parent's peak across the spawn's fork + exec, so every worker read >= the CLI's 208 MB)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0  # kB
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def _pendulum(steps: int, seed: int, unwrapped: bool) -> float:
    env = gym.make("Pendulum-v1")
    env = env.unwrapped if unwrapped else env
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-2.0, 2.0, size=(steps, 1)).astype(np.float32)
    env.reset(seed=seed)
    t0 = time.perf_counter()
    for i, a in enumerate(actions):
        _, _, term, trunc, _ = env.step(a)
        if term or trunc or (unwrapped and i % 200 == 199):
            env.reset()
    return steps / (time.perf_counter() - t0)


def _load() -> list[float]:
    """1, 5, 15 min load averages (the machine is shared: read the figures with them)."""
    import os

    return list(os.getloadavg())


def _random_run(env_id: str, n: int, runs: int, seed: int) -> dict[str, Any]:
    """Env-steps/s of ``n`` batched envs with pre-drawn random actions (worker process)."""
    import octscan_env  # noqa: F401

    venv = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point")
    high = venv.single_action_space.high
    rng = np.random.default_rng(seed)
    actions = (rng.uniform(-1, 1, (4, n, 5)) * high).astype(np.float32)  # pre-drawn
    steps = int(np.clip(1_000_000 // n, 20, 3000))  # >= ~1 s per run at large N
    venv.reset(seed=seed)
    for i in range(3):
        venv.step(actions[i % 4])
    ends = 0

    def run() -> None:
        nonlocal ends
        for i in range(steps):
            _, _, term, trunc, _ = venv.step(actions[i % 4])
            ends += int(term.sum() + trunc.sum())

    out = _timed(run, n, steps, runs)
    return {**out, "episode_ends_per_env_step": ends / (runs * steps * n)}


def _servo_run(env_id: str, n: int, runs: int, seed: int, solver: str) -> dict[str, Any]:
    """Env-steps/s of the batched closed loop (batched env + BatchedQPServo) (worker process)."""
    import octscan_env  # noqa: F401
    from baselines.servo import QPVisualServo

    venv = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point")
    servo = QPVisualServo.from_env(venv, batch_solver=solver)
    steps = int(np.clip(20_000 // n, 10, 600))
    obs, _ = venv.reset(seed=seed)

    def run() -> None:
        nonlocal obs
        for _ in range(steps):
            act, _ = servo.predict(obs)
            obs, _, term, trunc, _ = venv.step(act)
            servo.reset(term | trunc)

    return _timed(run, n, steps, runs)


def _timed(run: Callable[[], None], n: int, steps: int, runs: int) -> dict[str, Any]:
    """Wall and CPU env-steps/s of ``runs`` calls of ``run`` (``steps`` steps of ``n`` envs),
    each paired with Pendulum-v1 (unwrapped) timed right before it in the same process: the
    median of the per-run ratios is the figure that holds on a shared, drifting machine."""
    rates, cpu_rates, ratios, refs = [], [], [], []
    _pendulum(2000, 0, unwrapped=True)  # warm-up: a cold first Pendulum reads up to ~30 % slow
    for r in range(runs):
        ref = _pendulum(5000, r, unwrapped=True)
        refs.append(ref)
        t0, c0 = time.perf_counter(), time.process_time()
        run()
        rates.append(n * steps / (time.perf_counter() - t0))
        cpu_rates.append(n * steps / (time.process_time() - c0))
        ratios.append(rates[-1] / ref)
    return {
        "n": n,
        "steps": steps,
        "runs": rates,
        "env_steps_per_s": statistics.median(rates),
        "env_steps_per_cpu_s": statistics.median(cpu_rates),
        "x_pendulum_paired": statistics.median(ratios),
        "x_pendulum_runs": ratios,
        "pendulum_runs": refs,
        "peak_rss_mb": _rss_mb(),
    }


def _in_fresh_process(fn: Any, *args: Any) -> dict[str, Any]:
    ctx = get_context("spawn")
    with ProcessPoolExecutor(max_workers=1, mp_context=ctx) as ex:
        return ex.submit(fn, *args).result()


def bench_vector(
    runs: int = 3,
    seed: int = 0,
    random_ns: tuple[int, ...] = RANDOM_NS,
    servo_ns: tuple[int, ...] = SERVO_NS,
) -> dict[str, Any]:
    """Env-steps/s of the batched env with random actions at each N of ``random_ns`` and of
    the batched QP servo's closed loop at each N of ``servo_ns``, medians over ``runs`` runs."""
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}")
    if any(n < 1 for n in (*random_ns, *servo_ns)) or not (random_ns or servo_ns):
        raise ValueError(
            f"random_ns and servo_ns must hold numbers of envs >= 1 (at least one), got "
            f"{random_ns} and {servo_ns}"
        )
    pend = [_pendulum(20_000, seed, unwrapped=False) for _ in range(runs)]
    pend_u = [_pendulum(20_000, seed, unwrapped=True) for _ in range(runs)]
    res: dict[str, Any] = {
        "machine": {
            "python": platform.python_version(),
            "cpu": platform.processor(),
            "load_before": _load(),
        },
        "pendulum_v1_make_steps_per_s": statistics.median(pend),
        "pendulum_v1_unwrapped_steps_per_s": statistics.median(pend_u),
        "random": {},
        "closed_loop": {},
    }
    for env_id in IDS:
        res["random"][env_id] = [
            _in_fresh_process(_random_run, env_id, n, runs, seed) for n in random_ns
        ]
        for solver in SOLVERS:
            res["closed_loop"][f"{env_id} {solver}"] = [
                _in_fresh_process(_servo_run, env_id, n, runs, seed, solver) for n in servo_ns
            ]
    res["machine"]["load_after"] = _load()
    ref = res["pendulum_v1_unwrapped_steps_per_s"]
    paired = [
        p
        for kind in ("random", "closed_loop")
        for rows in res[kind].values()
        for r in rows
        for p in r["pendulum_runs"]
    ]
    res["pendulum_v1_paired_median_steps_per_s"] = statistics.median(paired)  # the plot's line
    for kind in ("random", "closed_loop"):
        for rows in res[kind].values():
            for r in rows:
                r["x_pendulum_start"] = r["env_steps_per_s"] / ref  # against the first one
    return res


def format_table(res: dict[str, Any]) -> str:
    ref = res["pendulum_v1_unwrapped_steps_per_s"]
    lines = [
        f"Pendulum-v1: {ref:,.0f} steps/s unwrapped, "
        f"{res['pendulum_v1_make_steps_per_s']:,.0f} through gym.make at the start; "
        "x Pendulum: median of each run's ratio to Pendulum-v1 timed right before it",
        f"load average {res['machine']['load_before'][0]:.1f} -> {res['machine']['load_after'][0]:.1f}",
        f"{'mode':<12} {'id (solver)':<31} {'N':>6} {'env-steps/s':>13} {'x Pendulum':>10} "
        f"{'per CPU-s':>11} {'RSS MB':>8}",
    ]
    for kind in ("random", "closed_loop"):
        for env_id, rows in res[kind].items():
            for r in rows:
                lines.append(
                    f"{kind:<12} {env_id:<31} {r['n']:>6} {r['env_steps_per_s']:>13,.0f} "
                    f"{r['x_pendulum_paired']:>10.2f} {r['env_steps_per_cpu_s']:>11,.0f} "
                    f"{r['peak_rss_mb']:>8.0f}"
                )
    return "\n".join(lines)


def plot(res: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for kind, style in (("random", "-o"), ("closed_loop", "--s")):
        for env_id, rows in res[kind].items():
            ns = [r["n"] for r in rows]
            ax.plot(ns, [r["env_steps_per_s"] for r in rows], style, label=f"{env_id} {kind}")
    pend = res["pendulum_v1_paired_median_steps_per_s"]
    ax.axhline(pend, color="k", lw=0.8, ls=":")
    ax.text(1, pend * 1.1, "Pendulum-v1 (1 env, median of the paired runs)", fontsize=8)
    ax.axhline(10 * pend, color="k", lw=0.8, ls="--")
    ax.text(1, pend * 11, "10 x Pendulum-v1", fontsize=8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("number of envs N")
    ax.set_ylabel("env-steps / s")
    ax.set_title("Batched OCTScan env and QP servo (one process)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
