"""Training curves: Monitor CSV returns and EvalCallback validation returns against steps."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np


def _monitor_returns(monitor_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """Episode returns and cumulative steps from SB3 Monitor CSVs (no pandas needed)."""
    import csv

    rows: list[tuple[float, float, float]] = []
    for f in sorted(monitor_dir.glob("*monitor.csv")):
        with f.open() as fh:
            fh.readline()  # the JSON header line
            rows += [(float(d["t"]), float(d["r"]), float(d["l"])) for d in csv.DictReader(fh)]
    rows.sort()
    if not rows:
        return np.empty(0), np.empty(0)
    arr = np.asarray(rows)  # (n, 3) wall time, return, length
    return arr[:, 1], np.cumsum(arr[:, 2])


def plot_curve(
    runs: Sequence[tuple[Path, int]],
    eval_npzs: Sequence[Path],
    out_png: Path,
    title: str,
    reference: tuple[str, float] | None = None,
) -> None:
    """Training returns (Monitor CSVs of each ``(monitor_dir, step_offset)``, e.g. a run and its
    resumed continuation) and the EvalCallback's validation returns, against environment steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    parts = [_monitor_returns(d) for d, _ in runs]
    r = np.concatenate([p[0] for p in parts]) if parts else np.empty(0)
    t = (
        np.concatenate([p[1] + off for p, (_, off) in zip(parts, runs, strict=True)])
        if parts
        else r
    )
    lows: list[float] = []
    if len(r):
        k = max(1, min(20, len(r) // 5))
        smooth = np.convolve(r, np.ones(k) / k, mode="valid")
        ax.plot(t, r, ".", alpha=0.3, label="training episodes")
        ax.plot(t[k - 1 :], smooth, "-", label=f"training (mean of {k})")
        lows.append(float(np.percentile(r, 10)))
    for i, npz in enumerate(p for p in eval_npzs if p.exists()):
        d = np.load(npz)
        mean = d["results"].mean(1)
        ax.errorbar(
            d["timesteps"],
            mean,
            yerr=d["results"].std(1),
            fmt="o-",
            color="C2",
            label="validation (EvalCallback)" if i == 0 else None,
        )
        lows.append(float(mean.min()))
    if reference is not None:
        ax.axhline(reference[1], color="k", ls="--", lw=1, label=reference[0])
        lows.append(reference[1])
    if lows:  # the first random-exploration episodes would squash the rest of the curve
        top = ax.get_ylim()[1]
        ax.set_ylim(min(lows) - 0.05 * abs(top - min(lows)), top)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episode return (training reward)")
    ax.set_title(title)
    if ax.get_legend_handles_labels()[0]:
        ax.legend()
    fig.tight_layout()
    fig.savefig(out_png, dpi=90)
    plt.close(fig)
