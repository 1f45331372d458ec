"""Object localization: FPFH (Open3D's convention), exact TLS voting, the TEASER-style estimator,
the rotation certificate and the multi-instance loop, on scenes with exact poses."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from chimera.core.geometry import rotation_angle
from chimera.gnc.certify import (
    _slackness_operator,
    certify_rotation,
    project_multipliers,
    quasar_cost_matrix,
)
from chimera.gnc.correspondences import match_features
from chimera.gnc.features import estimate_normals, fpfh, voxel_downsample
from chimera.gnc.locate import describe, estimate_pose, locate, tls_voting
from chimera.gnc.registration import weighted_horn_rotation
from locate_scenes import cluttered_scene, compound_object, random_poses

VOXEL = 0.01


def errors(R_est, t_est, R, t) -> tuple[float, float]:
    return float(np.degrees(rotation_angle(R_est.T @ R))), float(np.linalg.norm(t_est - t))


@pytest.fixture(scope="module")
def model():
    pts, nrm = compound_object(0.004, np.random.default_rng(5))
    return describe(pts, VOXEL, normals=nrm)


def test_fpfh_blocks_sum_to_200_and_are_invariant_to_a_rigid_motion():
    rng = np.random.default_rng(0)
    pts, _ = compound_object(0.004, rng)
    p, _ = voxel_downsample(pts + rng.normal(0, 5e-4, pts.shape), VOXEL)  # no exact ties
    n, ok = estimate_normals(p, 2 * VOXEL, outward=True)
    f = fpfh(p, n, 5 * VOXEL)
    blocks = f.reshape(len(p), 3, 11).sum(axis=2)
    has_nbrs = blocks.sum(axis=1) > 0
    assert has_nbrs.mean() > 0.99 and ok.mean() > 0.99
    np.testing.assert_allclose(blocks[has_nbrs], 200.0, atol=1e-9)
    R = Rotation.from_rotvec([0.3, -1.1, 0.7]).as_matrix()
    g = fpfh(p @ R.T + [1.0, -2.0, 0.5], n @ R.T, 5 * VOXEL)
    diff = np.abs(f - g).max(axis=1)
    # rounding can flip a near-tied source/target choice: one pair moves one bin in a few rows
    assert np.mean(diff > 1e-9) < 0.1 and diff.max() < 100 / 50


@pytest.mark.slow
def test_fpfh_equals_open3d_on_3dmatch(shared_data):
    o3d = pytest.importorskip("open3d")
    from chimera.io.ply import read_ply

    v = 0.05
    cloud = read_ply(shared_data("registration", "3dmatch_pair_teaser_fpfh", "cloud_bin_0.ply"))
    p, _ = voxel_downsample(cloud.vertices, v)
    n, _ = estimate_normals(p, 2 * v, 30)
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(p)
    pc.normals = o3d.utility.Vector3dVector(n)
    search = o3d.geometry.KDTreeSearchParamHybrid(radius=5 * v, max_nn=100)
    ref = np.asarray(o3d.pipelines.registration.compute_fpfh_feature(pc, search).data).T
    np.testing.assert_allclose(fpfh(p, n, 5 * v), ref, atol=1e-9)


def test_tls_voting_is_the_exact_minimizer():
    rng = np.random.default_rng(3)
    v = np.concatenate([rng.normal(2.0, 0.01, 30), rng.uniform(-5, 5, 40)])
    b = rng.uniform(0.02, 0.2, len(v))
    x, inl = tls_voting(v, b)
    grid = np.linspace(-6, 6, 200_001)
    cost = np.minimum((grid[:, None] - v) ** 2 / b**2, 1.0).sum(axis=1)
    assert np.minimum((x - v) ** 2 / b**2, 1.0).sum() <= cost.min() + 1e-9
    assert abs(x - 2.0) < 0.01 and inl[:30].all()


def test_mutual_matching_pairs_each_point_with_its_twin():
    rng = np.random.default_rng(0)
    fa = rng.random((50, 33))
    perm = rng.permutation(50)
    fb = fa[perm] + rng.normal(0, 1e-4, (50, 33))
    pairs = match_features(fa, fb)
    assert len(pairs) == 50
    assert np.array_equal(perm[pairs[:, 1]], pairs[:, 0])
    assert len(match_features(fa, fb, k=3, max_correspondences=120)) == 120


@pytest.mark.parametrize("outliers", [0.95, 0.99])
def test_estimate_pose_at_extreme_outlier_rates(outliers):
    rng = np.random.default_rng(int(outliers * 100))
    n = 1000
    src = rng.uniform(-0.5, 0.5, (n, 3))
    R = Rotation.random(random_state=4).as_matrix()
    t = np.array([0.3, -0.2, 1.0])
    dst = src @ R.T + t + rng.normal(0, 0.002, src.shape)
    out = rng.random(n) < outliers
    dst[out] = rng.uniform(dst.min(0), dst.max(0), (out.sum(), 3))
    est = estimate_pose(src, dst, 0.01, min_clique=5, certify=True)
    assert est.valid and est.certified and est.suboptimality < 1e-3
    dr, dt = errors(est.rotation, est.translation, R, t)
    assert dr < 2.0 and dt < 0.02
    assert set(np.flatnonzero(~out)) <= set(est.inliers.tolist())


def test_estimate_pose_with_scale():
    rng = np.random.default_rng(8)
    src = rng.uniform(-0.5, 0.5, (300, 3))
    R = Rotation.random(random_state=2).as_matrix()
    dst = 1.7 * src @ R.T + [1.0, 2.0, 3.0]
    dst[:240] = rng.uniform(dst.min(0), dst.max(0), (240, 3))  # 80 % outliers
    est = estimate_pose(src, dst, 0.005, estimate_scale=True)
    assert est.scale == pytest.approx(1.7, rel=1e-6)
    assert errors(est.rotation, est.translation, R, [1.0, 2.0, 3.0])[0] < 1e-4


def test_pure_outliers_give_no_hypothesis_instead_of_a_fallback():
    rng = np.random.default_rng(1)
    est = estimate_pose(rng.random((200, 3)), rng.random((200, 3)), 0.002, min_clique=10)
    assert not est.valid and len(est.clique) < 10


def _tims(rng, n, out, bound):
    a = rng.uniform(-1, 1, (n, 3))
    R = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
    b = a @ R.T + rng.normal(0, bound / 10, (n, 3))
    b[n - out :] = rng.uniform(0, 10, (out, 3))
    return a, b, R


def test_certifier_cost_matrix_and_slackness_operator_are_exact():
    rng = np.random.default_rng(0)
    a, b, R = _tims(rng, 12, 3, 0.1)
    q = Rotation.from_matrix(R).as_quat()
    r2 = np.sum((b - a @ R.T) ** 2, axis=1) / 0.1**2
    theta = np.concatenate([[1.0], np.where(r2 <= 1, 1.0, -1.0)])
    x = np.kron(theta, q)
    assert x @ quasar_cost_matrix(a, b, 0.1) @ x == pytest.approx(np.minimum(r2, 1).sum())
    y = rng.normal(size=len(x))
    direct = project_multipliers((np.outer(y, x) + np.outer(x, y)) / 2) @ x
    np.testing.assert_allclose(_slackness_operator(q, theta) @ y, direct, atol=1e-12)


def test_certifier_on_teasers_case():
    """TEASER's certification test: vectors in [-1, 1]^3, 10 % outliers in [0, 10]^3, beta 0.01."""
    rng = np.random.default_rng(9)
    a = rng.uniform(-1, 1, (60, 3))
    R = Rotation.random(random_state=9).as_matrix()
    b = a @ R.T
    b[54:] = rng.uniform(0, 10, (6, 3))
    cert = certify_rotation(R, a, b, 0.01)
    assert cert.certified and cert.suboptimality <= 1e-5
    assert list(cert.inliers) == list(range(54))
    tilted = Rotation.from_rotvec([0, np.radians(10), 0]).as_matrix() @ R
    assert not certify_rotation(tilted, a, b, 0.01, max_iterations=20).certified


