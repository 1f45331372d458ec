"""TUM trajectory files: full-precision round trip, every validation error, real files."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from chimera.core.trajectory import Trajectory
from chimera.errors import DataError
from chimera.io import read_tum, write_tum


def _random_trajectory(n: int = 50, seed: int = 1) -> Trajectory:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    stamps = 1403715273.262143 + np.cumsum(rng.uniform(0.001, 0.1, n))
    return Trajectory(stamps, rng.normal(scale=10.0, size=(n, 3)), q)


def test_round_trip_full_precision(tmp_path: Path) -> None:
    traj = _random_trajectory()
    path = tmp_path / "out" / "est.tum"
    write_tum(path, traj)
    back = read_tum(path)
    np.testing.assert_array_equal(back.stamps, traj.stamps)  # bit-exact
    np.testing.assert_array_equal(back.positions, traj.positions)
    np.testing.assert_allclose(back.quats_wxyz, traj.quats_wxyz, rtol=0, atol=2e-16)
    first = path.read_text().splitlines()[1].split()
    assert float(first[0]) == traj.stamps[0] and float(first[7]) == traj.quats_wxyz[0, 0]
    assert not list(tmp_path.glob("out/.*.tmp"))  # the atomic writer left no temporary file


def test_reads_commas_comments_and_normalizes(tmp_path: Path) -> None:
    path = tmp_path / "t.txt"
    path.write_text("# header\n\n1.0, 1, 2, 3, 0, 0, 0, 2\r\n2.5 4 5 6 0 0 3 0   \n")
    t = read_tum(path)
    np.testing.assert_array_equal(t.stamps, [1.0, 2.5])
    np.testing.assert_array_equal(t.positions, [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_array_equal(t.quats_wxyz, [[1, 0, 0, 0], [0, 0, 0, 1]])


GOOD = "1.0 0 0 0 0 0 0 1\n"
BAD_LINES = {
    "wrong count": ("2.0 0 0 0 0 0 1\n", "expected 8 values"),
    "not a number": ("2.0 0 0 zero 0 0 0 1\n", "not a number"),
    "NaN": ("2.0 0 nan 0 0 0 0 1\n", "NaN or infinite"),
    "infinite": ("2.0 0 0 inf 0 0 0 1\n", "NaN or infinite"),
    "zero quaternion": ("2.0 0 0 0 0 0 0 0\n", "quaternion norm 0 cannot be normalized"),
    "duplicate": ("1.0 0 0 0 0 0 0 1\n", "duplicate timestamp"),
    "unsorted": ("0.5 0 0 0 0 0 0 1\n", "unsorted timestamp"),
}


@pytest.mark.parametrize("case", list(BAD_LINES))
def test_bad_line_names_file_and_line(tmp_path: Path, case: str) -> None:
    bad, message = BAD_LINES[case]
    path = tmp_path / "t.tum"
    path.write_text("# timestamp tx ty tz qx qy qz qw\n" + GOOD + bad)
    with pytest.raises(DataError) as info:
        read_tum(path)
    assert info.value.path == path and info.value.line == 3
    assert str(info.value).startswith(f"{path}:3: {message}")


def test_missing_empty_and_binary_files(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="file not found"):
        read_tum(tmp_path / "nope.tum")
    empty = tmp_path / "empty.tum"
    empty.write_text("# only a comment\n")
    with pytest.raises(DataError, match=f"{empty}: no poses"):
        read_tum(empty)
    binary = tmp_path / "bin.tum"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(DataError, match=f"{binary}: not a text file"):
        read_tum(binary)


def test_real_tum_rgbd_ground_truth(shared_data: Callable[..., Path]) -> None:
    path = shared_data("tum_rgbd_groundtruth", "freiburg1_xyz-groundtruth.txt")
    t = read_tum(path)
    assert len(t) == 3000
    assert t.stamps[0] == 1305031098.6659
    np.testing.assert_array_equal(t.positions[0], [1.3563, 0.6305, 1.6380])
    q = np.array([-0.3986, 0.6132, 0.5962, -0.3311])
    np.testing.assert_allclose(t.quats_wxyz[0], q / np.linalg.norm(q))


def test_repeated_stamps_of_real_ground_truth(shared_data: Callable[..., Path]) -> None:
    """fr2_desk prints stamps at 4 decimals, so one repeats: strict by default, skippable."""
    path = shared_data("tum_rgbd_groundtruth", "freiburg2_desk-groundtruth.txt")
    with pytest.raises(DataError, match=r":10863: duplicate timestamp"):
        read_tum(path)
    traj = read_tum(path, skip_duplicate_stamps=True)
    assert np.all(np.diff(traj.stamps) > 0)
