"""The demo's perturb + evaluate path (fast), and one short end-to-end ``chimera demo`` run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from chimera.cli import app
from chimera.eval import ate, perturb_trajectory, rpe, save_trajectory_evaluation
from chimera.geometry import make_pose, so3_exp
from chimera.io import Trajectory, read_tum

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


def test_default_perturbation_drifts_and_evaluation_is_written(tmp_path: Path) -> None:
    gt = flight(60.0)
    est = perturb_trajectory(gt, seed=0)
    results = save_trajectory_evaluation(gt, est, tmp_path, align="none", extra={"seed": 0})
    errors = results["ate"].errors
    assert errors[:5].max() < 0.03  # starts at the truth (white noise only) ...
    assert results["ate"].stats["rmse"] > 0.05  # ... and drifts away from it
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["seed"] == 0
    assert metrics["ate"]["rmse"] == pytest.approx(results["ate"].stats["rmse"], rel=1e-12)
    assert metrics["rpe"]["pairs"] == results["rpe"].pairs > 10
    for name in ("ate.json", "ate.png", "rpe.json", "rpe.png"):
        assert (tmp_path / name).stat().st_size > 100


def test_demo_end_to_end(tmp_path: Path) -> None:
    if not hasattr(pytest.importorskip("chimera.datasets"), "generate"):
        pytest.skip("chimera.datasets.generate is not written yet")
    out = tmp_path / "demo"
    res = CliRunner().invoke(
        app, ["demo", "--output-dir", str(out), "--duration", "3", "--seed", "2"]
    )
    assert res.exit_code == 0, res.output
    metrics = json.loads((out / "metrics.json").read_text())
    gt, est = read_tum(out / "ground_truth.tum"), read_tum(out / "estimate.tum")
    assert metrics["ate"]["pairs"] == len(gt) == len(est)
    assert metrics["ate"]["rmse"] == pytest.approx(ate(gt, est).stats["rmse"], rel=1e-9)
    assert 0.0 < metrics["ate"]["rmse"] < 0.5
    assert (out / "dataset" / "mav0" / "cam0" / "data.csv").is_file()
