"""Scene sweep: the gated QP servo on random scenes and on a held-out list of fixed scenes.

Usage: python benchmarks/scene_sweep.py [--env OCTScan-v0] [--episodes 100] [--seed 10000]
[--fixed-episodes 5] [--surfaces plane convex concave] [--schedule gated] [--policy qp]
[--env-kwarg psi_deg=62 ...] [--out docs/results/scene_sweep.json]

``--policy``: the servo (``qp``, the default safe servo) or any built-in or shipped policy of
``octscan evaluate`` (e.g. ``qp-play-estimator-safe`` on the backlash robot). ``--env-kwarg``:
extra ``gym.make`` keywords of every episode's env (``psi_deg=62``, ``dropout_prob=0.3``, ...).

Random part: ``--episodes`` episodes of ``scenario="random"`` (seeds ``seed, seed + 1, ...``);
each reset draws a feasible scene. Fixed part: every scene of :data:`FIXED_SCENES` is built (the
whole-path feasibility sweep accepts or rejects it, with the reason) and the accepted ones run
``--fixed-episodes`` episodes. Targets (issue 9): >= 95 % finish the path, median coverage >= 0.98,
0 safety violations. ``--surfaces concave`` draws concave walls only (``ScenarioConfig.surfaces``);
every episode reports its deepest whole-probe penetration. Also measures the cost of the feasibility sweep (uncached) and of a reset.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

import octscan_env  # noqa: F401  (registers the ids)
from agents.benchmark import policy_factory
from agents.cli.common import (
    add_env_kwarg,
    atomic_output,
    check_run,
    env_id,
    env_kwargs,
    json_safe,
    non_negative_int,
    seed_int,
)
from agents.cli.policies import policy_factory as cli_policy_factory
from baselines.rollout import EpisodeRecord, Policy, run_episode
from octscan_env.config.scenario import SURFACE_KINDS
from octscan_env.errors import OctscanError, UnreachableError
from octscan_env.sim.feasibility import check_scene


def tilted(deg: float, azimuth_deg: float = 0.0) -> list[float]:
    t, a = math.radians(deg), math.radians(azimuth_deg)
    return [-math.sin(t) * math.cos(a), -math.sin(t) * math.sin(a), -math.cos(t)]


_WALL = {  # a concave cylinder under a near-frontal view
    "kind": "cylinder",
    "convex": False,
    "point": [0.0, 0.0, 57.66],
    "normal": [-0.0597, -0.1811, -0.9817],
    "axis": [1.0, 0.0, 0.0],
}

# held-out fixed scenes: tilted planes, depths, cylinders, small circles, other paths
FIXED_SCENES: dict[str, dict[str, Any]] = {
    "default": {},
    "tilt10-az0": {"surface": {"normal": tilted(10)}},
    "tilt20-az0": {"surface": {"normal": tilted(20)}},
    "tilt20-az270": {"surface": {"normal": tilted(20, 270)}},
    "tilt25-az45": {
        "surface": {"normal": tilted(25, 45)},
        "path": {"radius": 20.0, "start_xy": [-20, 0]},
    },
    "frontal": {"surface": {"normal": [0.0, 0.0, -1.0]}},
    "frontal-r15": {
        "surface": {"normal": [0.0, 0.0, -1.0]},
        "path": {"radius": 15.0, "start_xy": [-15, 0]},
    },
    "frontal-r15-offset": {
        "surface": {"normal": [0.0, 0.0, -1.0]},
        "path": {"radius": 15.0, "start_xy": [-10, 0]},
    },
    "frontal-r10": {
        "surface": {"normal": [0.0, 0.0, -1.0]},
        "path": {"radius": 10.0, "start_xy": [-10, 0]},
    },
    "frontal-line": {
        "surface": {"normal": [0.0, 0.0, -1.0]},
        "path": {"kind": "line", "start_xy": [-20, -5], "length": 40.0},
    },
    "plane-z60": {"surface": {"point": [0.0, 0.0, 60.0]}},
    "plane-z75": {"surface": {"point": [0.0, 0.0, 75.0]}},
    "plane-z80": {"surface": {"point": [0.0, 0.0, 80.0]}},
    "circle-r20": {"path": {"radius": 20.0}},
    "circle-r20-centred": {"path": {"radius": 20.0, "start_xy": [-20, 0]}},
    "circle-r25-centred": {"path": {"radius": 25.0, "start_xy": [-25, 0]}},
    "convex-r100": {"surface": {"kind": "cylinder", "radius": 100.0, "convex": True}},
    "convex-r200": {"surface": {"kind": "cylinder", "radius": 200.0, "convex": True}},
    "concave-r100": {"surface": {"kind": "cylinder", "radius": 100.0, "convex": False}},
    "concave-r150-r20": {
        "surface": {"kind": "cylinder", "radius": 150.0, "convex": False},
        "path": {"radius": 20.0, "start_xy": [-20, 0]},
    },
    # lumen walls the probe scans tilted off the wall (tests/test_concave.py); R 100: refused
    **{
        f"concave-r{r}-circle13": {
            "surface": {**_WALL, "radius": float(r)},
            "path": {"start_xy": [-8.13, -7.88], "radius": 12.93},
        }
        for r in (100, 150, 200)
    },
    "concave-r200-line": {
        "surface": {**_WALL, "radius": 200.0, "axis": [0.0, 1.0, 0.0]},
        "path": {"kind": "line", "start_xy": [-21.0, 0.92], "direction_deg": 336.6, "length": 43.6},
    },
    "ellipse": {"path": {"kind": "ellipse"}},
    "line": {"path": {"kind": "line", "start_xy": [-20, -5], "length": 40.0}},
}


def episode(env: gym.Env, policy: Policy, seed: int) -> dict[str, Any]:
    t0 = time.perf_counter()
    rec: EpisodeRecord = run_episode(env, policy, seed)
    base = env.unwrapped
    scene = base.scene_info
    row = {
        "seed": seed,
        "finished": rec.finished,
        "coverage": rec.coverage,
        "safety_violations": rec.safety_violations,
        "shaft_penetration_max_mm": rec.max_shaft_penetration,
        "steps": rec.steps,
        "seconds": time.perf_counter() - t0,
        "draws": scene["draws"],
        "surface": scene["surface"],
        "path": scene["path"],
        "n_samples": scene["n_samples"],
        "sweep_s": scene["feasibility"]["sweep_s"],
    }
    if not rec.finished:
        row["final_q"] = np.round(base.state.q_true, 3).tolist()
        row["stalled_at"] = int(base.task.index)
    return row


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    if not rows:  # --episodes 0: the random part is skipped
        return {"episodes": 0}
    cov = [r["coverage"] for r in rows]
    return {
        "episodes": len(rows),
        "finished_frac": float(np.mean([r["finished"] for r in rows])),
        "coverage_median": float(np.median(cov)),
        "coverage_mean": float(np.mean(cov)),
        "safety_violation_episodes": int(sum(r["safety_violations"] > 0 for r in rows)),
        "shaft_penetration_max_mm": float(max(r["shaft_penetration_max_mm"] for r in rows)),
        "draws_mean": float(np.mean([r["draws"] for r in rows])),
    }


def random_part(
    env_id: str,
    episodes: int,
    seed: int,
    surfaces: tuple[str, ...] = SURFACE_KINDS,
    schedule: str = "gated",
    make_policy: Callable[[gym.Env], Policy] | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    scenario = {"kind": "random", "surfaces": list(surfaces)}
    env = gym.make(env_id, scenario=scenario, schedule=schedule, **(env_kwargs or {}))
    policy = (make_policy or policy_factory("qp"))(env)
    rows, resets = [], []
    for s in range(seed, seed + episodes):
        t0 = time.perf_counter()
        env.reset(seed=s)
        resets.append(time.perf_counter() - t0)
        rows.append(episode(env, policy, s))
        print(
            f"seed {s}: draws {rows[-1]['draws']} finished {rows[-1]['finished']} "
            f"coverage {rows[-1]['coverage']:.3f} {rows[-1]['surface']['kind']} "
            f"{rows[-1]['path']['kind']}",
            flush=True,
        )
    if not rows:
        return {"summary": summary(rows), "episodes": rows}
    return {"summary": {**summary(rows), "reset_s_mean": float(np.mean(resets))}, "episodes": rows}


def fixed_part(
    env_id: str,
    episodes: int,
    seed: int,
    schedule: str = "gated",
    make_policy: Callable[[gym.Env], Policy] | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, config in FIXED_SCENES.items() if episodes > 0 else ():
        try:
            env = gym.make(env_id, config=config, schedule=schedule, **(env_kwargs or {}))
        except UnreachableError as e:
            out[name] = {"feasible": False, "reason": str(e), "config": config}
            print(f"{name}: rejected: {e}", flush=True)
            continue
        policy = (make_policy or policy_factory("qp"))(env)
        rows = [episode(env, policy, s) for s in range(seed, seed + episodes)]
        out[name] = {"feasible": True, "config": config, **summary(rows), "episodes": rows}
        print(f"{name}: {summary(rows)}", flush=True)
    return out


def sweep_cost(env_id: str, repeats: int = 5) -> dict[str, float]:
    """Uncached cost of the feasibility sweep on the default scene."""
    base = gym.make(env_id).unwrapped
    t, task = [], base.task
    for _ in range(repeats):
        t0 = time.perf_counter()
        check_scene(base.kin, task.targets, task.normals, base.cfg.task.start_height, 0.1)
        t.append(time.perf_counter() - t0)
    return {"default_scene_s_median": float(np.median(t)), "samples": task.n}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", type=env_id, default="OCTScan-v0", help="environment id")
    ap.add_argument(
        "--episodes", type=non_negative_int, default=100, help="random-scene episodes (0: none)"
    )
    ap.add_argument(
        "--fixed-episodes",
        type=non_negative_int,
        default=5,
        help="episodes per fixed scene (0: none)",
    )
    ap.add_argument("--seed", type=seed_int, default=10000, help="first env seed")
    ap.add_argument("--out", default="docs/results/scene_sweep.json", help="JSON of the results")
    ap.add_argument(
        "--surfaces",
        nargs="+",
        choices=SURFACE_KINDS,
        default=list(SURFACE_KINDS),
        help="surface kinds of the random scenes (ScenarioConfig.surfaces)",
    )
    ap.add_argument("--schedule", choices=("gated", "timed"), default="gated")
    ap.add_argument(
        "--policy", default="qp", help="qp (the default safe servo) or an `octscan evaluate` policy"
    )
    add_env_kwarg(ap)
    args = ap.parse_args()
    surfaces = tuple(args.surfaces)
    if args.episodes == 0 and args.fixed_episodes == 0:
        ap.error("--episodes and --fixed-episodes are both 0: nothing to run")
    # before the episodes, which take minutes
    check_run(ap, args.seed, max(args.episodes, args.fixed_episodes), args.out)
    try:
        kw = env_kwargs(args.env_kwarg)
    except OctscanError as e:
        ap.error(str(e))
    taken = sorted(set(kw) & {"scenario", "schedule", "config"})
    if taken:
        ap.error(f"--env-kwarg {', '.join(taken)}: set by the sweep itself (use --schedule)")
    try:  # a bad keyword or value fails here, in one line, before any episode
        gym.make(args.env, **kw).close()
    except (OctscanError, gym.error.Error, TypeError, ValueError) as e:
        ap.error(f"--env-kwarg: {e}")
    # `octscan evaluate`'s own resolution: unknown names, a backlash compensator on the ideal
    # robot, an agent of another env or an untrusted pickle are refused here, before any work
    cli = argparse.Namespace(
        policy=args.policy, env=args.env, env_default=args.env, env_kwarg=args.env_kwarg,
        seed=args.seed, solver=None, trust_pickle=False, force=False,
    )  # fmt: skip
    try:
        make_policy = cli_policy_factory(cli)
    except OctscanError as e:
        ap.error(str(e))
    result = {
        "env": args.env,
        "schedule": args.schedule,
        "policy": "QPVisualServo.from_env (the default, safe servo)"
        if args.policy == "qp"
        else args.policy,
        "seed": args.seed,
        "surfaces": list(surfaces),
        "env_kwargs": kw,
        "sweep_cost": sweep_cost(args.env),
        "random": random_part(
            args.env, args.episodes, args.seed, surfaces, args.schedule, make_policy, kw
        ),
        "fixed": fixed_part(
            args.env, args.fixed_episodes, args.seed, args.schedule, make_policy, kw
        ),
    }
    print(json.dumps({"sweep_cost": result["sweep_cost"], "random": result["random"]["summary"]}))
    fixed = {k: v.get("finished_frac", v.get("reason")) for k, v in result["fixed"].items()}
    print(json.dumps(fixed, indent=1))
    text = json.dumps(json_safe(result), indent=1, default=float, allow_nan=False)
    with atomic_output(args.out) as tmp:
        tmp.write_text(text)


if __name__ == "__main__":
    main()
