"""ATE / RPE against perturbations whose error is known in closed form."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from chimera.cli import app, main
from chimera.core.geometry import make_pose, rotation_angle, so3_exp
from chimera.core.trajectory import Trajectory
from chimera.errors import ChimeraError, DataError
from chimera.eval import ate, load_trajectory, rpe
from chimera.io import read_tum, write_tum


def synthetic_gt(seconds: float = 30.0, rate: float = 20.0) -> Trajectory:
    """A smooth 3D flight with turning attitude (non-degenerate for Umeyama)."""
    t = np.arange(0.0, seconds, 1.0 / rate) + 1000.0
    s = t - t[0]
    pos = np.stack([3 * np.cos(0.3 * s), 2 * np.sin(0.4 * s), 1 + 0.5 * np.sin(0.2 * s)], axis=1)
    rotvec = np.stack([0.1 * np.sin(0.5 * s), 0.2 * np.cos(0.3 * s), 0.7 * s], axis=1)
    return Trajectory.from_poses(t, make_pose(so3_exp(rotvec), pos))


def transformed(traj: Trajectory, T: np.ndarray, scale: float = 1.0) -> Trajectory:
    """Apply the similarity ``p -> scale * (R p + t)``, ``R_body -> R R_body``."""
    poses = T @ traj.poses
    poses[:, :3, 3] *= scale
    return Trajectory.from_poses(traj.stamps, poses)


RIGID = make_pose(so3_exp(np.array([0.3, -0.2, 1.1])), np.array([4.0, -2.0, 0.5]))


def test_constant_offset_plus_noise_without_alignment_is_exact() -> None:
    gt = synthetic_gt()
    rng = np.random.default_rng(1)
    offset = np.array([0.05, -0.02, 0.01])
    noise = rng.normal(0.0, 0.01, gt.positions.shape)
    est = Trajectory(gt.stamps, gt.positions + offset + noise, gt.quats_wxyz)
    r = ate(gt, est, align="none")
    expected = np.linalg.norm(offset + noise, axis=1)
    assert r.pairs == len(gt)
    np.testing.assert_allclose(r.errors, expected, rtol=1e-12, atol=1e-12)
    assert r.stats["rmse"] == pytest.approx(np.sqrt(np.mean(expected**2)), rel=1e-12)
    assert r.stats["max"] == pytest.approx(expected.max(), rel=1e-12)
    assert r.stats["median"] == pytest.approx(np.median(expected), rel=1e-12)
    assert r.summary()["rotation_deg"]["max"] < 1e-6


def test_se3_alignment_removes_offset_but_not_noise() -> None:
    gt = synthetic_gt()
    rng = np.random.default_rng(2)
    noise = rng.normal(0.0, 0.02, gt.positions.shape)
    est = Trajectory(gt.stamps, gt.positions + np.array([1.0, 2.0, -0.5]) + noise, gt.quats_wxyz)
    noise_rms = np.sqrt(np.mean(np.sum(noise**2, axis=1)))
    r = ate(gt, est, align="se3")
    assert r.stats["rmse"] == pytest.approx(noise_rms, rel=0.03)
    assert r.stats["rmse"] <= noise_rms  # the fit can only absorb part of the noise


def test_rigid_transform_vanishes_after_se3_not_without_alignment() -> None:
    gt = synthetic_gt()
    est = transformed(gt, RIGID)
    aligned = ate(gt, est, align="se3")
    assert aligned.stats["max"] < 1e-9
    assert aligned.summary()["rotation_deg"]["max"] < 1e-5
    assert aligned.scale == 1.0
    np.testing.assert_allclose(aligned.alignment, np.linalg.inv(RIGID), atol=1e-9)
    raw = ate(gt, est, align="none")
    expected = np.linalg.norm(est.positions - gt.positions, axis=1)
    np.testing.assert_allclose(raw.errors, expected, rtol=1e-12)
    assert raw.stats["rmse"] > 1.0
    angle = np.degrees(rotation_angle(RIGID[:3, :3]))
    np.testing.assert_allclose(raw.rotation_errors_deg, angle, rtol=1e-6)


def test_scaled_copy_vanishes_with_sim3_and_scale_is_recovered() -> None:
    gt = synthetic_gt()
    est = transformed(gt, RIGID, scale=0.37)
    r = ate(gt, est, align="sim3")
    assert r.stats["max"] < 1e-9
    assert r.scale == pytest.approx(1 / 0.37, rel=1e-9)
    assert r.summary()["scale"] == pytest.approx(1 / 0.37, rel=1e-9)
    assert ate(gt, est, align="se3").stats["rmse"] > 0.5


def test_rpe_of_constant_velocity_drift_is_speed_times_delta() -> None:
    gt = synthetic_gt()
    v = np.array([0.02, -0.01, 0.005])
    est = Trajectory(gt.stamps, gt.positions + np.outer(gt.stamps - gt.stamps[0], v), gt.quats_wxyz)
    by_time = rpe(gt, est, delta=1.0, delta_unit="s")
    assert by_time.pairs == 29
    np.testing.assert_allclose(by_time.errors, np.linalg.norm(v), rtol=1e-9)
    np.testing.assert_allclose(np.diff(by_time.stamps), 1.0, atol=1e-9)
    by_frames = rpe(gt, est, delta=20, delta_unit="frames")
    np.testing.assert_allclose(by_frames.errors, by_time.errors, rtol=1e-12)
    by_path = rpe(gt, est, delta=2.0, delta_unit="m")
    dt = np.diff(by_path.stamps)  # consecutive pairs share ends: the next start is this end
    np.testing.assert_allclose(by_path.errors[:-1], np.linalg.norm(v) * dt, rtol=1e-9)
    # RPE is blind to a global rigid transform, which ATE without alignment is not
    moved = rpe(gt, transformed(est, RIGID), delta=1.0, delta_unit="s")
    np.testing.assert_allclose(moved.errors, by_time.errors, rtol=1e-7)


def test_rpe_rotation_of_world_yaw_drift_is_rate_times_delta() -> None:
    gt = synthetic_gt()
    w = np.array([0.0, 0.0, np.radians(2.0)])  # 2 deg/s about world z
    drift = so3_exp(np.outer(gt.stamps - gt.stamps[0], w))
    est = Trajectory.from_poses(gt.stamps, make_pose(drift @ gt.rotations, gt.positions))
    r = rpe(gt, est, delta=2.0, delta_unit="s")
    np.testing.assert_allclose(r.rotation_errors_deg, 4.0, rtol=1e-7)


def test_association_subsamples_and_non_overlap_is_a_clear_error() -> None:
    gt = synthetic_gt()
    sub = Trajectory(gt.stamps[::5] + 0.004, gt.positions[::5], gt.quats_wxyz[::5])
    assert ate(gt, sub).pairs == len(sub)
    late = Trajectory(gt.stamps + 500.0, gt.positions, gt.quats_wxyz)
    with pytest.raises(ChimeraError, match=r"max time diff 0\.01 s"):
        ate(gt, late)
    with pytest.raises(ChimeraError, match="no pose pair"):
        rpe(gt, gt, delta=1000.0, delta_unit="m")


def test_degenerate_alignment_is_a_clear_error() -> None:
    still = Trajectory(np.arange(10.0), np.zeros((10, 3)), np.tile([1.0, 0, 0, 0], (10, 1)))
    with pytest.raises(ChimeraError, match="alignment"):
        ate(still, still, align="se3")
    assert ate(still, still, align="none").stats["max"] == 0.0


def test_real_tum_ground_truth_rigidly_moved(shared_data) -> None:
    gt = read_tum(shared_data("tum_rgbd_groundtruth", "freiburg1_xyz-groundtruth.txt"))
    est = transformed(gt, RIGID)
    assert ate(gt, est, align="se3").stats["rmse"] < 1e-9
    assert ate(gt, est, align="none").stats["rmse"] > 1.0


def test_euroc_csv_as_ground_truth(shared_data, tmp_path: Path) -> None:
    csv = shared_data("euroc_extras", "V1_02_medium_state_groundtruth_estimate0.csv")
    gt = load_trajectory(csv)
    est = Trajectory(gt.stamps[::20], gt.positions[::20] + 0.01, gt.quats_wxyz[::20])
    write_tum(tmp_path / "est.tum", est)
    r = ate(gt, read_tum(tmp_path / "est.tum"), align="none")
    assert r.pairs == len(est)
    np.testing.assert_allclose(r.errors, 0.01 * np.sqrt(3), rtol=1e-6)


def test_dataset_folder_without_ground_truth_is_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "mav0" / "cam0").mkdir(parents=True)
    with pytest.raises(DataError, match="no ground truth"):
        load_trajectory(tmp_path)


def test_euroc_folder_as_ground_truth(euroc_micro: Path, tmp_path: Path) -> None:
    gt = load_trajectory(euroc_micro)
    assert len(gt) == 28712 and gt.duration > 140.0  # V1_01's full 200 Hz ground truth
    est = transformed(gt, RIGID)
    write_tum(
        tmp_path / "est.tum",
        Trajectory(est.stamps[::10], est.positions[::10], est.quats_wxyz[::10]),
    )
    r = ate(gt, read_tum(tmp_path / "est.tum"), align="se3")
    assert r.pairs == len(range(0, len(gt), 10))
    assert r.stats["max"] < 1e-6


def test_cli_ate_and_rpe_write_json_and_png(tmp_path: Path) -> None:
    gt = synthetic_gt()
    rng = np.random.default_rng(3)
    est = Trajectory(
        gt.stamps, gt.positions + rng.normal(0, 0.01, gt.positions.shape), gt.quats_wxyz
    )
    write_tum(tmp_path / "gt.tum", gt)
    write_tum(tmp_path / "est.tum", est)
    runner = CliRunner()
    out = tmp_path / "out"
    res = runner.invoke(
        app, ["eval", "ate", str(tmp_path / "gt.tum"), str(tmp_path / "est.tum"), "-o", str(out)]
    )
    assert res.exit_code == 0, res.output
    data = json.loads((out / "ate.json").read_text())
    for key in ("rmse", "mean", "median", "max", "pairs", "std", "min", "align", "scale"):
        assert key in data
    assert data["pairs"] == len(gt)
    assert data["rmse"] == pytest.approx(ate(gt, est).stats["rmse"], rel=1e-12)
    assert (out / "ate.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rpe_args = ["--delta", "10", "--delta-unit", "frames", "-o", str(out)]
    res = runner.invoke(
        app, ["eval", "rpe", str(tmp_path / "gt.tum"), str(tmp_path / "est.tum"), *rpe_args]
    )
    assert res.exit_code == 0, res.output
    data = json.loads((out / "rpe.json").read_text())
    assert data["delta_unit"] == "frames" and data["pairs"] == (len(gt) - 1) // 10
    assert (out / "rpe.png").is_file()


def test_cli_errors_are_one_line(tmp_path: Path, capsys) -> None:
    gt = synthetic_gt()
    write_tum(tmp_path / "gt.tum", gt)
    write_tum(tmp_path / "late.tum", Trajectory(gt.stamps + 500.0, gt.positions, gt.quats_wxyz))
    (tmp_path / "bad.tum").write_text("1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 1\n")
    for est, message in (
        ("late.tum", "max time diff 0.01 s"),
        ("bad.tum", "bad.tum:2: expected 8"),
    ):
        with pytest.raises(SystemExit) as exit_info:
            main(
                ["eval", "ate", str(tmp_path / "gt.tum"), str(tmp_path / est), "-o", str(tmp_path)]
            )
        assert exit_info.value.code == 1
        err = capsys.readouterr().err
        assert message in " ".join(err.split()) and "Traceback" not in err


def test_cli_leaves_home_alone_and_prints_no_warnings(tmp_path: Path) -> None:
    """evo's tools would create ~/.evo; only evo.core is used, so HOME stays untouched."""
    gt = synthetic_gt(5.0)
    write_tum(tmp_path / "gt.tum", gt)
    write_tum(tmp_path / "est.tum", transformed(gt, RIGID))
    home = tmp_path / "home"
    home.mkdir()
    env = {**os.environ, "HOME": str(home), "MPLCONFIGDIR": str(tmp_path / "mpl")}
    args = ["eval", "ate", str(tmp_path / "gt.tum"), str(tmp_path / "est.tum"), "-o", str(tmp_path)]
    r = subprocess.run(
        [sys.executable, "-m", "chimera", *args],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert r.returncode == 0, r.stderr
    assert list(home.iterdir()) == []
    assert "warn" not in r.stderr.lower()
    assert "ATE se3" in r.stdout


def test_rotation_errors_match_evo_pose_relation() -> None:
    """The batched rotation errors are evo's ``rotation_angle_deg`` relation, pose by pose."""
    from evo.core import metrics, sync
    from evo.core.trajectory import PoseTrajectory3D

    gt = synthetic_gt(10.0)
    rng = np.random.default_rng(5)
    jitter = so3_exp(rng.normal(0.0, 0.02, (len(gt), 3)))
    est = Trajectory.from_poses(gt.stamps, make_pose(gt.rotations @ jitter, gt.positions))

    def evo(traj: Trajectory) -> PoseTrajectory3D:
        return PoseTrajectory3D(traj.positions, traj.quats_wxyz, traj.stamps)

    ref, e = sync.associate_trajectories(evo(gt), evo(est))
    ape = metrics.APE(metrics.PoseRelation.rotation_angle_deg)
    ape.process_data((ref, e))
    np.testing.assert_allclose(ate(gt, est, align="none").rotation_errors_deg, ape.error, atol=1e-6)
    pairs = metrics.RPE(
        metrics.PoseRelation.rotation_angle_deg, delta=1, delta_unit=metrics.Unit.frames
    )
    pairs.process_data((ref, e))
    r = rpe(gt, est, delta=1, delta_unit="frames")
    np.testing.assert_allclose(r.rotation_errors_deg, pairs.error, atol=1e-6)
