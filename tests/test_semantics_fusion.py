"""Label fusion that outvotes 2D segmentation failures without saturating, and its calibration."""

from __future__ import annotations

import numpy as np
import pytest

from chimera.eval.calibration import expected_calibration_error, reliability_bins
from chimera.semantics import MappingConfig, TsdfIntegrator, extract_mesh
from chimera.semantics.label_fusion import (
    bundle_evidence,
    confusion_matrix,
    estimate_confusion,
    fuse_evidence,
    label_weights,
    single_view_gain,
)
from semantics_scenes import camera_rays, look_at, render_plane

RAYS = camera_rays().astype(np.float32)
IDS = np.array([0, 1, 2, 3])


def _floor_map(views, cfg=None):
    """A floor seen from ``views`` = [(eye, label)] looking at the origin; returns the mesh."""
    integ = TsdfIntegrator(cfg or MappingConfig(voxel_size=0.05), IDS)
    for eye, label in views:
        T = look_at(np.asarray(eye, float), np.zeros(3), up=np.array([0, 1.0, 0]))
        depth = render_plane(T, np.zeros(3), np.array([0, 0, 1.0]), RAYS)
        integ.integrate(depth, T, rays=RAYS, labels=np.full(depth.shape, label, np.uint8))
    mesh = extract_mesh(integ.grid, integ.class_ids)
    centre = np.abs(mesh.vertices[:, :2]).max(axis=1) < 0.5  # seen by every view
    return mesh, centre


def test_independent_views_outvote_a_wrong_minority_and_stay_revisable() -> None:
    # 10 views 0.5 m apart (each a new viewpoint), 3 of them segmented as the wrong class
    labels = [1, 2, 1, 1, 3, 1, 1, 2, 1, 1]
    eyes = [(0.8 * np.cos(a), 0.8 * np.sin(a), 2.0) for a in np.linspace(0, 2 * np.pi, 10, False)]
    mesh, centre = _floor_map(list(zip(eyes, labels, strict=True)))
    assert centre.sum() > 100
    assert np.all(mesh.labels[centre] == 1)
    # not certainty: the floor leaves every class reachable
    assert mesh.label_prob[centre].max() < 1.0 - 1e-6


def test_a_burst_from_one_viewpoint_counts_about_once() -> None:
    """Ten frames 3 cm apart, three of them wrong: right label, and not saturated (< 0.99)."""
    labels = [1, 1, 2, 1, 1, 2, 1, 1, 2, 1]
    mesh, centre = _floor_map([((0.03 * i, 0.0, 2.0), lab) for i, lab in enumerate(labels)])
    assert centre.sum() > 100
    assert np.all(mesh.labels[centre] == 1)
    p = mesh.label_prob[centre]
    assert np.median(p) < 0.99 and np.median(p) > 0.6
    # counting every frame as a new view leaves 100x less doubt
    cfg = MappingConfig(voxel_size=0.05, label_min_view_weight=1.0)
    naive, centre_naive = _floor_map([((0.03 * i, 0.0, 2.0), b) for i, b in enumerate(labels)], cfg)
    assert 1.0 - np.median(naive.label_prob[centre_naive]) < 0.01 * (1.0 - np.median(p))


def test_floor_lets_m_contrary_views_overturn_any_history() -> None:
    k, m = 4, 3.0
    conf = confusion_matrix(k, 0.8)
    log_lik = np.ascontiguousarray(np.log(conf))
    floor = float(np.exp(-m * single_view_gain(conf)))
    prob = np.full(k, 1 / k)
    one_hot = np.eye(k, dtype=np.float32)
    for _ in range(200):  # a long history of class 0
        fuse_evidence(prob, bundle_evidence(one_hot[0] * 50, 50.0, log_lik), 1.0, floor)
    assert prob.min() >= floor and prob[0] < 1.0
    needed = 0
    while prob.argmax() != 2 and needed < 10:
        fuse_evidence(prob, bundle_evidence(one_hot[2] * 50, 50.0, log_lik), 1.0, floor)
        needed += 1
    assert needed <= m + 1  # bounded by the floor, whatever the history's length


