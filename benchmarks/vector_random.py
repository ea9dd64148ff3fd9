"""Script: env-steps/s of the native batched env on random scenes vs the fixed scene.

Run: ``python benchmarks/vector_random.py [--n 256] [--steps 100] [--ids OCTScan-v0 ...]``.
For each id and scenario ("fixed", "random"): ``reset(seed)`` of all N envs (timed: on random
scenes it is N scene draws, each the single env's feasibility sweep), then ``--steps`` steps
with random actions (odd envs pushing in, so episodes end and autoreset) and, after a fresh
reset, ``--steps`` steps of the batched QP servo (``QPVisualServo.from_env``). Prints wall
env-steps/s of the stepping (autoresets, i.e. scene draws, included), the same without the
time spent in scene draws, and the autoresets per env-step.

Measured 2026-12-15 (``--n 256 --steps 30``, shared 2-core machine), env-steps/s, fixed scene vs
random scenes: OCTScan-v0 random actions 543,788 vs 153 (109,048 without the scene draws; 0.018
resets per env-step at ~0.48 s each), servo 36,666 vs 24,931 (no reset within 30 steps);
OCTScanBacklash-v0 random actions 405,452 vs 94 (48,002), servo 27,872 vs 25,041. With resets in
the window (``--n 16 --steps 100``) the servo ran 271 (ideal) and 383 (backlash) env-steps/s on
random scenes: the single env's feasibility sweep per reset bounds every random-scene rate.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import gymnasium as gym
import numpy as np

import octscan_env  # noqa: F401  (registers the ids)
from agents.cli.common import positive_int
from baselines.bench_vector import IDS
from baselines.servo import QPVisualServo


class _DrawClock:
    """Total seconds spent in the batch's scene draws (wraps ``venv.scenes.draw``)."""

    def __init__(self, venv: Any) -> None:
        self.seconds = 0.0
        scenes = venv.scenes
        if scenes is not None:
            draw = scenes.draw

            def timed(*args: Any) -> Any:
                t0 = time.perf_counter()
                try:
                    return draw(*args)
                finally:
                    self.seconds += time.perf_counter() - t0

            scenes.draw = timed

    def lap(self) -> float:
        out, self.seconds = self.seconds, 0.0
        return out


def _random_actions(venv: Any, steps: int) -> tuple[float, int]:
    """Seconds and autoresets of ``steps`` random-action steps."""
    n, high = venv.num_envs, venv.single_action_space.high
    rng = np.random.default_rng(0)
    ends, t0 = 0, time.perf_counter()
    for _ in range(steps):
        a = (rng.uniform(-1, 1, (n, 5)) * high).astype(np.float32)
        a[1::2, 2] += 1.0
        _, _, term, trunc, _ = venv.step(a)
        ends += int((term | trunc).sum())
    return time.perf_counter() - t0, ends


def _servo(venv: Any, obs: dict[str, np.ndarray], steps: int) -> tuple[float, int]:
    """Seconds and autoresets of ``steps`` closed-loop steps of the batched QP servo."""
    servo = QPVisualServo.from_env(venv)
    ends, t0 = 0, time.perf_counter()
    for _ in range(steps):
        act, _ = servo.predict(obs)
        obs, _, term, trunc, _ = venv.step(act)
        servo.reset(term | trunc)
        ends += int((term | trunc).sum())
    return time.perf_counter() - t0, ends


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=positive_int, default=256, help="envs in the batch")
    ap.add_argument("--steps", type=positive_int, default=100, help="timed steps per part")
    ap.add_argument(
        "--ids", nargs="+", choices=IDS, default=list(IDS), help="ids with a batched env"
    )
    args = ap.parse_args()
    n, steps = args.n, args.steps
    for id_ in args.ids:
        for scenario in ("fixed", "random"):
            venv = gym.make_vec(
                id_, num_envs=n, vectorization_mode="vector_entry_point", scenario=scenario
            )
            clock = _DrawClock(venv)
            t0 = time.perf_counter()
            venv.reset(seed=0)
            t_reset, _ = time.perf_counter() - t0, clock.lap()
            t_rand, e_rand = _random_actions(venv, steps)
            rows = [("random", t_rand, e_rand, clock.lap())]
            obs, _ = venv.reset(seed=10_000)
            clock.lap()
            t_servo, e_servo = _servo(venv, obs, steps)
            rows.append(("servo", t_servo, e_servo, clock.lap()))
            venv.close()
            parts = [f"{id_} {scenario} N={n}: reset {1e3 * t_reset / n:.1f} ms/env"]
            for name, t, ends, t_draw in rows:
                parts.append(
                    f"{name} {n * steps / t:,.0f} env-steps/s "
                    f"({n * steps / (t - t_draw):,.0f} without the scene draws, "
                    f"{ends / (n * steps):.4f} resets/env-step)"
                )
            print(" | ".join(parts), flush=True)


if __name__ == "__main__":
    main()
