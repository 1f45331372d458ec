"""SE-Sync on graphs with a known optimum, its certificate, and the GTSAM baselines."""

from __future__ import annotations

import numpy as np
import pytest

from chimera.core.pose_graph import PoseGraph
from chimera.errors import DataError
from chimera.pgo import SESyncOptions, SESyncProblem, certify, sesync_objective, solve
from chimera.pgo.sesync import stiefel
from chimera.pgo.synthetic import synthetic_pose_graph


def _relative_to_first(R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Remove the gauge: express every pose in the frame of pose 0."""
    R0t = R[0].T
    return R0t @ R, (t - t[0]) @ R0t.T


@pytest.mark.parametrize("dim", [2, 3])
def test_noise_free_graph_is_solved_exactly(dim: int) -> None:
    graph, R_true, t_true = synthetic_pose_graph(120, dim=dim, rot_sigma=0.0, trans_sigma=0.0)
    # start far away: the odometry of a noise-free graph is already exact, chordal must find it
    result = solve(graph)
    assert result.certified
    assert abs(result.objective) < 1e-8
    R, t = _relative_to_first(result.rotations, result.translations)
    Rg, tg = _relative_to_first(R_true, t_true)
    np.testing.assert_allclose(R, Rg, atol=1e-6)
    np.testing.assert_allclose(t, tg, atol=1e-5)
    assert np.allclose(np.linalg.det(result.rotations), 1.0)


def test_reduced_cost_equals_objective_with_optimal_translations() -> None:
    graph, _, _ = synthetic_pose_graph(60, dim=3, rot_sigma=0.1, trans_sigma=0.2, seed=3)
    problem = SESyncProblem.from_graph(graph)
    R = graph.rotations  # any rotations
    t = problem.translations(R)
    V = np.swapaxes(R, 1, 2)
    assert problem.cost(V) == pytest.approx(sesync_objective(graph, R, t), rel=1e-10)
    # the eliminated translations are the least-squares optimum: perturbing them only adds cost
    rng = np.random.default_rng(0)
    worse = sesync_objective(graph, R, t + 1e-3 * rng.standard_normal(t.shape))
    assert worse > sesync_objective(graph, R, t)


def test_objective_matches_independent_per_edge_sum() -> None:
    graph, R, t = synthetic_pose_graph(30, dim=3, rot_sigma=0.05, trans_sigma=0.1, seed=1)
    ei, ej = graph.edge_index()
    kappa, tau = graph.kappa(), graph.tau()
    total = 0.0
    for e in range(graph.num_edges):
        i, j = ei[e], ej[e]
        total += kappa[e] * np.linalg.norm(R[j] - R[i] @ graph.edge_R[e]) ** 2
        total += tau[e] * np.linalg.norm(t[j] - t[i] - R[i] @ graph.edge_t[e]) ** 2
    assert sesync_objective(graph, R, t) == pytest.approx(total, rel=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_noisy_graph_certified_and_no_worse_than_gtsam(dim: int) -> None:
    graph, _, _ = synthetic_pose_graph(200, dim=dim, rot_sigma=0.05, trans_sigma=0.1, seed=2)
    se = solve(graph)
    lm = solve(graph, solver="gtsam-lm", init="chordal")
    assert se.certified and se.objective > 0
    assert se.suboptimality_bound < 1e-6 * se.objective + 1e-9
    # the lower bound holds for every estimate, the local solver's included
    assert lm.objective >= se.lower_bound - 1e-9 * se.objective
    assert se.objective <= lm.objective * (1 + 1e-6)


def test_certificate_rejects_a_non_optimal_estimate() -> None:
    graph, _, _ = synthetic_pose_graph(150, dim=3, rot_sigma=0.05, trans_sigma=0.1, seed=4)
    opt = solve(graph)
    rng = np.random.default_rng(1)
    from chimera.core.geometry import so3_exp

    R_bad = opt.rotations @ so3_exp(0.3 * rng.standard_normal((graph.num_poses, 3)))
    problem = SESyncProblem.from_graph(graph)
    t_bad = problem.translations(R_bad)
    bound = certify(graph, R_bad, t_bad, problem=problem)
    assert not bound.certified
    assert bound.lambda_min < -1e-3
    F_bad = sesync_objective(graph, R_bad, t_bad)
    assert F_bad > 1.5 * opt.objective
    # still a valid bound: the optimum lies above it
    assert bound.lower_bound <= opt.objective * (1 + 1e-9)
    assert bound.suboptimality_bound >= F_bad - opt.objective - 1e-6 * F_bad


def _twisted_cycle(n: int = 10) -> PoseGraph:
    """A 2D cycle whose measurements are all the identity, its vertices in the 'twisted state'
    (heading 2 pi k / n): a non-optimal critical point, and a local minimum of SO(2)^n."""
    theta = 2.0 * np.pi * np.arange(n) / n
    c, s = np.cos(theta), np.sin(theta)
    R = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
    ei = np.arange(n)
    return PoseGraph(
        dim=2,
        vertex_ids=np.arange(n, dtype=np.int64),
        rotations=R,
        translations=np.zeros((n, 2)),
        edge_i=ei,
        edge_j=(ei + 1) % n,
        edge_R=np.broadcast_to(np.eye(2), (n, 2, 2)).copy(),
        edge_t=np.zeros((n, 2)),
        information=np.broadcast_to(np.diag([1.0, 1.0, 10.0]), (n, 3, 3)).copy(),
    )


def test_staircase_escapes_a_local_minimum_where_gtsam_stays() -> None:
    graph = _twisted_cycle()
    F_twisted = sesync_objective(graph, graph.rotations, graph.translations)
    assert F_twisted > 1.0
    lm = solve(graph, solver="gtsam-lm", init="odometry")
    assert lm.objective == pytest.approx(F_twisted, rel=1e-6)  # stuck: zero gradient
    assert not lm.certified
    # SE-Sync from the same point at rank d: certificate fails, escape one rank up, optimum 0
    se = solve(graph, init="odometry", options=SESyncOptions(r0=2))
    assert se.rank > 2
    assert se.certified
    assert se.objective < 1e-8


def test_disconnected_graph_names_components() -> None:
    graph, _, _ = synthetic_pose_graph(20, dim=2, rot_sigma=0.0, trans_sigma=0.0)
    keep = ~((graph.edge_i < 10) & (graph.edge_j >= 10))
    with pytest.raises(DataError, match=r"disconnected: 2 components \{0\.\.9: 10 poses\}"):
        solve(graph.with_edges(keep))


def test_rounding_is_a_valid_rotation_set_for_a_lifted_point() -> None:
    graph, _, _ = synthetic_pose_graph(50, dim=3, rot_sigma=0.05, trans_sigma=0.1, seed=5)
    problem = SESyncProblem.from_graph(graph)
    from chimera.pgo.sesync.solver import round_solution

    rng = np.random.default_rng(2)
    V = stiefel.retract(stiefel.lift(graph.rotations, 5), 0.1 * rng.standard_normal((50, 3, 5)))
    R = round_solution(problem, V)
    np.testing.assert_allclose(
        R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(R), 1.0)


def test_unknown_solver_is_rejected() -> None:
    graph, _, _ = synthetic_pose_graph(10, dim=2)
    with pytest.raises(ValueError, match="unknown solver"):
        solve(graph, solver="ceres")
