"""``chimera synth`` / ``chimera.datasets.generate``: layout, parse round trip, determinism."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from chimera.cli import main
from chimera.core.geometry import quat_wxyz_to_matrix
from chimera.datasets import EUROC_CAM0, EUROC_CAM1, EUROC_IMU, generate, make_scene, render
from chimera.datasets.generate import INFO_NAME
from chimera.datasets.trajectory import make_trajectory
from chimera.errors import ConfigError
from chimera.io.euroc import EurocDataset

SCALE = 0.25


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "room"
    generate(out, "room", duration=3.0, seed=2, scale=SCALE)  # its speed: benchmarks/synth.py
    return out


def _digests(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def test_layout_is_complete(small):
    mav = small / "mav0"
    for name in ("cam0", "cam1", "depth0", "semantic0"):
        assert (mav / name / "sensor.yaml").read_text().startswith("%YAML:1.0")
        assert len(list((mav / name / "data").glob("*.png"))) == 61
    for name in ("imu0", "state_groundtruth_estimate0"):
        assert (mav / name / "sensor.yaml").read_text().startswith("%YAML:1.0")
        assert (mav / name / "data.csv").is_file()
    assert (small / "semantics/labels.csv").read_text().startswith("id,name,red,green,blue\n0,void")
    info = json.loads((small / INFO_NAME).read_text())
    assert info["scene"] == "room" and info["seed"] == 2 and info["frames"] == 61


def test_reader_round_trip(small):
    ds = EurocDataset.open(small)
    assert ds.problems == []
    assert len(ds) == 61 and len(ds.imu_stamps_ns) == 601
    assert ds.has_depth and ds.has_semantics and ds.has_ground_truth
    cam0 = EUROC_CAM0.scaled(SCALE)
    np.testing.assert_allclose(ds.cam0.intrinsics, cam0.intrinsics)
    np.testing.assert_allclose(ds.cam1.distortion, EUROC_CAM1.distortion)
    np.testing.assert_allclose(ds.cam0.T_BS, EUROC_CAM0.T_BS)
    assert ds.cam0.resolution == (cam0.width, cam0.height) and ds.cam0.rate_hz == 20
    assert ds.imu.rate_hz == 200 and ds.imu.acc_random_walk == EUROC_IMU.acc_random_walk

    gt = ds.ground_truth
    assert gt.velocities is not None and gt.gyro_bias is not None and gt.acc_bias is not None
    traj = make_trajectory(make_scene("room", 2), 3.0, 2)
    t = (gt.stamps_ns - gt.stamps_ns[0]) / 1e9
    st = traj.state(t)
    np.testing.assert_allclose(gt.positions, st.position, atol=1e-12)
    np.testing.assert_allclose(gt.velocities, st.velocity, atol=1e-12)
    np.testing.assert_allclose(quat_wxyz_to_matrix(gt.quats_wxyz), st.rotation, atol=1e-12)
    assert np.abs(gt.gyro_bias).max() > 0  # true biases, not zeros

    # Depth / labels of a frame equal a fresh noise-free render from the ground-truth pose.
    frame = ds.frame(30)
    T = traj.pose(frame.t - ds.frame(0).t) @ EUROC_CAM0.T_BS
    _, depth, labels = render(make_scene("room", 2), cam0, T)
    np.testing.assert_allclose(frame.depth, np.rint(depth * 1000) / 1000, atol=1e-6)
    assert np.array_equal(frame.semantic, labels)
    assert frame.left.shape == (cam0.height, cam0.width) and frame.left.std() > 20
    assert len(frame.imu_stamps_ns) == 10

    points, point_labels = ds.gt_points()
    assert points.shape[1] == 3 and len(points) == len(point_labels) > 100_000
    assert set(np.unique(point_labels)) <= set(ds.labels.ids[1:].tolist())


def test_same_seed_gives_identical_files(tmp_path):
    def run(name: str, seed: int) -> dict[str, str]:
        out = generate(tmp_path / name, "room", duration=1.0, seed=seed, scale=0.2).path
        return _digests(out)

    a, again, b = run("a", 4), run("again", 4), run("b", 5)
    assert a == again
    assert a.keys() == b.keys()
    differing = [k for k in a if a[k] != b[k]]
    assert any(k.startswith("mav0/cam0/data/") for k in differing)
    assert "mav0/imu0/data.csv" in differing and "semantics/gt_labeled_points.npz" in differing


def test_refuses_to_overwrite_foreign_folder(tmp_path):
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    with pytest.raises(ConfigError, match="not empty"):
        generate(foreign, duration=0.2, scale=SCALE)
    with pytest.raises(ConfigError, match="refusing"):
        generate(foreign, duration=0.2, scale=SCALE, overwrite=True)
    assert (foreign / "notes.txt").read_text() == "keep me"
    with pytest.raises(ConfigError, match="unknown scene"):
        generate(tmp_path / "x", scene="castle", duration=1.0)


def _cli(*args: str) -> int:
    with pytest.raises(SystemExit) as e:
        main(list(args))
    return e.value.code


def test_cli_synth(tmp_path, capsys):
    out = tmp_path / "room"
    args = (
        "synth",
        str(out),
        "--scene",
        "room",
        "--duration",
        "0.5",
        "--seed",
        "1",
        "--scale",
        "0.2",
    )
    assert _cli(*args) == 0
    ds = EurocDataset.open(out)
    assert len(ds) == 11 and ds.problems == []
    assert _cli(*args, "--overwrite") == 0
    assert _cli(*args) == 1
    assert "not empty" in capsys.readouterr().err


@pytest.mark.slow
def test_full_size_warehouse(tmp_path):
    report = generate(tmp_path / "wh", "warehouse", duration=2.0, seed=0)
    ds = EurocDataset.open(report.path)
    assert ds.problems == [] and len(ds) == 41
    frame = ds.frame(20)
    assert frame.left.shape == (480, 752) and frame.right.shape == (480, 752)
    assert frame.depth.min() > 0.3 and frame.depth.max() < 40.0
    assert 1 in frame.semantic and len(np.unique(frame.semantic)) >= 3  # floor and objects
    points, labels = ds.gt_points()
    assert len(points) == len(labels) > 5_000_000 and points.min() >= 0.0
