"""Script: per-step latency of the QP servo's parts on a recorded closed loop (issue 10).

Replays the observations of a closed loop of ``OCTScan-v0`` and times, per step, the servo's
``predict`` and its parts (the safety layer's ``guard``, ``build_problem``, the DAQP solve) for
the paper's servo and our safe one, and the env's ``step``. CPU time of this thread (the machine
is shared: preemption does not count), best of ``--repeats`` replays.

Run: ``python benchmarks/bench_servo.py [--steps 800] [--repeats 9]``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

import octscan_env  # noqa: F401  (registers the ids)
from agents.cli.common import positive_int
from baselines.servo import QPVisualServo


def _record(safe: bool, steps: int, seed: int) -> tuple[Any, QPVisualServo, list[Any], list[Any]]:
    env = gym.make("OCTScan-v0")
    pol = QPVisualServo.from_env(env, solver="daqp", safety=safe)
    obs, _ = env.reset(seed=seed)
    observations, actions = [], []
    for _ in range(steps):
        observations.append(obs)
        a, _ = pol.predict(obs)
        actions.append(a)
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            obs, _ = env.reset()
            pol.reset()
    return env, pol, observations, actions


def _us(
    f: Callable[[Any], Any], items: Sequence[Any], repeats: int, reset: Callable[[], Any]
) -> float:
    """Best mean CPU time [us] of ``f`` over ``items``, ``reset()`` before each replay."""
    best = float("inf")
    for _ in range(repeats):
        reset()
        t0 = time.thread_time()
        for x in items:
            f(x)
        best = min(best, (time.thread_time() - t0) / len(items))
    return best * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=positive_int, default=800, help="recorded closed-loop steps")
    ap.add_argument(
        "--repeats", type=positive_int, default=9, help="replays (the best is reported)"
    )
    args = ap.parse_args()
    for safe in (False, True):
        env, pol, obs, acts = _record(safe, args.steps, 0)
        r = args.repeats
        row = {"predict": _us(pol.predict, obs, r, pol.reset)}
        if safe:
            row["guard"] = _us(pol.guard, obs, r, pol.reset)
        # the guard of the first cutting-plane round (no rows of the bound yet): the usual step
        none = np.zeros((0, 5))
        guarded = [(o, g.with_cuts(none)) for o, g in map(pol.guard, obs)] if safe else []
        guarded = guarded or [(o, None) for o in obs]
        row["build_problem"] = _us(
            lambda og, pol=pol: pol.build_problem(og[0], False, og[1]), guarded, r, pol.reset
        )
        problems = [pol.build_problem(o, False, g)[0] for o, g in guarded]
        row["solve (daqp)"] = _us(pol.solver.solve, problems, r, pol.reset)

        def step(a: np.ndarray, env: Any = env) -> None:
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()

        row["env.step"] = _us(step, acts, r, lambda env=env: env.reset(seed=0))
        name = "safe servo" if safe else "paper's servo"
        print(f"{name:<14}" + "  ".join(f"{k} {v:6.1f} us" for k, v in row.items()))


if __name__ == "__main__":
    main()
