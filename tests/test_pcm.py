"""PCM: Kimera-RPGO's reference cases, covariance calibration, incremental = batch, chains."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from chimera.core.geometry import so3_exp
from chimera.io.g2o import read_g2o
from chimera.pgo import Pcm, PcmConfig
from chimera.pgo.robust import build_pcm, classify_edges
from chimera.pgo.synthetic import make_outlier_graph


def rz(a: float) -> np.ndarray:
    return so3_exp(np.array([0.0, 0.0, a]))


@pytest.mark.parametrize(("variance", "accepted"), [(0.1, True), (0.05, False)])
def test_kimera_testpcm_odometry_check(variance, accepted):
    """Kimera-RPGO testPcm: three (Rz 90°, 1 m) steps, loop 3→0 measured as (Rz 1.51, 0.8 m),
    odometry threshold 0.3: accepted at variance 0.1 (distance ≈ 0.29), rejected at 0.05."""
    info = np.eye(6) / variance
    pcm = Pcm(3, PcmConfig(odom_threshold=0.3, loop_threshold=-1))
    for k in range(3):
        pcm.add_odometry(k, k + 1, rz(np.pi / 2), np.array([1.0, 0, 0]), info)
    assert pcm.add_loop(3, 0, rz(1.51), np.array([0.8, 0, 0]), info) is accepted
    d = pcm.odometry_distances[0]
    assert 0.2 < d < 0.4
    assert bool(d < 0.3) is accepted
    assert len(pcm.solve().accepted) == int(accepted)


def test_robot_a_thresholds_like_kimera(shared_data):
    """PCM3D(0, 10) rejects all 3 loops of robot_a; PCM3D(100, 100) keeps them all."""
    graph = read_g2o(shared_data("pose_graphs", "kimera_rpgo", "robot_a.g2o"))
    odometry, candidates = classify_edges(graph)
    assert len(odometry) == 49 and len(candidates) == 3
    pcm, _ = build_pcm(graph, PcmConfig(odom_threshold=0.0, loop_threshold=10.0))
    assert len(pcm.solve().accepted) == 0
    pcm, _ = build_pcm(graph, PcmConfig(odom_threshold=100.0, loop_threshold=100.0))
    np.testing.assert_array_equal(pcm.solve().accepted, [0, 1, 2])
    # robot-prefixed symbol keys survive: the loops are a38→a49, a28→a39, a33→a27
    base = int(graph.vertex_ids[0])
    assert base == ord("a") << 56
    pairs = [(int(graph.edge_i[e]) - base, int(graph.edge_j[e]) - base) for e in candidates]
    assert pairs == [(38, 49), (28, 39), (33, 27)]


def test_pairwise_distances_are_chi_square_distributed():
    """First-order covariance propagation is calibrated: for true loops the squared cycle errors
    have the mean and spread of chi2(6)."""
    og = make_outlier_graph(num_poses=800, num_loops=80, outlier_fraction=0.0, seed=5)
    pcm, cand = build_pcm(og.graph)
    P, Q = np.triu_indices(len(cand), 1)
    d2 = pcm.pairwise_distances(P, Q) ** 2
    assert np.mean(d2) == pytest.approx(6.0, rel=0.15)
    assert np.quantile(d2, 0.9) == pytest.approx(chi2.ppf(0.9, 6), rel=0.2)
    assert np.mean(pcm.odometry_distances**2) == pytest.approx(6.0, rel=0.25)


def test_incremental_equals_batch_and_clustered_outliers_are_rejected():
    og = make_outlier_graph(num_poses=800, num_loops=80, outlier_fraction=0.5, seed=1)
    g = og.graph
    batch, cand = build_pcm(g)
    inc = Pcm(3)
    for e in np.flatnonzero(og.is_odometry):
        inc.add_odometry(g.edge_i[e], g.edge_j[e], g.edge_R[e], g.edge_t[e], g.information[e])
    for e in cand:
        inc.add_loop(g.edge_i[e], g.edge_j[e], g.edge_R[e], g.edge_t[e], g.information[e])
    np.testing.assert_array_equal(inc.consistency, batch.consistency)
    sol = inc.solve()
    np.testing.assert_array_equal(sol.accepted, batch.solve().accepted)
    assert sol.optimal
    truth = og.is_inlier_loop[cand]
    precision = truth[sol.accepted].mean()
    recall = truth[sol.accepted].sum() / truth.sum()
    assert precision >= 0.95 and recall >= 0.95


def test_two_robots_cross_loops():
    """Loops between two chains are tested against each other with both chains' drift; a loop
    with a wrong inter-robot transform is rejected."""
    rng = np.random.default_rng(0)
    a0, b0 = ord("a") << 56, ord("b") << 56
    pcm = Pcm(3)
    info = np.diag([400.0] * 3 + [1e4] * 3)
    step = np.array([1.0, 0.0, 0.0])
    for k in range(20):
        pcm.add_odometry(a0 + k, a0 + k + 1, np.eye(3), step, info)
        pcm.add_odometry(b0 + k, b0 + k + 1, np.eye(3), step, info)
    # robot b's frame: 2 m to the left of robot a's, same orientation
    offset = np.array([0.0, 2.0, 0.0])
    for k in (3, 8, 12, 17):
        noise = rng.normal(0, 0.01, 3)
        pcm.add_loop(a0 + k, b0 + k, np.eye(3), offset + noise, info)
    pcm.add_loop(b0 + 10, a0 + 10, rz(0.5), np.array([1.0, -3.0, 0.0]), info)  # wrong
    sol = pcm.solve()
    np.testing.assert_array_equal(sol.accepted, [0, 1, 2, 3])
    assert np.isnan(pcm.odometry_distances).all()  # no odometry cycle across robots


def test_2d_graph():
    """SE(2): a square loop driven twice; a consistent and an inconsistent loop closure."""
    pcm = Pcm(2)
    info = np.diag([100.0, 100.0, 1000.0])
    R90 = np.array([[0.0, -1.0], [1.0, 0.0]])
    for k in range(8):
        pcm.add_odometry(k, k + 1, R90 if k % 2 else np.eye(2), np.array([1.0, 0.0]), info)
    assert pcm.add_loop(8, 0, np.eye(2), np.zeros(2), info)
    assert pcm.add_loop(7, 0, R90, np.array([1.0, 0.0]), info)
    assert not pcm.add_loop(6, 1, np.eye(2), np.array([5.0, 5.0]), info)
    np.testing.assert_array_equal(pcm.solve().accepted, [0, 1])


def test_odometry_must_be_consecutive():
    pcm = Pcm(3)
    with pytest.raises(ValueError, match="consecutive"):
        pcm.add_odometry(0, 2, np.eye(3), np.zeros(3), np.eye(6))
    with pytest.raises(ValueError, match="unknown vertex"):
        pcm.add_loop(0, 5, np.eye(3), np.zeros(3), np.eye(6))


@pytest.mark.parametrize(("probability", "weight_sum"), [(0.01, 0.0), (0.99, 3.0)])
def test_robot_a_gnc_thresholds_like_kimera(shared_data, probability, weight_sum):
    """Kimera-RPGO: GNC at alpha 0.01 gives the 3 loops of robot_a weight 0, at 0.99 weight 1."""
    from chimera.pgo import RobustPgoConfig, robust_pgo
    from chimera.pgo.config import GncPgoConfig

    graph = read_g2o(shared_data("pose_graphs", "kimera_rpgo", "robot_a.g2o"))
    cfg = RobustPgoConfig(gnc=GncPgoConfig(inlier_probability=probability))
    res = robust_pgo(graph, "gnc", cfg)
    assert res.gnc_weights.sum() == pytest.approx(weight_sum, abs=1e-6)


@pytest.mark.parametrize("prob", [0.5, 0.95, 0.999999])
@pytest.mark.parametrize("dof", [3, 6])
def test_chi2_quantile_is_scipy_stats_value(prob: float, dof: int) -> None:
    from chimera.pgo.config import chi2_quantile

    assert chi2_quantile(prob, dof) == float(chi2.ppf(prob, dof))
    assert chi2.cdf(chi2_quantile(prob, dof), dof) == pytest.approx(prob, abs=1e-12)
