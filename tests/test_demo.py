"""The drift perturbation the evaluation tests use (fast), and one short end-to-end
``chimera demo`` run (slow: it synthesizes a world and runs the full pipeline on it)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from chimera.cli import app
from chimera.core.geometry import make_pose, so3_exp
from chimera.core.trajectory import Trajectory
from chimera.eval import ate, evaluate_trajectory, perturb_trajectory, rpe
from chimera.io import read_tum

QUIET = {
    "position_walk": 0.0,
    "yaw_walk_deg": 0.0,
    "position_noise": 0.0,
    "rotation_noise_deg": 0.0,
}


def flight(seconds: float = 300.0, rate: float = 20.0) -> Trajectory:
    t = np.arange(0.0, seconds, 1.0 / rate)
    pos = np.stack([4 * np.cos(0.1 * t), 3 * np.sin(0.13 * t), 1 + 0.3 * np.sin(0.05 * t)], axis=1)
    rotvec = np.stack([0.05 * np.sin(t), 0.05 * np.cos(0.7 * t), 0.2 * t], axis=1)
    return Trajectory.from_poses(t, make_pose(so3_exp(rotvec), pos))


def test_perturbation_is_seeded_and_zero_when_quiet() -> None:
    gt = flight(30.0)
    a, b = perturb_trajectory(gt, seed=4), perturb_trajectory(gt, seed=4)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.stamps, gt.stamps)
    assert not np.allclose(perturb_trajectory(gt, seed=5).positions, a.positions)
    assert ate(gt, perturb_trajectory(gt, seed=4, **QUIET), align="none").stats["max"] < 1e-9


def test_random_walk_densities_show_up_in_rpe() -> None:
    """Over 1 s pairs a walk of density σ gives RMSE σ·√3 (3D) and σ (yaw, 1D)."""
    gt = flight()
    walk = perturb_trajectory(gt, seed=1, **{**QUIET, "position_walk": 0.05})
    r = rpe(gt, walk, delta=1.0, delta_unit="s")
    assert r.stats["rmse"] == pytest.approx(0.05 * np.sqrt(3.0), rel=0.1)
    yaw = perturb_trajectory(gt, seed=2, **{**QUIET, "yaw_walk_deg": 0.5})
    r = rpe(gt, yaw, delta=1.0, delta_unit="s")
    assert np.sqrt(np.mean(r.rotation_errors_deg**2)) == pytest.approx(0.5, rel=0.12)


def test_default_perturbation_drifts() -> None:
    gt = flight(60.0)
    est = perturb_trajectory(gt, seed=0)
    results = evaluate_trajectory(gt, est, align="none", rpe_delta=1.0, rpe_delta_unit="s")
    errors = results["ate"].errors
    assert errors[:5].max() < 0.03  # starts at the truth (white noise only) ...
    assert results["ate"].stats["rmse"] > 0.05  # ... and drifts away from it
    assert results["rpe"].pairs == 59 and results["rpe"].align == "none"
    sim3 = evaluate_trajectory(gt, est, align="sim3")
    assert sim3["rpe"].align == "sim3" and sim3["rpe"].delta_unit == "m"


@pytest.mark.slow
def test_demo_end_to_end(tmp_path: Path) -> None:
    """The demo synthesizes a world and runs the full pipeline on it (slow: renders ~4 s)."""
    out = tmp_path / "demo"
    res = CliRunner().invoke(
        app, ["demo", "-o", str(out), "--duration", "4", "--seed", "2", "--image-scale", "0.5"]
    )
    assert res.exit_code == 0, res.output
    assert (out / "dataset" / "mav0" / "cam0" / "data.csv").is_file()
    run = out / "runs" / "latest"
    assert run.is_symlink()
    metrics = json.loads((run / "metrics.json").read_text())
    keyframes = read_tum(run / "trajectory.tum")  # the ATE is scored at the keyframes
    assert metrics["vio"]["ate"]["pairs"] == len(keyframes)
    assert len(read_tum(run / "trajectory_pgo.tum")) == len(keyframes)
    assert 0.0 < metrics["pgo"]["ate"]["rmse"] < 0.1
    report = (run / "report.md").read_text()
    for png in ("ate_vio.png", "ate_pgo.png", "timing.png"):
        assert f"]({png})" in report and (run / png).is_file()
    assert (run / "report.html").stat().st_size > 10_000
    assert "ATE pgo" in res.output and "report.html" in res.output
