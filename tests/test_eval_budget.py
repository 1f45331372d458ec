"""The end-of-run map metrics on a thinned ground truth: close to the full figures, and their
work (points looked up) set by the surface area at the stated resolution, not by how densely
the ground truth happens to be sampled."""

from __future__ import annotations

import numpy as np
import pytest

from chimera.eval import evaluate_map
from chimera.eval.map_metrics import semantic_scores, voxel_subsample


def box_room(spacing: float, size: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Floor and two walls of a room sampled every ``spacing``; a label per surface, a void
    strip on the floor."""
    u = np.arange(0.0, size, spacing)
    a, b = (g.ravel() for g in np.meshgrid(u, u, indexing="ij"))
    zero = np.zeros_like(a)
    floor = np.column_stack([a, b, zero])
    wall_x = np.column_stack([zero, a, b])
    wall_y = np.column_stack([a, zero, b])
    points = np.vstack([floor, wall_x, wall_y])
    labels = np.repeat([1, 2, 3], len(a))
    labels[: len(a)][b < 0.2] = 0
    return points, labels


def noisy_partial_mesh(
    points: np.ndarray, labels: np.ndarray, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """A mesh of the room's points with x < 1.4 m, 8 mm noise, a tenth of its labels wrong."""
    rng = np.random.default_rng(seed)
    keep = points[:, 0] < 1.4
    V = points[keep] + rng.normal(0.0, 0.008, (int(keep.sum()), 3))
    VL = labels[keep].copy()
    wrong = rng.random(len(VL)) < 0.1
    VL[wrong] = rng.integers(1, 4, int(wrong.sum()))
    return V, VL


def test_thinned_ground_truth_gives_the_full_figures_within_tolerance() -> None:
    points, labels = box_room(0.01)
    V, VL = noisy_partial_mesh(points[::4], labels[::4], seed=3)
    full = evaluate_map(V, VL, points, labels, 0.05)
    thin = evaluate_map(V, VL, points, labels, 0.05, gt_resolution=0.04)
    assert thin.gt_points == full.gt_points == len(points)
    assert thin.gt_points_scored < len(points) / 10
    # accuracy looks from the mesh at every ground-truth point: identical
    assert thin.accuracy_rmse == full.accuracy_rmse
    assert thin.precision == full.precision
    # completeness and semantics are shares of surface
    # floor and one wall covered up to x = 1.4 m + the 5 cm threshold, the wall at x = 0 whole
    assert full.completeness == pytest.approx((2 * 1.45 / 2 + 1) / 3, abs=0.01)
    assert thin.completeness == pytest.approx(full.completeness, abs=0.005)
    # a mean distance: the voxels cut by the edges of a surface weigh as whole ones
    assert thin.completeness_mean == pytest.approx(full.completeness_mean, rel=0.06)
    # a sample of ~5 000 scored points: within about three standard errors
    assert thin.semantic_accuracy == pytest.approx(full.semantic_accuracy, abs=0.015)
    assert thin.miou == pytest.approx(full.miou, abs=0.02)


def test_work_follows_the_resolution_not_the_ground_truth_size() -> None:
    coarse, coarse_labels = box_room(0.01)
    dense, dense_labels = box_room(0.005)  # four times the points on the same surface
    V, VL = noisy_partial_mesh(coarse[::16], coarse_labels[::16], seed=4)
    a = evaluate_map(V, VL, coarse, coarse_labels, 0.05, gt_resolution=0.04)
    b = evaluate_map(V, VL, dense, dense_labels, 0.05, gt_resolution=0.04)
    assert b.gt_points == 4 * a.gt_points
    # one point per occupied 4 cm voxel: 3 faces of 50 x 50 cells sharing 3 edges of 50
    cells = 3 * 50**2 - 3 * 50 + 1
    for m in (a, b):
        assert m.gt_points_scored == cells
        assert m.queried_points == len(V) + m.gt_points_scored
    assert b.queried_points == pytest.approx(a.queried_points, rel=0.02)
    full = evaluate_map(V, VL, dense, dense_labels, 0.05)
    assert full.queried_points == len(V) + len(dense)


def test_voxel_subsample_keeps_the_point_nearest_each_voxel_centre() -> None:
    pts = np.array(
        [[0.01, 0.01, 0.01], [0.02, 0.02, 0.02], [0.05, 0.0, 0.0], [-0.01, 0.0, 0.0], [0.019] * 3]
    )
    # voxel [0, 4 cm)^3: point 1 is its centre; 2 and 3 are alone in theirs
    assert voxel_subsample(pts, 0.04).tolist() == [1, 2, 3]


def test_vectorized_semantic_scores_match_a_per_class_count() -> None:
    rng = np.random.default_rng(5)
    truth = rng.integers(0, 6, 5000)
    pred = np.where(rng.random(5000) < 0.7, truth, rng.integers(0, 8, 5000))
    got = semantic_scores(truth, pred)
    for c in range(1, 8):
        t, p = truth == c, pred == c
        assert got["class_iou"][c] == pytest.approx(np.sum(t & p) / np.sum(t | p), rel=1e-12)
    assert 0 not in got["class_iou"]
    assert got["semantic_accuracy"] == pytest.approx(np.mean(truth == pred))


def test_voxel_subsample_on_a_scene_too_large_to_pack_keeps_the_same_points() -> None:
    pts = np.random.default_rng(6).random((2000, 3))
    near = voxel_subsample(pts, 0.1)  # packed keys
    far = voxel_subsample(np.vstack([pts, [[1e8, 1e8, 1e8]]]), 0.1)  # 2^80 voxels: ranked
    assert far.tolist() == [*near.tolist(), 2000]


def test_far_ground_truth_distances_are_exact_near_and_within_a_voxel_far() -> None:
    """Coverage and label transfer read exact distances; far points (what only the mean
    distance uses) are within one voxel diagonal of the exact value, never below the bound."""
    from scipy.spatial import cKDTree

    from chimera.eval.map_metrics import distances_to_mesh

    rng = np.random.default_rng(5)
    vertices = rng.uniform(0.0, 1.0, (4000, 3))
    points = np.vstack([rng.uniform(-0.05, 1.05, (3000, 3)), rng.uniform(-3.0, 4.0, (20000, 3))])
    exact, nearest_exact = cKDTree(vertices).query(points)
    d, nearest = distances_to_mesh(vertices, points, exact_within=0.1)
    near = exact <= 0.1
    assert near.sum() > 2000 and (~near).sum() > 10000
    np.testing.assert_array_equal(d[near], exact[near])
    np.testing.assert_array_equal(nearest[near], nearest_exact[near])
    assert np.all(nearest[~near] == len(vertices))
    assert np.all(d[~near] >= 0.1)
    assert np.max(np.abs(d[~near] - exact[~near])) <= np.sqrt(3) * 0.1
    assert abs(np.mean(d[~near] - exact[~near])) <= 0.05  # half a voxel on average


def test_voxel_subsample_matches_a_per_voxel_search() -> None:
    """The packed-key kernel keeps, in each voxel, the point nearest its centre (quantized to
    64 levels, the first on a tie), as a plain per-voxel search does."""
    pts = np.random.default_rng(7).normal(size=(3000, 3))
    res = 0.25
    best: dict[tuple[int, ...], tuple[int, int]] = {}
    for i, p in enumerate(pts):
        s = p / res
        c = np.floor(s)
        off = int(min(float(np.sum((s - c - 0.5) ** 2)) * 84.0, 63.0))
        key = tuple(c.astype(int))
        if key not in best or (off, i) < best[key]:
            best[key] = (off, i)
    assert voxel_subsample(pts, res).tolist() == sorted(i for _, i in best.values())


def test_prefetched_ground_truth_scores_as_the_direct_evaluation_and_keeps_errors() -> None:
    from types import SimpleNamespace

    from chimera.errors import DataError
    from chimera.eval.map_metrics import score_map
    from chimera.system.config import ChimeraConfig
    from chimera.system.ground_truth import prefetch_ground_truth

    rng = np.random.default_rng(8)
    points = rng.uniform(0, 2, (20000, 3))
    labels = rng.integers(0, 4, len(points))
    V = points[:5000] + rng.normal(0, 0.01, (5000, 3))
    VL = labels[:5000]
    cfg = ChimeraConfig()
    ds = SimpleNamespace(gt_points=lambda: (points, labels), has_semantics=True)
    system = SimpleNamespace(dataset=ds, mapping=object(), config=cfg)
    truth = prefetch_ground_truth(system, warm_report=False).result(timeout=60)  # type: ignore[arg-type]
    assert truth is not None and truth.resolution == cfg.eval.gt_resolution
    direct = evaluate_map(V, VL, points, labels, 0.05, gt_resolution=cfg.eval.gt_resolution)
    assert score_map(V, VL, truth, 0.05) == direct

    def broken() -> None:
        raise DataError("unreadable npz file", "gt.npz")

    ds.gt_points = broken
    with pytest.raises(DataError, match="unreadable"):
        prefetch_ground_truth(system, warm_report=False).result(timeout=60)  # type: ignore[arg-type]
