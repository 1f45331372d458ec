"""The final mesh's clean-up: floating fragments dropped, small label islands relabelled."""

from __future__ import annotations

import numpy as np

from chimera.semantics import MappingConfig, TsdfIntegrator, extract_mesh
from chimera.semantics.marching_cubes import Mesh
from chimera.semantics.objects import clean_mesh
from semantics_scenes import camera_rays, look_at, render_plane

RAYS = camera_rays().astype(np.float32)


def _grid_mesh(n: int, origin: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """An n x n vertex grid (2 cm spacing) in the plane z = origin[2], triangulated."""
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    v = np.stack([i.ravel() * 0.02, j.ravel() * 0.02, np.zeros(n * n)], 1) + np.asarray(origin)
    idx = (i * n + j)[:-1, :-1].ravel()
    faces = np.concatenate(
        [np.stack([idx, idx + n, idx + 1], 1), np.stack([idx + 1, idx + n, idx + n + 1], 1)]
    )
    return v, faces


def test_clean_mesh_relabels_small_islands_and_drops_fragments() -> None:
    n = 20
    v, f = _grid_mesh(n, (0.0, 0.0, 0.0))
    labels = np.ones(n * n, np.uint8)
    prob = np.full(n * n, 0.8, np.float32)
    grid = np.arange(n * n).reshape(n, n)
    island = grid[5:8, 5:8].ravel()  # 9 vertices of class 2
    labels[island], prob[island] = 2, 0.3
    big = grid[10:20, 10:20].ravel()  # 100 vertices of class 4: an object, kept
    labels[big], prob[big] = 4, 0.9
    fv, ff = _grid_mesh(3, (5.0, 5.0, 1.0))  # a 9-vertex fragment far away
    verts = np.concatenate([v, fv])
    faces = np.concatenate([f, ff + n * n])
    lab = np.concatenate([labels, np.full(9, 3, np.uint8)])
    pr = np.concatenate([prob, np.full(9, 0.5, np.float32)])
    mesh = Mesh(verts, faces, np.zeros(len(verts), np.float32), lab, pr)

    out = clean_mesh(mesh, min_component_vertices=15, min_island_vertices=20)
    assert len(out.vertices) == n * n  # the fragment is gone, the grid whole
    np.testing.assert_array_equal(out.vertices, v)
    np.testing.assert_array_equal(out.faces, f)
    assert np.all(out.labels[island] == 1)
    # the island takes its neighbours' confidence (all 0.8 here; the object's border is 0.9)
    assert np.all(np.abs(out.label_prob[island] - 0.8) < 1e-6)
    assert np.all(out.labels[big] == 4) and np.all(out.label_prob[big] == np.float32(0.9))
    assert set(np.unique(out.labels).tolist()) == {1, 4}
    # off: the same mesh back
    same = clean_mesh(mesh, 0, 0)
    np.testing.assert_array_equal(same.labels, lab)
    assert len(same.vertices) == len(verts)
    # calibrated confidence: base + (1 - base) * posterior on labelled vertices, void untouched
    lab0 = lab.copy()
    lab0[0] = 0
    cal = clean_mesh(Mesh(verts, faces, mesh.intensity, lab0, pr), 0, 0, confidence_base=0.65)
    np.testing.assert_allclose(cal.label_prob[1:], 0.65 + 0.35 * pr[1:], rtol=1e-6)
    assert cal.label_prob[0] == pr[0]


def test_an_island_as_sure_of_its_label_as_its_neighbours_is_kept() -> None:
    """On a class-1 grid at posterior 0.5, two 3 x 3 islands: class 2 at 0.45 (a weak blob,
    relabelled 1 and given its neighbours' 0.5) and class 3 at 0.5 (as sure as the surface
    around it: kept with its posterior) at ratio 1; by size alone (ratio 0) both go."""
    n = 20
    v, f = _grid_mesh(n, (0.0, 0.0, 0.0))
    grid = np.arange(n * n).reshape(n, n)
    labels = np.ones(n * n, np.uint8)
    prob = np.full(n * n, 0.5, np.float32)
    weak, strong = grid[3:6, 3:6].ravel(), grid[12:15, 12:15].ravel()
    labels[weak], prob[weak] = 2, 0.45
    labels[strong], prob[strong] = 3, 0.5
    mesh = Mesh(v, f, np.zeros(n * n, np.float32), labels, prob)

    out = clean_mesh(mesh, 0, 30, island_keep_ratio=1.0)
    assert np.all(out.labels[weak] == 1) and np.all(out.label_prob[weak] == np.float32(0.5))
    assert np.all(out.labels[strong] == 3) and np.all(out.label_prob[strong] == np.float32(0.5))
    assert int(np.sum(out.labels != labels)) == 9
    by_size = clean_mesh(mesh, 0, 30)
    assert np.all(by_size.labels == 1)


def test_a_labelled_depth_outlier_leaves_no_labelled_fragment() -> None:
    """A floor (class 1) seen from five views; the last frame has a 6 x 6 px depth outlier 1 m
    above it (a mismatch) labelled class 3: the raw mesh gets a floating class-3 fragment, the
    cleaned one only the floor, labelled 1."""
    ids = np.array([0, 1, 2, 3])
    integ = TsdfIntegrator(MappingConfig(voxel_size=0.05), ids)
    eyes = [(0.3 * np.cos(a), 0.3 * np.sin(a), 2.0) for a in np.linspace(0, 2 * np.pi, 5, False)]
    for k, eye in enumerate(eyes):
        T = look_at(np.asarray(eye), np.zeros(3), up=np.array([0, 1.0, 0]))
        depth = render_plane(T, np.zeros(3), np.array([0, 0, 1.0]), RAYS).astype(np.float32)
        labels = np.ones(depth.shape, np.uint8)
        if k == len(eyes) - 1:
            depth[57:63, 77:83] = 1.0
            labels[57:63, 77:83] = 3
        integ.integrate(depth, T, rays=RAYS, labels=labels)
    raw = extract_mesh(integ.grid, integ.class_ids)
    floating = np.abs(raw.vertices[:, 2]) > 0.3
    assert floating.any() and np.all(raw.labels[floating] == 3)
    on_floor = np.abs(raw.vertices[:, 2]) < 0.1
    cfg = MappingConfig()
    out = clean_mesh(raw, cfg.mesh_min_component_vertices, cfg.mesh_min_label_island_vertices)
    assert np.all(np.abs(out.vertices[:, 2]) < 0.1)
    assert len(out.vertices) == int(on_floor.sum())
    assert np.all(out.labels == 1)
