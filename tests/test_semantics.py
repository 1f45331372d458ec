"""Bayesian label fusion: exact posteriors, calibration, and labels only near the surface."""

from __future__ import annotations

import numpy as np
import pytest

from chimera.semantics import MappingConfig, TsdfIntegrator, extract_mesh, measurement_gain
from chimera.semantics.label_fusion import class_index_table, fuse_histogram, posterior
from semantics_scenes import camera_rays, look_at, render_box_inside, render_plane

RAYS = camera_rays().astype(np.float32)


def test_fused_posterior_equals_bayes_rule_and_stays_normalized() -> None:
    rng = np.random.default_rng(0)
    k, p = 5, 0.8
    prob = np.full(k, 1 / k, np.float32)
    counts_total = np.zeros(k)
    for _ in range(12):
        counts = rng.multinomial(3, [0.4, 0.15, 0.15, 0.15, 0.15]).astype(np.float32)
        fuse_histogram(prob, counts, measurement_gain(p, k), 1e-13)
        counts_total += counts
        assert prob.sum(dtype=np.float64) == pytest.approx(1.0, abs=1e-6)
    # independent computation: prod_i P(z_i | c), z_i = c with p, any other with (1-p)/(k-1)
    lik = np.array([p ** counts_total[c] * ((1 - p) / (k - 1)) ** (counts_total.sum() - counts_total[c]) for c in range(k)])  # fmt: skip  # noqa: E501
    expected = lik / lik.sum()
    np.testing.assert_allclose(prob, expected, rtol=1e-4, atol=1e-12)
    np.testing.assert_allclose(posterior(np.zeros(k), counts_total, p), expected, atol=1e-12)
    # long, one-sided evidence: values stay finite, normalized and floored (revisable later)
    for _ in range(500):
        fuse_histogram(prob, np.array([0, 50, 0, 0, 0], np.float32), measurement_gain(p, k), 1e-13)
    assert np.isfinite(prob).all() and prob.min() >= 1e-13 and prob[1] == pytest.approx(1.0)
    for _ in range(10):
        fuse_histogram(prob, np.array([40, 0, 0, 0, 0], np.float32), measurement_gain(p, k), 1e-13)
    assert prob.argmax() == 0


def test_posterior_is_calibrated_when_p_matches_the_noise() -> None:
    """80 % correct labels fused with p = 0.8: voxels claiming q are right q of the time."""
    rng = np.random.default_rng(1)
    k, p, n_vox = 4, 0.8, 20000
    truth = rng.integers(0, k, n_vox)
    gain = measurement_gain(p, k)
    conf = np.empty(n_vox)
    correct = np.empty(n_vox, bool)
    for v in range(n_vox):
        prob = np.full(k, 1 / k, np.float32)
        for _ in range(rng.integers(1, 4)):
            obs = (
                truth[v] if rng.random() < p else rng.choice([c for c in range(k) if c != truth[v]])
            )
            counts = np.zeros(k, np.float32)
            counts[obs] = 1
            fuse_histogram(prob, counts, gain, 1e-13)
        conf[v] = prob.max()
        correct[v] = prob.argmax() == truth[v]
    bins = np.digitize(conf, [0.5, 0.7, 0.9, 0.95, 0.99])
    for b in np.unique(bins):
        sel = bins == b
        if sel.sum() > 500:
            assert correct[sel].mean() == pytest.approx(conf[sel].mean(), abs=0.02)


def test_class_table_skips_void_and_maps_sparse_ids() -> None:
    table = class_index_table(np.array([0, 3, 7, 200]))
    assert table[0] == -1 and table[3] == 0 and table[7] == 1 and table[200] == 2
    assert table[5] == -1


def _plane_scene(labels_fn, label_ids, p=0.9):
    """A floor seen from 2 m; labels from ``labels_fn(depth)``; returns the integrator."""
    integ = TsdfIntegrator(MappingConfig(voxel_size=0.05, label_probability=p), np.array(label_ids))
    for dx in (-0.1, 0.1):
        T = look_at(np.array([dx, 0.0, 2.0]), np.array([0.0, 0.0, 0.0]), up=np.array([0, 1.0, 0]))
        depth = render_plane(T, np.zeros(3), np.array([0, 0, 1.0]), RAYS)
        integ.integrate(depth, T, rays=RAYS, labels=labels_fn(depth))
    return integ


def _voxel_centres_and_fields(integ):
    g = integ.grid
    n = g.num_blocks
    centres = np.concatenate([g.voxel_centers(s) for s in range(n)])
    return (
        centres,
        g.weight[:n].ravel(),
        g.label_count[:n].ravel(),
        g.label_prob[:n].reshape(-1, g.num_classes),
    )


