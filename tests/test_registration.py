"""Robust registration (TEASER-style) against known transforms, with up to 95 % outliers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from chimera.core.geometry import make_pose
from chimera.gnc import interval_voting, register, weighted_umeyama
from pose_checks import assert_pose_close

TEASER_CASES = [f"benchmark_{k}" for k in range(1, 7)]


def corrupted_correspondences(src, rng, outlier_rate, sigma, scale=1.0):
    R = Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
    t = rng.uniform(-1, 1, 3)
    dst = scale * src @ R.T + t + rng.normal(0, sigma, src.shape)
    out = rng.random(len(src)) < outlier_rate
    lo, hi = dst.min(axis=0), dst.max(axis=0)
    dst[out] = rng.uniform(lo, hi, (out.sum(), 3))
    return dst, R, t, out


@pytest.mark.parametrize("n", [200, 1000])
def test_95_percent_outliers_rotation_below_1deg_translation_below_1cm(n):
    rng = np.random.default_rng(n)
    src = rng.uniform(-0.5, 0.5, (n, 3))
    sigma = 0.002
    dst, R, t, out = corrupted_correspondences(src, rng, 0.95, sigma)
    res = register(src, dst, noise_bound=5 * sigma)
    T_est = make_pose(res.rotation, res.translation)
    assert_pose_close(T_est, make_pose(R, t), max_deg=1.0, max_m=0.01)
    true_inliers = set(np.flatnonzero(~out).tolist())
    assert true_inliers <= set(res.inliers.tolist())
    assert len(set(res.inliers.tolist()) - true_inliers) <= 2  # outliers landing within the bound
    assert res.scale == 1.0


def test_scale_rotation_translation_with_90_percent_outliers():
    rng = np.random.default_rng(7)
    src = rng.uniform(-0.5, 0.5, (300, 3))
    dst, R, t, _ = corrupted_correspondences(src, rng, 0.9, 0.001, scale=2.3)
    res = register(src, dst, noise_bound=0.006, estimate_scale=True)
    assert res.scale == pytest.approx(2.3, rel=2e-3)
    T_est = make_pose(res.rotation, res.translation)
    assert_pose_close(T_est, make_pose(R, t), max_deg=0.5, max_m=0.01)


def test_bunny_with_generated_correspondences(shared_data):
    from chimera.io.ply import read_ply

    pts = read_ply(shared_data("registration", "bunny", "bun_zipper_res3.ply")).vertices
    pts = (pts - pts.mean(axis=0)) / np.ptp(pts, axis=0).max()  # unit-size bunny
    rng = np.random.default_rng(11)
    src = pts[rng.choice(len(pts), 1000, replace=False)]
    dst, R, t, _ = corrupted_correspondences(src, rng, 0.95, 0.001)
    res = register(src, dst, noise_bound=0.005)
    T_est = make_pose(res.rotation, res.translation)
    assert_pose_close(T_est, make_pose(R, t), max_deg=1.0, max_m=0.01)


@pytest.mark.parametrize("case", TEASER_CASES)
def test_teaser_benchmark_cases(shared_data, case):
    from chimera.io.ply import read_ply

    d: Path = shared_data("registration", "teaser_benchmark_synthetic", case)
    src, dst = read_ply(d / "src.ply").vertices, read_ply(d / "dst.ply").vertices
    R = np.loadtxt(d / "R_ref.csv", delimiter=",")
    t = np.loadtxt(d / "t_ref.csv", delimiter=",")
    s = float(np.loadtxt(d / "s_ref.csv"))
    bound = float((d / "parameters.txt").read_text().split("Noise Bound:")[1].split()[0])
    res = register(src, dst, noise_bound=bound, estimate_scale=True)
    T_est = make_pose(res.rotation, res.translation)
    assert_pose_close(T_est, make_pose(R, t), max_deg=1.0, max_m=0.01)
    assert res.scale == pytest.approx(s, rel=0.01)


def test_interval_voting_finds_the_consensus():
    values = np.array([1.0, 1.05, 0.97, 1.02, 5.0, 9.0, 5.1])
    sets = interval_voting(values, 0.1, top=2)
    np.testing.assert_array_equal(np.sort(sets[0]), [0, 1, 2, 3])
    np.testing.assert_array_equal(np.sort(sets[1]), [4, 6])


def test_weighted_umeyama_recovers_similarity_exactly():
    rng = np.random.default_rng(3)
    src = rng.normal(size=(20, 3))
    R = Rotation.random(random_state=4).as_matrix()
    s, R_est, t_est = weighted_umeyama(src, 1.7 * src @ R.T + [1, 2, 3], with_scale=True)
    assert s == pytest.approx(1.7)
    np.testing.assert_allclose(R_est, R, atol=1e-12)
    np.testing.assert_allclose(t_est, [1, 2, 3], atol=1e-12)


def test_bad_input_is_reported():
    with pytest.raises(ValueError, match="at least 3"):
        register(np.zeros((2, 3)), np.zeros((2, 3)), 0.1)
    with pytest.raises(ValueError, match="positive"):
        register(np.zeros((5, 3)), np.zeros((5, 3)), 0.0)