def test_certifier_certifies_the_optimum_and_its_bound_is_sound():
    rng = np.random.default_rng(2)
    a, b, _ = _tims(rng, 20, 4, 1.0)
    R = weighted_horn_rotation(a, b, np.r_[np.ones(16), np.zeros(4)])  # TLS optimum: LS on inliers
    cert = certify_rotation(R, a, b, 1.0)
    assert cert.certified and cert.suboptimality < 1e-3
    wrong = Rotation.from_rotvec([0, 0, np.radians(10)]).as_matrix() @ R
    bad = certify_rotation(wrong, a, b, 1.0)
    assert not bad.certified
    # sound: the certified gap of the wrong rotation covers its true excess over the optimum
    assert bad.suboptimality >= (bad.cost - cert.cost) / bad.cost - 1e-9


def test_locates_the_object_in_clutter_with_noise(model):
    rng = np.random.default_rng(11)
    pts, nrm = compound_object(0.004, rng)
    ((R, t),) = random_poses(1, rng)
    sp, sn = cluttered_scene(pts, nrm, [(R, t)], 0.005, 0.002, rng, n_clutter=6)
    scene = describe(sp, VOXEL, normals=sn)
    found = locate(model, scene, VOXEL, VOXEL, max_instances=1)
    assert len(found) == 1
    dr, dt = errors(found[0].rotation, found[0].translation, R, t)
    assert dr < 2.0 and dt < 0.02
    assert found[0].inliers / found[0].correspondences < 0.5  # most matches were wrong


def test_finds_two_copies_and_nothing_else(model):
    rng = np.random.default_rng(12)
    pts, nrm = compound_object(0.004, rng)
    poses = random_poses(2, rng)
    sp, sn = cluttered_scene(pts, nrm, poses, 0.005, 0.002, rng, n_clutter=6)
    found = locate(model, describe(sp, VOXEL, normals=sn), VOXEL, VOXEL, max_instances=4)
    assert len(found) == 2
    for R, t in poses:
        best = min((errors(f.rotation, f.translation, R, t) for f in found), key=lambda e: e[1])
        assert best[0] < 2.0 and best[1] < 0.02


@pytest.mark.slow
def test_bunny_in_clutter(shared_data):
    from chimera.io.ply import read_ply

    bunny = read_ply(shared_data("registration", "bunny", "bun_zipper_res3.ply")).vertices
    bunny = bunny - bunny.mean(axis=0)
    rng = np.random.default_rng(21)
    v = 0.005
    mdl = describe(bunny, v, outward=True)
    R = Rotation.random(random_state=3).as_matrix()
    t = np.array([0.2, -0.1, 0.08])
    clutter_pts, clutter_n = cluttered_scene(np.zeros((0, 3)), np.zeros((0, 3)), [], 0.005, 0, rng)
    placed = bunny @ R.T + t
    sp = np.concatenate([placed, clutter_pts])
    sp += rng.normal(0, 0.001, sp.shape)
    bunny_normals, _ = estimate_normals(bunny, 0.01, outward=True)
    sn = np.concatenate([bunny_normals @ R.T, clutter_n])
    found = locate(mdl, describe(sp, v, normals=sn), v, v, max_instances=1)
    assert len(found) == 1
    dr, dt = errors(found[0].rotation, found[0].translation, R, t)
    assert dr < 2.0 and dt < 0.02