def test_labels_fused_only_in_the_truncation_band() -> None:
    integ = _plane_scene(lambda d: np.full(d.shape, 7, np.uint8), [0, 3, 7, 200])
    centres, weight, label_count, label_prob = _voxel_centres_and_fields(integ)
    z = centres[:, 2]
    trunc = integ.config.truncation
    free = (weight > 0) & (z > trunc + 0.5 * integ.config.voxel_size)
    vs = integ.config.voxel_size
    front = integ.config.label_surface_band_voxels * vs  # labels in front of the surface
    band = (weight > 0) & (z > -trunc + 0.5 * vs) & (z < front - 0.5 * vs)
    assert free.sum() > 1000 and band.sum() > 1000
    assert np.all(label_count[free] == 0)  # carved free space holds no label evidence
    assert np.all(label_prob[free] == pytest.approx(1 / 3))  # still the uniform prior
    assert np.mean(label_count[band] > 0) > 0.95
    assert np.all(label_prob[band & (label_count > 0)].argmax(axis=1) == 1)  # class index of id 7
    mesh = extract_mesh(integ.grid, integ.class_ids)
    assert set(np.unique(mesh.labels)) == {7}
    # a frame's pixels in a voxel are one observation (p = 0.9, 3 classes): two frames make at
    # most two, 0.81 / (0.81 + 2 * 0.05^2) = 0.9939 (less where a vertex lies off a voxel's
    # centre or the second view adds less), never certainty
    assert mesh.label_prob.min() > 0.8
    assert 0.97 < np.median(mesh.label_prob) < 0.81 / (0.81 + 2 * 0.05**2) + 1e-6


def test_void_pixels_carry_geometry_but_no_label() -> None:
    integ = _plane_scene(lambda d: np.zeros(d.shape, np.uint8), [0, 1, 2])
    _, weight, label_count, _ = _voxel_centres_and_fields(integ)
    assert (weight > 0).sum() > 1000
    assert np.all(label_count == 0)
    mesh = extract_mesh(integ.grid, integ.class_ids)
    assert len(mesh.vertices) > 100
    assert np.all(mesh.labels == 0) and np.all(mesh.label_prob == 0)


@pytest.mark.parametrize(
    ("integration", "min_accuracy", "min_confidence"),
    [("projective", 0.93, 0.5), ("raycast", 0.98, 0.8)],
)
def test_noisy_labels_are_recovered_on_every_face(
    integration: str, min_accuracy: float, min_confidence: float
) -> None:
    """Two classes split at x = 0, labels 70 % correct per pixel, 4 classes, p = 0.7.

    The ray caster counts every bundle ray crossing a voxel (several per view); projective
    integration gives each voxel one observation per view (its pixel's bundle): 8 views."""
    rng = np.random.default_rng(3)
    lo, hi = np.array([-2.0, -2.0, 0.0]), np.array([2.0, 2.0, 2.5])
    cfg = MappingConfig(voxel_size=0.05, label_probability=0.7, integration=integration)
    integ = TsdfIntegrator(cfg, np.arange(5))
    center = np.array([0.0, 0.0, 1.2])
    for a in np.linspace(0, 2 * np.pi, 8, endpoint=False):
        T = look_at(center, center + np.array([np.cos(a), np.sin(a), -0.3]))
        depth, face = render_box_inside(T, lo, hi, RAYS)
        truth = np.where(face % 2 == 0, 1, 2) + 2 * (face >= 4)  # four classes by face group
        noise = rng.random(truth.shape) > 0.7
        wrong = (truth - 1 + rng.integers(1, 4, truth.shape)) % 4 + 1
        labels = np.where(noise, wrong, truth).astype(np.uint8)
        integ.integrate(depth, T, rays=RAYS, labels=labels)
    mesh = extract_mesh(integ.grid, integ.class_ids)
    v = mesh.vertices
    d = np.stack([v[:, 0] - lo[0], hi[0] - v[:, 0], v[:, 1] - lo[1], hi[1] - v[:, 1], v[:, 2] - lo[2], hi[2] - v[:, 2]], 1)  # fmt: skip  # noqa: E501
    # the vertex's face, away from edges where two faces meet
    order = np.sort(d, axis=1)
    clear = order[:, 1] - order[:, 0] > 0.15
    face = np.argmin(d, axis=1)
    truth = np.where(face % 2 == 0, 1, 2) + 2 * (face >= 4)
    acc = np.mean(mesh.labels[clear] == truth[clear])
    assert acc > min_accuracy  # the mean of many noisy pixels is one strong observation a view
    # per-pixel noise makes each view weaker (8 views, one observation each when projective)
    assert np.mean(mesh.label_prob[clear]) > min_confidence
