"""Semi-real sequences: real EuRoC V1_02 IMU rows and motion, rendered cameras in a scene
built around the recorded path (``chimera synth --motion-from --imu-from``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation, Slerp

from chimera.cli import main
from chimera.datasets import EUROC_CAM0, EUROC_IMU
from chimera.io.euroc import EurocDataset

SCALE = 0.2
SPAN_S = 2.0


@pytest.fixture(scope="module")
def sources(shared_data) -> tuple[Path, Path]:
    root = shared_data("euroc_extras")
    return (
        root / "V1_02_medium_state_groundtruth_estimate0.csv",
        root / "V1_02_medium_excerpt_40s/mav0/imu0/data.csv",
    )


@pytest.fixture(scope="module")
def semi_real(sources, tmp_path_factory) -> Path:
    gt, imu = sources
    out = tmp_path_factory.mktemp("semireal") / "v102"
    args = ["synth", str(out), "--motion-from", str(gt), "--imu-from", str(imu)]
    args += ["--duration", str(SPAN_S), "--scale", str(SCALE), "--seed", "3"]
    with pytest.raises(SystemExit) as e:
        main(args)
    assert e.value.code == 0
    return out


def _data_lines(path: Path) -> list[bytes]:
    return [line for line in path.read_bytes().splitlines(keepends=True) if line[:1] != b"#"]


def test_imu_rows_are_byte_identical_to_the_source(semi_real, sources):
    gt_path, imu_path = sources
    written = (semi_real / "mav0/imu0/data.csv").read_bytes()
    source = imu_path.read_bytes()
    assert written.splitlines()[0] == source.splitlines()[0]  # the source's header line
    rows, src = _data_lines(semi_real / "mav0/imu0/data.csv"), _data_lines(imu_path)
    first = src.index(rows[0])
    assert rows == src[first : first + len(rows)]  # one contiguous block, every byte equal
    assert len(rows) == round(SPAN_S * 200) + 1
    # The block starts at the first IMU sample inside the ground truth.
    gt_first = int(_data_lines(gt_path)[0].split(b",")[0])
    stamps = [int(r.split(b",")[0]) for r in src]
    assert stamps[first] >= gt_first > stamps[first - 1]


def test_camera_stamps_are_every_10th_imu_stamp(semi_real):
    ds = EurocDataset.open(semi_real)
    assert ds.problems == []
    assert np.array_equal(ds.stereo_stamps_ns, ds.imu_stamps_ns[::10])
    assert len(ds) == round(SPAN_S * 20) + 1


def test_ground_truth_is_the_source_shifted(semi_real, sources):
    gt_path, _ = sources
    info = json.loads((semi_real / "chimera_synth.json").read_text())
    offset = np.array(info["world_offset_m"])
    written = _data_lines(semi_real / "mav0/state_groundtruth_estimate0/data.csv")
    src = {r.split(b",")[0]: r for r in _data_lines(gt_path)}
    assert len(written) == info["ground_truth_rows"] >= 0.99 * SPAN_S * 200
    for row in written:
        a, b = row.strip().split(b","), src[row.split(b",")[0]].strip().split(b",")
        assert a[4:] == b[4:]  # quaternion, velocity, biases: the source's text
        np.testing.assert_allclose(
            np.array(a[1:4], float), np.array(b[1:4], float) + offset, rtol=0, atol=1e-12
        )
    imu_yaml = (semi_real / "mav0/imu0/sensor.yaml").read_text()
    assert f"gyroscope_noise_density: {EUROC_IMU.gyro_noise_density!r}" in imu_yaml
    assert "accelerometer_noise_density: 0.002" in imu_yaml


def _shifted_poses(gt_path: Path, offset: np.ndarray, stamps_ns: np.ndarray) -> np.ndarray:
    """Independent interpolation of the source ground truth (scipy Slerp)."""
    raw = np.loadtxt(gt_path, delimiter=",", comments="#", dtype=np.float64)
    t_ns = np.array([int(r.split(b",")[0]) for r in _data_lines(gt_path)], dtype=np.int64)
    t = (t_ns - stamps_ns[0]) / 1e9
    q = raw[:, 4:8]
    slerp = Slerp(t, Rotation.from_quat(np.c_[q[:, 1:], q[:, :1]]))
    tq = (stamps_ns - stamps_ns[0]) / 1e9
    T = np.tile(np.eye(4), (len(tq), 1, 1))
    T[:, :3, :3] = slerp(tq).as_matrix()
    T[:, :3, 3] = np.stack([np.interp(tq, t, raw[:, 1 + k]) for k in range(3)], 1) + offset
    return T


def test_rendered_depth_lies_on_the_scene_seen_from_the_shifted_ground_truth(semi_real, sources):
    gt_path, _ = sources
    ds = EurocDataset.open(semi_real)
    info = json.loads((semi_real / "chimera_synth.json").read_text())
    poses = _shifted_poses(gt_path, np.array(info["world_offset_m"]), ds.stereo_stamps_ns)
    gtp = ds.gt_points()
    assert gtp is not None
    points = gtp[0]
    tree = cKDTree(points)
    cam = EUROC_CAM0.scaled(SCALE)
    rays = cam.pixel_rays()
    for j in (0, 20, len(ds) - 1):
        depth = ds.frame(j).depth
        ok = depth > 0
        P = np.c_[rays[ok] * depth[ok, None], depth[ok]]
        T = poses[j] @ EUROC_CAM0.T_BS
        world = P @ T[:3, :3].T + T[:3, 3]
        d, _ = tree.query(world)
        # GT surface samples every 2 cm (<= 1.5 cm to a sample) plus 0.5 mm depth quantization.
        assert np.percentile(d, 99) < 0.016 and ok.mean() > 0.99
    # A 2 cm error of the path would show: shifted poses break the agreement.
    T = poses[20] @ EUROC_CAM0.T_BS
    depth = ds.frame(20).depth
    P = np.concatenate([rays * depth[..., None], depth[..., None]], axis=2).reshape(-1, 3)
    shifted = P @ T[:3, :3].T + T[:3, 3] + np.array([0.0, 0.0, 0.05])
    assert np.percentile(tree.query(shifted)[0], 90) > 0.02


def test_scene_encloses_the_path_with_clearance(semi_real):
    ds = EurocDataset.open(semi_real)
    info = json.loads((semi_real / "chimera_synth.json").read_text())
    size = np.array(info["scene_size_m"])
    p = ds.ground_truth.positions
    assert np.all(p.min(axis=0)[:2] >= 1.5) and np.all(p.max(axis=0)[:2] <= size[:2] - 1.5)
    assert p[:, 2].min() >= 0.5 and p[:, 2].max() <= size[2] - 0.5
    gtp = ds.gt_points()
    assert gtp is not None
    points = gtp[0]
    # Nearest surface sample is never nearer than the true surface: clearance >= 0.5 m.
    assert cKDTree(points).query(p)[0].min() >= 0.5
    assert info["path_clearance_m"] >= 0.5 and info["mode"] == "semi-real"


def test_scene_grows_around_a_path_larger_than_the_room():
    from chimera.datasets import scene_around_path

    s = np.linspace(0.0, 1.0, 400)
    path = np.stack([-3.0 + 15.0 * s, 2.0 * np.sin(6 * s), 1.2 + 0.3 * np.cos(9 * s)], axis=1)
    scene, offset = scene_around_path("room", 5, path)
    assert scene.size[0] >= 15.0 + 2 * (1.0 + 0.5) and scene.size[1] >= 8.0
    moved = path + offset
    assert offset[2] == 0.0  # real heights kept when they fit
    assert scene.distance_to_obstacles(moved).min() >= 0.5
    assert np.all(moved.min(axis=0)[:2] >= 1.5)
    assert np.all(moved.max(axis=0)[:2] <= scene.size[:2] - 1.5)
    assert scene.n_boxes > 20  # the walls stay furnished