def test_confusion_matrix_likelihood_follows_the_confusions() -> None:
    """Class 1 is often read as 2, never the reverse: a '2' then says less against class 1."""
    truth = np.array([1] * 70 + [1] * 30 + [2] * 100, np.uint8)
    pred = np.array([1] * 70 + [2] * 30 + [2] * 100, np.uint8)
    conf = estimate_confusion(pred, truth, np.array([0, 1, 2]), smoothing=1.0)
    np.testing.assert_allclose(conf[0], [71 / 102, 31 / 102])
    np.testing.assert_allclose(conf[1], [1 / 102, 101 / 102])
    e = bundle_evidence(np.array([0.0, 1.0]), 1.0, np.ascontiguousarray(np.log(conf)))
    # P(z=2 | c=1) / P(z=2 | c=2) = (31/102) / (101/102)
    assert e[0] - e[1] == pytest.approx(np.log(31 / 101))
    with pytest.raises(ValueError, match="classes"):
        confusion_matrix(3, 0.9, [[1.0, 0.0], [0.0, 1.0]])


def test_label_weights_drop_near_label_and_depth_edges() -> None:
    lab = np.ones((40, 40), np.uint8)
    lab[:, 20:] = 2
    depth = np.full((40, 40), 2.0, np.float32)
    depth[30:, :] = 3.0
    w = label_weights(lab, depth, radius=3.0, edge_weight=0.1)
    assert w[5, 19] == pytest.approx(0.1) and w[5, 20] == pytest.approx(0.1)
    assert w[5, 5] == pytest.approx(1.0) and w[15, 35] == pytest.approx(1.0)
    assert w[29, 5] == pytest.approx(0.1) and w[30, 5] == pytest.approx(0.1)
    assert 0.1 < w[5, 17] < 1.0


def test_expected_calibration_error_matches_a_hand_computation() -> None:
    prob = np.array([0.95, 0.95, 0.95, 0.95, 0.55, 0.55, 1.0])
    correct = np.array([1, 1, 1, 0, 1, 0, 1], bool)
    # bins: [0.9,1.0]: 5 preds, conf (4*0.95+1)/5 = 0.96, acc 0.8; [0.5,0.6): conf 0.55, acc 0.5
    assert expected_calibration_error(prob, correct) == pytest.approx(
        5 / 7 * abs(0.8 - 0.96) + 2 / 7 * 0.05
    )
    count, _, _ = reliability_bins(prob, correct, bins=10)
    assert count.sum() == 7 and count[9] == 5


def test_fused_posterior_is_calibrated_for_independent_views() -> None:
    """Views 75 % right, the rest spread over the other classes, fused with that confusion."""
    rng = np.random.default_rng(4)
    k, p, n_vox = 5, 0.75, 5000
    conf = confusion_matrix(k, p)
    log_lik = np.ascontiguousarray(np.log(conf))
    floor = float(np.exp(-4 * single_view_gain(conf)))
    truth = rng.integers(0, k, n_vox)
    out = np.empty(n_vox)
    correct = np.empty(n_vox, bool)
    for v in range(n_vox):
        prob = np.full(k, 1 / k)
        for _ in range(rng.integers(1, 4)):
            z = truth[v] if rng.random() < p else (truth[v] + rng.integers(1, k)) % k
            hist = np.zeros(k, np.float32)
            hist[z] = 30.0  # 30 pixels of one frame: still one observation
            fuse_evidence(prob, bundle_evidence(hist, 30.0, log_lik), 1.0, floor)
        out[v] = prob.max()
        correct[v] = prob.argmax() == truth[v]
    assert correct.mean() > 0.75
    assert expected_calibration_error(out, correct) < 0.03
