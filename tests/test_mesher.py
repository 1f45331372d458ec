import numpy as np

from chimera.mesher import Mesher, MesherConfig


def _grid_scene(z: float = 4.0, n: int = 6):
    """Landmarks on a fronto-parallel plane at depth z, seen by a camera at the origin."""
    xs, ys = np.meshgrid(np.linspace(-1.0, 1.0, n), np.linspace(-0.8, 0.8, n))
    pts = np.column_stack([xs.ravel(), ys.ravel(), np.full(n * n, z)])
    ids = np.arange(100, 100 + n * n)
    f, c = 400.0, 300.0
    kps = np.column_stack([f * pts[:, 0] / z + c, f * pts[:, 1] / z + c])
    return pts, ids, kps


def test_plane_triangulated_and_deduplicated() -> None:
    pts, ids, kps = _grid_scene()
    lm = {int(i): p for i, p in zip(ids, pts, strict=True)}
    mesher = Mesher()
    m1 = mesher.update(kps, ids, lm, np.eye(4))
    # A 6x6 grid has 5*5*2 = 50 Delaunay triangles; all pass the filters on a plane.
    assert len(m1.faces) == 50
    assert len(m1.vertices) == 36
    np.testing.assert_allclose(m1.vertices[:, 2], 4.0)
    m2 = mesher.update(kps, ids, lm, np.eye(4))  # same keyframe again: faces deduplicated
    assert len(m2.faces) == 50


def test_vertices_follow_landmarks_and_leave_horizon() -> None:
    pts, ids, kps = _grid_scene()
    lm = {int(i): p for i, p in zip(ids, pts, strict=True)}
    mesher = Mesher()
    mesher.update(kps, ids, lm, np.eye(4))
    moved = {k: v + np.array([0.0, 0.0, 0.5]) for k, v in lm.items() if k != 100}
    m = mesher.update(np.zeros((0, 2)), np.zeros(0, np.int64), moved, np.eye(4))
    assert 100 not in m.vertex_ids
    np.testing.assert_allclose(m.vertices[:, 2], 4.5)
    assert 0 < len(m.faces) < 50


def test_filters_reject_bad_triangles() -> None:
    pts, ids, kps = _grid_scene()
    # Push one landmark 6 m back: its triangles become long and stretched along the rays.
    pts = pts.copy()
    pts[14, 2] = 10.0
    lm = {int(i): p for i, p in zip(ids, pts, strict=True)}
    m = Mesher(MesherConfig(max_side_m=2.0)).update(kps, ids, lm, np.eye(4))
    assert 114 not in m.vertex_ids
    sides = np.linalg.norm(m.vertices[m.faces] - np.roll(m.vertices[m.faces], 1, axis=1), axis=2)
    assert sides.max() <= 2.0
    assert np.all(sides.min(axis=1) >= 0.2 * sides.max(axis=1))


def test_unique_faces_match_numpy_with_small_and_large_ids() -> None:
    from chimera.mesher.mesher import _unique_rows

    rng = np.random.default_rng(3)
    for hi in (40, 60_000, 1 << 21, 1 << 40):  # the last two take numpy's row sort
        faces = np.sort(rng.integers(0, hi, (3000, 3)), axis=1)
        faces = np.vstack([faces, faces[::3]])  # a third repeated
        got = _unique_rows(faces)
        np.testing.assert_array_equal(got, np.unique(faces, axis=0))
        assert got.dtype == np.int64 and len(got) < len(faces)
    assert _unique_rows(np.zeros((0, 3), np.int64)).shape == (0, 3)
