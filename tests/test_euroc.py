"""EuRoC ASL reader: round trips, every validation error (file and line), the real micro dataset."""

from __future__ import annotations

import itertools
import re
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from chimera.errors import DataError
from chimera.io import EurocDataset, read_euroc_ground_truth, read_euroc_imu, read_tum
from chimera.io.euroc import match_stamps
from tiny_euroc import (
    CAM0_T_BS,
    CAM1_T_BS,
    D0,
    HEIGHT,
    IMU_DT_NS,
    K0,
    T0_NS,
    WIDTH,
    TinyEuroc,
    write_tiny_euroc,
)


@pytest.fixture
def tiny(tmp_path: Path) -> TinyEuroc:
    return write_tiny_euroc(tmp_path / "ds")


def _edit_line(path: Path, lineno: int, new: str | None) -> None:
    """Replace (or delete, for None) 1-based line ``lineno`` of a text file."""
    lines = path.read_text().splitlines()
    if new is None:
        del lines[lineno - 1]
    else:
        lines[lineno - 1] = new
    path.write_text("\n".join(lines) + "\n")


# -- round trips ---------------------------------------------------------------------------


def test_round_trip_every_stream(tiny: TinyEuroc) -> None:
    ds = EurocDataset.open(tiny.root)
    assert ds.problems == []
    assert len(ds) == 6
    np.testing.assert_array_equal(ds.stereo_stamps_ns, tiny.frame_stamps)
    np.testing.assert_array_equal(ds.imu_stamps_ns, tiny.imu_stamps)
    np.testing.assert_array_equal(ds.imu_gyro, tiny.gyro)  # repr → float is exact
    np.testing.assert_array_equal(ds.imu_acc, tiny.acc)
    gt = ds.ground_truth
    assert gt is not None and gt.velocities is not None
    np.testing.assert_array_equal(gt.stamps_ns, tiny.gt_stamps)
    np.testing.assert_array_equal(gt.positions, tiny.gt[:, 0:3])
    np.testing.assert_allclose(gt.quats_wxyz, tiny.gt[:, 3:7], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(gt.velocities, tiny.gt[:, 7:10])
    np.testing.assert_array_equal(gt.gyro_bias, tiny.gt[:, 10:13])
    np.testing.assert_array_equal(gt.acc_bias, tiny.gt[:, 13:16])
    traj = gt.trajectory()
    np.testing.assert_allclose(traj.stamps, tiny.gt_stamps / 1e9, rtol=0, atol=1e-6)
    assert ds.has_ground_truth and ds.has_depth and ds.has_semantics

    for k, frame in enumerate(ds):
        assert frame.index == k and frame.stamp_ns == tiny.frame_stamps[k]
        np.testing.assert_array_equal(frame.left, tiny.left[k])
        np.testing.assert_array_equal(frame.right, tiny.right[k])
        assert frame.depth is not None and frame.depth.dtype == np.float32
        np.testing.assert_allclose(frame.depth, tiny.depth_mm[k] / 1000.0, rtol=1e-6)
        np.testing.assert_array_equal(frame.semantic, tiny.labels[k])
    assert ds.labels is not None
    assert ds.labels.names == ["void", "wall", "floor", "chair"]
    np.testing.assert_array_equal(ds.labels.colors[3], [255, 0, 0])
    pts = ds.gt_points()
    assert pts is not None and pts[0].shape == (50, 3) and pts[0].dtype == np.float64
    assert pts[1].dtype == np.int64  # one reader (io.gt_points) for the dataset and eval map


def test_calibration_round_trip(tiny: TinyEuroc) -> None:
    ds = EurocDataset.open(tiny.root)
    np.testing.assert_array_equal(ds.cam0.T_BS, CAM0_T_BS)
    np.testing.assert_allclose(ds.cam1.T_BS, CAM1_T_BS, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(ds.cam0.intrinsics, K0)
    np.testing.assert_array_equal(ds.cam1.intrinsics, K0 + 0.5)
    np.testing.assert_array_equal(ds.cam0.K, [[K0[0], 0, K0[2]], [0, K0[1], K0[3]], [0, 0, 1]])
    np.testing.assert_array_equal(ds.cam0.distortion, D0)
    assert ds.cam0.resolution == (WIDTH, HEIGHT) and ds.cam0.rate_hz == 20.0
    assert ds.imu.rate_hz == 200.0
    assert (ds.imu.gyro_noise_density, ds.imu.gyro_random_walk) == (1.6968e-4, 1.9393e-5)
    assert (ds.imu.acc_noise_density, ds.imu.acc_random_walk) == (2e-3, 3e-3)


def test_imu_between_frames(tiny: TinyEuroc) -> None:
    """Frame k holds the samples in (stamp[k-1], stamp[k]]; the first one all up to its stamp."""
    ds = EurocDataset.open(tiny.root)
    frames = list(ds)
    assert len(frames[0].imu_stamps_ns) == 3  # two before the first frame, one at it
    assert [len(f.imu_stamps_ns) for f in frames[1:]] == [10] * 5
    for prev, cur in itertools.pairwise(frames):
        assert (cur.imu_stamps_ns > prev.stamp_ns).all()
        assert (cur.imu_stamps_ns <= cur.stamp_ns).all()
        assert cur.imu_stamps_ns[-1] == cur.stamp_ns
    joined = np.concatenate([f.imu_gyro for f in frames])
    np.testing.assert_array_equal(joined, tiny.gyro)
    assert ds.frame(-1).stamp_ns == tiny.frame_stamps[-1]
    with pytest.raises(IndexError):
        ds.frame(6)


def test_eight_column_ground_truth_crlf_and_optional_folders(tmp_path: Path) -> None:
    t = write_tiny_euroc(tmp_path, gt_columns=8, depth=False, semantic=False, newline="\r\n")
    csv = tmp_path / "mav0" / "imu0" / "data.csv"
    csv.write_bytes(csv.read_bytes().replace(b",", b" , ", 3))  # stray spaces around commas
    cam0 = tmp_path / "mav0" / "cam0" / "data.csv"
    cam0.write_bytes(cam0.read_bytes().replace(b"#timestamp", b"timestamp"))  # header without '#'
    ds = EurocDataset.open(tmp_path / "mav0")  # the mav0 folder itself is accepted too
    gt = ds.ground_truth
    assert gt is not None and gt.velocities is None and gt.acc_bias is None
    np.testing.assert_array_equal(gt.positions, t.gt[:, 0:3])
    assert not ds.has_depth and not ds.has_semantics and ds.labels is None
    assert ds.gt_points() is None
    assert len(ds) == 6 and ds.problems == []
    frame = ds.frame(0)
    assert frame.depth is None and frame.semantic is None
    np.testing.assert_array_equal(ds.imu_gyro, t.gyro)


def test_images_load_lazily(tiny: TinyEuroc) -> None:
    ds = EurocDataset.open(tiny.root)
    png = tiny.root / "mav0" / "cam1" / "data" / f"{tiny.frame_stamps[2]}.png"
    png.write_bytes(b"not a png")  # damaged after opening: only noticed when accessed
    frame = ds.frame(2)
    np.testing.assert_array_equal(frame.left, tiny.left[2])
    with pytest.raises(DataError, match=re.escape(str(png)) + ".*unreadable image"):
        _ = frame.right


def test_image_with_wrong_size(tiny: TinyEuroc) -> None:
    png = tiny.root / "mav0" / "depth0" / "data" / f"{tiny.frame_stamps[0]}.png"
    cv2.imwrite(str(png), np.zeros((5, 7), np.uint16))
    with pytest.raises(DataError, match=re.escape(str(png)) + ".*7x5, sensor.yaml says 32x24"):
        _ = EurocDataset.open(tiny.root).frame(0).depth


def test_depth_must_be_16_bit(tiny: TinyEuroc) -> None:
    png = tiny.root / "mav0" / "depth0" / "data" / f"{tiny.frame_stamps[1]}.png"
    cv2.imwrite(str(png), np.zeros((HEIGHT, WIDTH), np.uint8))
    with pytest.raises(DataError, match="16-bit"):
        _ = EurocDataset.open(tiny.root).frame(1).depth


# -- non-fatal problems: reported in ds.problems, frame skipped ------------------------------


def test_unmatched_stereo_frames_are_reported_and_skipped(tiny: TinyEuroc) -> None:
    mav0 = tiny.root / "mav0"
    _edit_line(mav0 / "cam1" / "data.csv", 4, None)  # drop cam1 frame 2 (header is line 1)
    ds = EurocDataset.open(tiny.root)
    assert len(ds) == 5
    assert tiny.frame_stamps[2] not in ds.stereo_stamps_ns
    cam0_csv = mav0 / "cam0" / "data.csv"
    assert f"{cam0_csv}:4: cam0 frame {tiny.frame_stamps[2]} has no cam1 frame (skipped)" in (
        ds.problems
    )
    assert any("depth0 image" in p and "matches no stereo frame" in p for p in ds.problems)
    # the IMU of the skipped frame goes to the next one
    assert len(ds.frame(2).imu_stamps_ns) == 20


def test_listed_png_that_does_not_exist_is_reported(tiny: TinyEuroc) -> None:
    (tiny.root / "mav0" / "cam0" / "data" / f"{tiny.frame_stamps[3]}.png").unlink()
    ds = EurocDataset.open(tiny.root)
    csv = tiny.root / "mav0" / "cam0" / "data.csv"
    assert (
        f"{csv}:5: image data/{tiny.frame_stamps[3]}.png does not exist (frame skipped)"
        in ds.problems
    )
    assert any(p.startswith(f"{tiny.root / 'mav0' / 'cam1' / 'data.csv'}:5:") for p in ds.problems)
    assert len(ds) == 5


def test_many_problems_are_summarized(tmp_path: Path) -> None:
    t = write_tiny_euroc(tmp_path, n_frames=12, depth=False, semantic=False)
    for s in t.frame_stamps[:9]:
        (tmp_path / "mav0" / "cam1" / "data" / f"{s}.png").unlink()
    ds = EurocDataset.open(tmp_path)
    missing = [p for p in ds.problems if "cam1/data.csv:" in p and "does not exist" in p]
    assert len(missing) == 5
    assert any(p.startswith("... and 4 more: cam1 images") for p in ds.problems)
    assert len(ds) == 3


def test_depth_not_matching_camera_is_reported(tiny: TinyEuroc) -> None:
    csv = tiny.root / "mav0" / "semantic0" / "data.csv"
    _edit_line(csv, 3, f"{tiny.frame_stamps[1] + 7_000_000},{tiny.frame_stamps[1]}.png")
    ds = EurocDataset.open(tiny.root)
    assert f"{csv}:3: semantic0 image {tiny.frame_stamps[1] + 7_000_000} matches no stereo " \
        "frame (ignored)" in ds.problems  # fmt: skip
    assert f"{csv}: 1 of 6 stereo frames have no semantic0 image" in ds.problems
    assert ds.frame(1).semantic is None and ds.frame(2).semantic is not None
    assert len(ds) == 6


def test_small_stamp_jitter_still_pairs(tiny: TinyEuroc) -> None:
    csv = tiny.root / "mav0" / "cam1" / "data.csv"
    s = tiny.frame_stamps[0]
    _edit_line(csv, 2, f"{s + 300},{s}.png")
    assert len(EurocDataset.open(tiny.root)) == 6
    assert len(EurocDataset.open(tiny.root, sync_tolerance_ns=0)) == 5


def test_imu_gaps_and_coverage_are_reported(tiny: TinyEuroc) -> None:
    csv = tiny.root / "mav0" / IMU
    lines = csv.read_text().splitlines()
    del lines[20:24]  # four samples dropped: a 25 ms gap before (new) line 21
    del lines[-3:]  # the IMU now ends before the last frame
    csv.write_text("\n".join(lines) + "\n")
    ds = EurocDataset.open(tiny.root)
    assert ds.problems == [
        f"{csv}: 1 stereo frames follow the last IMU sample",
        f"{csv}:21: IMU gap of 25.0 ms (200 Hz expected)",
    ]


def test_missing_ground_truth_csv_is_a_problem(tiny: TinyEuroc) -> None:
    (tiny.root / "mav0" / "state_groundtruth_estimate0" / "data.csv").unlink()
    ds = EurocDataset.open(tiny.root)
    assert not ds.has_ground_truth
    assert any("state_groundtruth_estimate0/data.csv: file not found" in p for p in ds.problems)


def test_semantic_images_without_label_table_is_a_problem(tiny: TinyEuroc) -> None:
    (tiny.root / "semantics" / "labels.csv").unlink()
    ds = EurocDataset.open(tiny.root)
    assert ds.has_semantics and ds.labels is None
    assert ds.problems == [f"{tiny.root / 'semantics' / 'labels.csv'}: file not found (label names "
                           "and colours unknown)"]  # fmt: skip


def test_match_stamps_is_one_to_one() -> None:
    a = np.array([0, 100, 200, 300])
    b = np.array([1, 99, 101, 305])
    ia, ib = match_stamps(a, b, tol_ns=10)
    assert ia.tolist() == [0, 1, 3] and ib.tolist() == [0, 1, 3]


# -- fatal problems: DataError naming file (and line) ----------------------------------------

Mutation = Callable[[Path], None]


def _replace_line(rel: str, lineno: int, text: str | None) -> Mutation:
    return lambda root: _edit_line(root / "mav0" / rel, lineno, text)


def _remove(rel: str) -> Mutation:
    def go(root: Path) -> None:
        p = root / rel
        if p.is_dir():
            for f in sorted(p.rglob("*"), reverse=True):
                f.unlink() if f.is_file() else f.rmdir()
            p.rmdir()
        else:
            p.unlink()

    return go


def _yaml_edit(rel: str, old: str, new: str) -> Mutation:
    def go(root: Path) -> None:
        p = root / "mav0" / rel
        text = p.read_text()
        assert old in text
        p.write_text(text.replace(old, new))

    return go


IMU = "imu0/data.csv"


def _imu_row(lineno: int, gyro_y: str = "0.0") -> str:
    """The tiny dataset's IMU row for ``lineno`` with its true stamp and made-up values."""
    stamp = T0_NS - 2 * IMU_DT_NS + (lineno - 2) * IMU_DT_NS
    return f"{stamp},0.0,{gyro_y},0.0,0.0,0.0,9.8"


GT = "state_groundtruth_estimate0/data.csv"
CAM0 = "cam0/data.csv"
FATAL = {
    "missing mav0": (_remove("mav0"), "..", None, "missing folder mav0/"),
    "missing cam1": (_remove("mav0/cam1"), "", None, "missing folder cam1/"),
    "missing imu csv": (_remove("mav0/imu0/data.csv"), IMU, None, "file not found"),
    "missing cam yaml": (_remove("mav0/cam0/sensor.yaml"), "cam0/sensor.yaml", None, "not found"),
    "missing image dir": (_remove("mav0/cam1/data"), "cam1/data", None, "missing image folder"),
    "imu unsorted": (_replace_line(IMU, 5, _imu_row(2)), IMU, 5, "unsorted timestamp"),
    "imu duplicate": (_replace_line(IMU, 3, _imu_row(2)), IMU, 3, "duplicate timestamp"),
    "imu NaN": (_replace_line(IMU, 7, _imu_row(7, "nan")), IMU, 7, "NaN"),
    "imu columns": (_replace_line(IMU, 6, _imu_row(6)[:-4]), IMU, 6, "expected 7"),
    "imu text": (_replace_line(IMU, 4, _imu_row(4, "x")), IMU, 4, "not a number"),
    "imu float stamp": (_replace_line(IMU, 2, "1.4e18,0,0,0,0,0,9.8"), IMU, 2, "integer number"),
    "imu empty": (lambda r: (r / "mav0" / IMU).write_text("#timestamp\n"), IMU, None, "no data"),
    "gt columns": (_replace_line(GT, 9, "1403715273302142976,1,2,3,1,0,0,0,5"), GT, 9, "17 or 8"),
    "gt mixed widths": (
        _replace_line(GT, 4, "1403715273272142976,1,2,3,1,0,0,0"),
        GT,
        4,
        "but line 2 has 17",
    ),
    "gt quaternion": (
        _replace_line(GT, 3, "1403715273267142976,1,2,3,0,0,0,0,0,0,0,0,0,0,0,0,0"),
        GT,
        3,
        "quaternion norm",
    ),
    "cam duplicate": (_replace_line(CAM0, 3, "1403715273262142976,x.png"), CAM0, 3, "duplicate"),
    "cam empty": (
        lambda r: (r / "mav0" / "cam1" / "data.csv").write_text("#timestamp [ns],filename\n"),
        "cam1/data.csv",
        None,
        "no frames listed",
    ),
    "cam columns": (_replace_line(CAM0, 4, "1403715273362142976"), CAM0, 4, "expected 2 columns"),
    "yaml syntax": (
        _yaml_edit("cam1/sensor.yaml", "rate_hz: 20", "rate_hz: [20"),
        "cam1/sensor.yaml",
        14,
        "YAML",
    ),
    "yaml missing key": (
        _yaml_edit("imu0/sensor.yaml", "gyroscope_random_walk", "gyro_rw"),
        "imu0/sensor.yaml",
        None,
        "missing key 'gyroscope_random_walk'",
    ),
    "yaml T_BS size": (
        _yaml_edit("cam0/sensor.yaml", "data: [0.0148655429818, ", "data: ["),
        "cam0/sensor.yaml",
        7,
        "'T_BS' must have 16 values, got 15",
    ),
    "yaml model": (
        _yaml_edit("cam0/sensor.yaml", "radial-tangential", "equidistant"),
        "cam0/sensor.yaml",
        17,
        "unsupported distortion_model 'equidistant'",
    ),
    "yaml intrinsics": (
        _yaml_edit("cam0/sensor.yaml", "intrinsics: [30.5,", "intrinsics: [nan,"),
        "cam0/sensor.yaml",
        16,
        "NaN",
    ),
    "yaml rate": (
        _yaml_edit("imu0/sensor.yaml", "rate_hz: 200", "rate_hz: -1"),
        "imu0/sensor.yaml",
        7,
        "'rate_hz' must be positive",
    ),
    "labels": (
        lambda r: (r / "semantics" / "labels.csv").write_text(
            "id,name,red,green,blue\n0,void,0,0\n"
        ),
        "../semantics/labels.csv",
        2,
        "expected 5 columns",
    ),
}


@pytest.mark.parametrize("case", list(FATAL))
def test_fatal_problem_names_file_and_line(tiny: TinyEuroc, case: str) -> None:
    mutate, rel, line, message = FATAL[case]
    mutate(tiny.root)
    with pytest.raises(DataError) as info:
        EurocDataset.open(tiny.root)
    err = info.value
    expected = (tiny.root / "mav0" / rel).resolve()
    assert err.path is not None and err.path.resolve() == expected
    assert err.line == line
    where = f"{err.path}:{line}: " if line is not None else f"{err.path}: "
    assert str(err).startswith(where)
    assert message in str(err).splitlines()[0]


def test_all_fatal_problems_are_reported_together(tiny: TinyEuroc) -> None:
    _edit_line(tiny.root / "mav0" / IMU, 5, "1,0,0,0,0,0,9.8")
    _edit_line(tiny.root / "mav0" / GT, 6, "1403715273287142976,1,2")
    with pytest.raises(DataError) as info:
        EurocDataset.open(tiny.root)
    lines = str(info.value).splitlines()
    assert len(lines) == 2
    assert lines[0].startswith(f"{tiny.root / 'mav0' / IMU}:5: unsorted timestamp")
    assert lines[1].startswith(f"{tiny.root / 'mav0' / GT}:6: expected 17 or 8 columns")


def test_missing_dataset_folder(tmp_path: Path) -> None:
    with pytest.raises(
        DataError, match=re.escape(f"{tmp_path / 'nope'}: dataset folder not found")
    ):
        EurocDataset.open(tmp_path / "nope")


def test_no_stereo_pairs_is_fatal(tiny: TinyEuroc) -> None:
    csv = tiny.root / "mav0" / "cam1" / "data.csv"
    csv.write_text(
        "#timestamp [ns],filename\n"
        + "".join(f"{s + 10_000_000},{s}.png\n" for s in tiny.frame_stamps)
    )
    with pytest.raises(DataError, match=re.escape(str(tiny.root / "mav0" / CAM0)) + ": no stereo"):
        EurocDataset.open(tiny.root)


def test_gt_points_validation(tiny: TinyEuroc) -> None:
    npz = tiny.root / "semantics" / "gt_labeled_points.npz"
    np.savez(npz, points=np.zeros((4, 3), np.float32))
    with pytest.raises(DataError, match=re.escape(str(npz)) + ".*missing array 'labels'"):
        EurocDataset.open(tiny.root).gt_points()
    npz.write_bytes(b"garbage")
    with pytest.raises(DataError, match="unreadable npz"):
        EurocDataset.open(tiny.root).gt_points()


def test_standalone_csv_readers(tiny: TinyEuroc) -> None:
    stamps, _, acc = read_euroc_imu(tiny.root / "mav0" / IMU)
    np.testing.assert_array_equal(stamps, tiny.imu_stamps)
    np.testing.assert_array_equal(acc, tiny.acc)
    with pytest.raises(DataError, match="file not found"):
        read_euroc_ground_truth(tiny.root / "nope.csv")


# -- the real EuRoC V1_01 micro dataset ------------------------------------------------------


def test_real_micro_dataset(euroc_micro: Path) -> None:
    ds = EurocDataset.open(euroc_micro)
    assert ds.problems == []
    assert len(ds) == 95
    assert len(ds.imu_stamps_ns) == 29120
    gt = ds.ground_truth
    assert gt is not None and gt.velocities is None  # the 8-column file
    assert int(gt.stamps_ns[0]) == 1403715274302142976
    assert int(np.searchsorted(ds.stereo_stamps_ns, gt.stamps_ns[0])) == 21  # GT from frame 21
    np.testing.assert_allclose(ds.cam0.intrinsics, [458.654, 457.296, 367.215, 248.375])
    np.testing.assert_allclose(
        ds.cam0.distortion, [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
    )
    yaml_text = (euroc_micro / "mav0" / "cam0" / "sensor.yaml").read_text().split("\n", 1)[1]
    T = np.array(yaml.safe_load(yaml_text)["T_BS"]["data"]).reshape(4, 4)
    np.testing.assert_array_equal(ds.cam0.T_BS, T)
    assert ds.cam1.T_BS[1, 3] == pytest.approx(0.0453689425024)
    assert ds.imu.gyro_noise_density == pytest.approx(1.6968e-4)

    counts = [len(ds.frame(k).imu_stamps_ns) for k in range(len(ds))]
    assert counts[0] == 1  # the first frame coincides with the first IMU sample
    assert set(counts[1:]) == {10}
    frame = ds.frame(50)
    assert frame.left.shape == (480, 752) and frame.left.dtype == np.uint8
    png = euroc_micro / "mav0" / "cam1" / "data" / f"{frame.stamp_ns}.png"
    np.testing.assert_array_equal(frame.right, cv2.imread(str(png), cv2.IMREAD_GRAYSCALE))
    assert 40 < frame.left.mean() < 200


def test_real_ground_truth_matches_its_tum_copy(euroc_micro: Path) -> None:
    gt = read_euroc_ground_truth(euroc_micro / "mav0" / GT)
    tum = read_tum(euroc_micro / "mav0" / "state_groundtruth_estimate0" / "groundtruth.tum")
    assert len(tum) == len(gt) == 28712
    np.testing.assert_allclose(gt.trajectory().stamps, tum.stamps, rtol=0, atol=1e-6)
    np.testing.assert_allclose(gt.positions, tum.positions, rtol=0, atol=1e-9)
    np.testing.assert_allclose(
        np.abs(np.sum(gt.quats_wxyz * tum.quats_wxyz, axis=1)), 1.0, atol=1e-9
    )


def test_real_17_column_ground_truth(shared_data: Callable[..., Path]) -> None:
    path = shared_data("euroc_extras", "V1_02_medium_state_groundtruth_estimate0.csv")
    gt = read_euroc_ground_truth(path)
    first = path.read_text().splitlines()[1].split(",")
    assert int(gt.stamps_ns[0]) == int(first[0]) == 1403715524907143168
    assert gt.velocities is not None and gt.gyro_bias is not None and gt.acc_bias is not None
    np.testing.assert_allclose(gt.positions[0], [float(v) for v in first[1:4]])
    np.testing.assert_allclose(gt.acc_bias[0], [float(v) for v in first[14:17]])
    np.testing.assert_allclose(np.linalg.norm(gt.quats_wxyz, axis=1), 1.0)
    assert np.all(np.diff(gt.stamps_ns) > 0)
