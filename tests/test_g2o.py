"""g2o reader/writer: round trips (synthetic and SE-Sync benchmark files) and every validation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from tests.conftest import SHARED_DATA

from chimera.core.pose_graph import PoseGraph
from chimera.errors import DataError
from chimera.io import read_g2o, write_g2o
from chimera.io.g2o import spanning_tree_estimate

SE3_INFO = "10 0 0 0 0 0 10 0 0 0 0 10 0 0 0 400 0 0 400 0 400"
SE2_INFO = "50 0 0 50 0 100"

SE3_FILE = f"""VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1
VERTEX_SE3:QUAT 1 1 0 0 0 0 0.7071067811865476 0.7071067811865476
VERTEX_SE3:QUAT 2 1 1 0 0 0 1 0
EDGE_SE3:QUAT 0 1 1 0 0 0 0 0.7071067811865476 0.7071067811865476 {SE3_INFO}
EDGE_SE3:QUAT 1 2 1 0 0 0 0 0.7071067811865476 0.7071067811865476 {SE3_INFO}
"""

SE2_FILE = f"""VERTEX_SE2 0 0 0 0
VERTEX_SE2 5 1 0 1.5707963267948966
EDGE_SE2 0 5 1 0 1.5707963267948966 {SE2_INFO}
"""


def _write(tmp_path: Path, text: str, name: str = "g.g2o") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _assert_same(a: PoseGraph, b: PoseGraph) -> None:
    assert a.dim == b.dim
    np.testing.assert_array_equal(a.vertex_ids, b.vertex_ids)
    np.testing.assert_array_equal(a.edge_i, b.edge_i)
    np.testing.assert_array_equal(a.edge_j, b.edge_j)
    for x, y in [
        (a.rotations, b.rotations),
        (a.translations, b.translations),
        (a.edge_R, b.edge_R),
        (a.edge_t, b.edge_t),
        (a.information, b.information),
    ]:
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-14 * max(1.0, np.abs(x).max()))


def test_read_se3_values(tmp_path: Path) -> None:
    g = read_g2o(_write(tmp_path, SE3_FILE))
    assert (g.dim, g.num_poses, g.num_edges) == (3, 3, 2)
    Rz90 = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    np.testing.assert_allclose(g.rotations[1], Rz90, atol=1e-15)
    np.testing.assert_allclose(g.edge_R[0], Rz90, atol=1e-15)
    np.testing.assert_allclose(g.information[0], np.diag([10, 10, 10, 400, 400, 400.0]))
    np.testing.assert_allclose(g.tau(), 10.0)  # 3 / tr(I_tt^-1)
    np.testing.assert_allclose(g.kappa(), 200.0)  # 3 / (2 tr(I_RR^-1))
    np.testing.assert_array_equal(g.edge_lines, [4, 5])


def test_read_se2_values_and_index(tmp_path: Path) -> None:
    g = read_g2o(_write(tmp_path, SE2_FILE))
    assert g.dim == 2
    np.testing.assert_array_equal(g.index_of([5, 0]), [1, 0])
    np.testing.assert_allclose(g.edge_R[0], [[0, -1], [1, 0]], atol=1e-15)
    np.testing.assert_allclose(g.tau(), 50.0)
    np.testing.assert_allclose(g.kappa(), 100.0)
    with pytest.raises(DataError, match="unknown vertex"):
        g.index_of([3])


@pytest.mark.parametrize("text", [SE3_FILE, SE2_FILE])
def test_round_trip_synthetic(tmp_path: Path, text: str) -> None:
    g = read_g2o(_write(tmp_path, text))
    write_g2o(tmp_path / "out.g2o", g)
    _assert_same(g, read_g2o(tmp_path / "out.g2o"))


def test_unsorted_vertices_are_sorted(tmp_path: Path) -> None:
    lines = SE3_FILE.splitlines()
    g = read_g2o(_write(tmp_path, "\n".join([lines[2], lines[0], lines[1], *lines[3:]])))
    np.testing.assert_array_equal(g.vertex_ids, [0, 1, 2])
    np.testing.assert_allclose(g.translations[2], [1, 1, 0])


def test_edges_only_file_gets_dead_reckoning_estimate(tmp_path: Path) -> None:
    edges = "".join(line + "\n" for line in SE3_FILE.splitlines() if line.startswith("EDGE"))
    g = read_g2o(_write(tmp_path, "FIX 0\n# comment\n\n" + edges))
    assert not g.estimate_from_file
    full = read_g2o(_write(tmp_path, SE3_FILE, "full.g2o"))
    np.testing.assert_allclose(g.rotations, full.rotations, atol=1e-12)
    np.testing.assert_allclose(g.translations, full.translations, atol=1e-12)


def test_spanning_tree_follows_reversed_edges(tmp_path: Path) -> None:
    g = read_g2o(_write(tmp_path, SE3_FILE))
    rev = g.with_edges(np.array([True, True]))
    rev.edge_i, rev.edge_j = g.edge_j.copy(), g.edge_i.copy()
    rev.edge_R = np.swapaxes(g.edge_R, 1, 2).copy()
    rev.edge_t = -np.einsum("eji,ej->ei", g.edge_R, g.edge_t)
    R, t = spanning_tree_estimate(rev)
    np.testing.assert_allclose(R, g.rotations, atol=1e-12)
    np.testing.assert_allclose(t, g.translations, atol=1e-12)


@pytest.mark.parametrize(
    ("text", "line", "message"),
    [
        (SE3_FILE.replace("VERTEX_SE3:QUAT 2 1 1", "VERTEX_SE3:QUAT 2 1 x"), 3, "not a number"),
        (
            SE3_FILE.replace("VERTEX_SE3:QUAT 2 1 1 0 0 0 1 0", "VERTEX_SE3:QUAT 2 1 1"),
            3,
            "needs 8",
        ),
        (SE3_FILE.replace("VERTEX_SE3:QUAT 2 1 1", "VERTEX_SE3:QUAT 2 nan 1"), 3, "non-finite"),
        (SE3_FILE.replace("VERTEX_SE3:QUAT 2", "VERTEX_SE3:QUAT 1"), 3, "duplicate vertex id 1"),
        (SE3_FILE.replace("EDGE_SE3:QUAT 1 2", "EDGE_SE3:QUAT 1 7"), 5, "vertex 7"),
        (SE3_FILE.replace("EDGE_SE3:QUAT 1 2", "EDGE_SE3:QUAT 2 2"), 5, "to itself"),
        (
            SE3_FILE.replace("VERTEX_SE3:QUAT 2 1 1 0 0 0 1 0", "VERTEX_SE3:QUAT 2 1 1 0 0 0 0 0"),
            3,
            "zero norm",
        ),
        (
            SE3_FILE
            + f"EDGE_SE3:QUAT 0 2 0 0 0 0 0 0 1 {SE3_INFO.replace('400 0 0 400', '-4 0 0 400')}\n",
            6,
            "rotational information block is not positive definite",
        ),
        (SE3_FILE + "EDGE_SE2 0 1 1 0 0 50 0 0 50 0 100\n", 6, "mixed 2D and 3D"),
        (SE3_FILE + "VERTEX_XY 3 1 1\n", 6, "unsupported g2o tag 'VERTEX_XY'"),
        (SE2_FILE.replace(SE2_INFO, "50 60 0 50 0 100"), 3, "translational information"),
        (SE2_FILE.replace("EDGE_SE2 0 5", "EDGE_SE2 0 -5"), 3, "non-negative integers"),
    ],
)
def test_validation_errors_name_the_line(
    tmp_path: Path, text: str, line: int, message: str
) -> None:
    p = _write(tmp_path, text)
    with pytest.raises(DataError, match=message) as info:
        read_g2o(p)
    assert info.value.line == line
    assert str(info.value).startswith(f"{p}:{line}: ")


def test_empty_and_missing_files(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="no vertices or edges"):
        read_g2o(_write(tmp_path, "# nothing\n"))
    with pytest.raises(DataError, match="file not found"):
        read_g2o(tmp_path / "absent.g2o")


def test_large_ids_keep_full_precision(tmp_path: Path) -> None:
    big = 6989586621679009793  # a GTSAM symbol ('a', 1), above 2**53
    text = SE2_FILE.replace(" 5 ", f" {big} ")
    g = read_g2o(_write(tmp_path, text))
    assert g.vertex_ids[1] == big and g.edge_j[0] == big


SESYNC_FILES = sorted((SHARED_DATA / "se-sync").glob("*.g2o"))


@pytest.mark.skipif(not SESYNC_FILES, reason="shared SE-Sync data not available")
@pytest.mark.parametrize("path", SESYNC_FILES, ids=lambda p: p.stem)
def test_round_trip_sesync_benchmarks(tmp_path: Path, path: Path) -> None:
    g = read_g2o(path)
    assert g.num_edges > 0 and g.num_poses > 1
    write_g2o(tmp_path / path.name, g)
    _assert_same(g, read_g2o(tmp_path / path.name))
