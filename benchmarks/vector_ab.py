"""Script: the batched env's random-action rate at two git revisions, interleaved in one run.

Run: ``python benchmarks/vector_ab.py OLD_REV NEW_REV [--n 4096] [--chunks 16]``. Each revision is
exported (``git archive``) to a temporary directory; one worker process per revision steps its
env in chunks of ``--steps`` steps, the workers take turns (load drifts on a shared machine hit
both alike) and Pendulum-v1 (unwrapped, random actions, as ``baselines.bench_vector``) is timed
between turns. Prints per revision the median and best chunk (wall and CPU env-steps/s, x
Pendulum) and the median of the paired new / old chunk ratios.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

from agents.cli.common import positive_int
from baselines.bench_vector import IDS, _pendulum

WORKER = """
import sys, time
import gymnasium as gym, numpy as np
import octscan_env  # noqa: F401
env_id, n, steps = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
venv = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point")
high = venv.single_action_space.high
actions = (np.random.default_rng(0).uniform(-1, 1, (4, n, 5)) * high).astype(np.float32)
venv.reset(seed=0)
for i in range(10):
    venv.step(actions[i % 4])
print("ready", flush=True)
i = 0
for _ in sys.stdin:
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        venv.step(actions[i % 4])
        i += 1
    print(time.perf_counter() - t0, time.process_time() - c0, flush=True)
"""


REPO = Path(__file__).resolve().parents[1]  # git runs here, whatever the working directory


def check_revision(rev: str) -> None:
    """Raise ``ValueError`` unless ``rev`` names a commit of the repository (read-only)."""
    if rev.startswith("-"):
        raise ValueError(f"{rev!r} is not a git revision")
    try:
        r = subprocess.run(
            ["git", "-C", str(REPO), "rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}"],
            capture_output=True,
            text=True,
        )
    except OSError as e:
        raise ValueError(f"cannot run git ({e.strerror})") from None
    if r.returncode != 0:
        raise ValueError(f"{rev!r} is not a commit of the git repository at {REPO}")


def export(rev: str, out: Path) -> Path:
    """The tree of ``rev`` (git archive) in the new directory ``out``."""
    out.mkdir()
    tar = out.parent / f"{out.name}.tar"
    subprocess.run(["git", "-C", str(REPO), "archive", "-o", str(tar), rev], check=True)
    with tarfile.open(tar) as t:
        t.extractall(out, filter="data")
    return out


def compare(env_id: str, trees: dict[str, Path], n: int, steps: int, chunks: int) -> None:
    workers = {
        name: subprocess.Popen(
            [sys.executable, "-c", WORKER, env_id, str(n), str(steps)],
            cwd=tree,
            env={**os.environ, "PYTHONPATH": str(tree)},
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        for name, tree in trees.items()
    }
    for w in workers.values():
        assert w.stdout is not None and w.stdout.readline().strip() == "ready"
    wall: dict[str, list[float]] = {k: [] for k in workers}
    cpu: dict[str, list[float]] = {k: [] for k in workers}
    pend = []
    for c in range(chunks):
        for name, w in workers.items():
            assert w.stdin is not None and w.stdout is not None
            w.stdin.write("go\n")
            w.stdin.flush()
            t, p = map(float, w.stdout.readline().split())
            wall[name].append(n * steps / t)
            cpu[name].append(n * steps / p)
        pend.append(_pendulum(4000, c, unwrapped=True))
    for w in workers.values():
        assert w.stdin is not None
        w.stdin.close()
        w.wait()
    ref = statistics.median(pend)
    print(f"{env_id}, N={n}: Pendulum-v1 {ref:,.0f} steps/s (median of {chunks})")
    for name in workers:
        m, b = statistics.median(wall[name]), max(wall[name])
        print(
            f"  {name:>4}: wall median {m:>11,.0f} ({m / ref:4.1f}x)  best {b:>11,.0f}"
            f"  | CPU median {statistics.median(cpu[name]):>11,.0f}"
        )
    old, new = list(workers)
    ratio = [b / a for a, b in zip(wall[old], wall[new], strict=True)]
    ratio_cpu = [b / a for a, b in zip(cpu[old], cpu[new], strict=True)]
    print(
        f"  new/old paired: wall {statistics.median(ratio):.3f}, CPU {statistics.median(ratio_cpu):.3f}"
    )


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("old", help="the old git revision")
    ap.add_argument("new", help="the new git revision")
    ap.add_argument("--n", type=positive_int, default=4096, help="envs in the batch")
    ap.add_argument("--steps", type=positive_int, default=30, help="steps per chunk")
    ap.add_argument("--chunks", type=positive_int, default=16, help="chunks per revision")
    ap.add_argument(
        "--ids", nargs="+", choices=IDS, default=list(IDS), help="ids with a batched env"
    )
    args = ap.parse_args(argv)
    for rev in (args.old, args.new):
        try:
            check_revision(rev)
        except ValueError as e:
            ap.error(str(e))
    with tempfile.TemporaryDirectory() as tmp:
        trees = {k: export(getattr(args, k), Path(tmp) / k) for k in ("old", "new")}
        for id_ in args.ids:
            compare(id_, trees, args.n, args.steps, args.chunks)


if __name__ == "__main__":
    main()
