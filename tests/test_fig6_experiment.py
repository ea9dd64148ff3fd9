"""The paper's experiment (§VI-D, fig 6) in simulation: fig-6 CLI and the closed-loop targets."""

from __future__ import annotations

import numpy as np
import pytest

from agents.cli import main
from baselines.experiment import evaluate_backlash_vision


def test_fig6_cli(tmp_path) -> None:
    """One seed, both schedules (the figure's (b) timed and (c) gated panels)."""
    out = tmp_path / "fig6.png"
    argv = ["figure", "--kind", "fig6", "--env", "OCTScanBacklashVision-v0", "--seed", "10000"]
    assert main([*argv, "--out", str(out)]) == 0
    assert out.is_file() and out.stat().st_size > 20_000
    import imageio.v3 as iio

    img = iio.imread(out)
    assert img.ndim == 3 and img.shape[1] > img.shape[0]  # three panels side by side
    assert np.std(img) > 10  # not blank


@pytest.mark.slow
@pytest.mark.parametrize(
    ("schedule", "mean_px", "median_max_px", "coverage"),
    [("gated", 4.64, None, 0.95), ("timed", 5.61, 17.4, None)],
)
def test_backlash_vision_targets(
    schedule: str, mean_px: float, median_max_px: float | None, coverage: float | None
) -> None:
    """20 held-out seeds: the paper's real-robot figures (4.64 px gated, 5.61 / 17.4 px timed,
    orientation 0.016; all points scanned)."""
    r = evaluate_backlash_vision(20, 10000, schedule)
    assert r["image_px"]["avg"] <= mean_px
    if median_max_px is not None:
        assert r["image_px"]["episode_max_median"] <= median_max_px
    if coverage is not None:
        assert r["coverage"]["avg"] >= coverage
    assert r["orientation"]["avg"] <= 0.02
    assert r["safety_violations"] == 0


def test_perception_report_on_the_backlash_robot() -> None:
    """q_ins error and its drift are reported for the backlash vision env, and stay bounded."""
    from baselines.perception_report import perception_report

    rep = perception_report(
        episodes=1, seed=10000, occlusion=False, env_id="OCTScanBacklashVision-v0"
    )
    assert rep["env_id"] == "OCTScanBacklashVision-v0" and rep["estimator"] == "ekf"
    err, drift = rep["q_ins_abs_error"], rep["q_ins_drift"]
    assert err["alpha_rad"]["mean"] < 0.02 and err["beta_rad"]["mean"] < 0.05
    assert err["d_mm"]["mean"] < 0.5
    assert drift["beta_rad"]["last_minus_first"] < 0.02 and drift["d_mm"]["last_minus_first"] < 0.3
    assert rep["camera_translation_mm"]["median"] < 0.3
