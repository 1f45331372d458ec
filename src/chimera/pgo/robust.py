"""Robust pose-graph optimization: PCM, GNC (GTSAM's GncLMOptimizer) or both, then a clean solve.

Edges between consecutive vertex ids are odometry (trusted, GNC known inliers); every other edge
is a loop-closure candidate. Methods:

- ``none``: every candidate is kept;
- ``pcm``: the maximum pairwise-consistent set (:mod:`chimera.pgo.pcm`);
- ``gnc``: GTSAM's GNC-TLS over all candidates, odometry and the gauge prior as known inliers;
- ``pcm+gnc``: GNC over the PCM survivors — PCM removes mutually inconsistent clusters that GNC
  alone can lock onto, GNC removes what slips through PCM's per-pair thresholds — followed by a
  cluster check on the truncated-least-squares cost (:func:`prune_clusters`) for outlier clusters
  that are consistent with the true loops within the odometry drift.

The accepted graph is finally solved with Levenberg-Marquardt (GTSAM); :func:`certify_inliers`
re-solves it with SE-Sync and reports the optimality certificate.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from chimera.core.geometry import adjoint, invert_pose, make_pose, se_log
from chimera.core.pose_graph import PoseGraph
from chimera.errors import ConfigError, SolverError
from chimera.pgo.config import PcmConfig, RobustPgoConfig, chi2_quantile
from chimera.pgo.pcm import Pcm, PcmSolution

if TYPE_CHECKING:
    from chimera.pgo.solve import PgoResult

ROBUST_METHODS = ("none", "pcm", "gnc", "pcm+gnc")


@dataclass
class RobustPgoResult:
    """Optimized estimate plus the loop-closure decision. Edge indices refer to the input graph."""

    method: str
    rotations: np.ndarray
    translations: np.ndarray
    odometry: np.ndarray
    candidates: np.ndarray
    accepted: np.ndarray
    rejected: np.ndarray
    gnc_weights: np.ndarray | None = None  # per candidate (NaN where GNC did not run)
    pcm: PcmSolution | None = None
    times: dict[str, float] = field(default_factory=dict)

    @property
    def inlier_fraction(self) -> float:
        return float(len(self.accepted) / len(self.candidates)) if len(self.candidates) else 1.0

    def pairs(self, graph: PoseGraph, edges: np.ndarray) -> list[list[int]]:
        """Edges as [i, j] vertex-id pairs (JSON-friendly Python ints)."""
        return [[int(graph.edge_i[e]), int(graph.edge_j[e])] for e in edges]


def classify_edges(graph: PoseGraph) -> tuple[np.ndarray, np.ndarray]:
    """(odometry, candidates) edge indices: the first edge joining ids k and k+1 (either way) is
    odometry; every other edge is a loop-closure candidate."""
    lo = np.minimum(graph.edge_i, graph.edge_j)
    consecutive = np.abs(graph.edge_j - graph.edge_i) == 1
    odom: list[int] = []
    seen: set[int] = set()
    for e in np.flatnonzero(consecutive):
        if int(lo[e]) not in seen:
            seen.add(int(lo[e]))
            odom.append(int(e))
    odometry = np.array(odom, dtype=np.int64)
    candidates = np.setdiff1d(np.arange(graph.num_edges), odometry)
    return odometry, candidates


def _forward_edge(graph: PoseGraph, e: int) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """Odometry edge e oriented k → k+1: (k, R, t, information)."""
    R, t, info = graph.edge_R[e], graph.edge_t[e], graph.information[e]
    if graph.edge_j[e] == graph.edge_i[e] + 1:
        return int(graph.edge_i[e]), R, t, info
    Zi = invert_pose(make_pose(R, t))
    Adinv = adjoint(Zi)
    d = graph.dim
    return int(graph.edge_j[e]), Zi[:d, :d], Zi[:d, d], Adinv.T @ info @ Adinv


def build_pcm(graph: PoseGraph, config: PcmConfig | None = None) -> tuple[Pcm, np.ndarray]:
    """PCM fed with the graph's odometry chains and then its candidates in file order."""
    odometry, candidates = classify_edges(graph)
    pcm = Pcm(graph.dim, config)
    forward = sorted((_forward_edge(graph, int(e)) for e in odometry), key=lambda f: f[0])
    for k, R, t, info in forward:
        pcm.add_odometry(k, k + 1, R, t, info)
    for vid in graph.vertex_ids:
        pcm.add_vertex(int(vid))
    pcm.add_loops(
        graph.edge_i[candidates],
        graph.edge_j[candidates],
        graph.edge_R[candidates],
        graph.edge_t[candidates],
        graph.information[candidates],
    )
    return pcm, candidates


def dead_reckoning(graph: PoseGraph) -> tuple[np.ndarray, np.ndarray]:
    """Compose odometry along each chain, starting every chain at the graph's estimate of its first
    vertex: an initial guess that no loop closure (and hence no outlier) can corrupt."""
    odometry, _ = classify_edges(graph)
    R, t = graph.rotations.copy(), graph.translations.copy()
    for k, Re, te, _info in sorted(
        (_forward_edge(graph, int(e)) for e in odometry), key=lambda f: f[0]
    ):
        a, b = graph.index_of(np.array([k, k + 1]))
        R[b] = R[a] @ Re
        t[b] = t[a] + R[a] @ te
    return R, t


def optimize_lm(
    graph: PoseGraph,
    edges: np.ndarray,
    rotations: np.ndarray,
    translations: np.ndarray,
    prior_sigma: float = 1e-4,
) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg-Marquardt on the given edges from the given initial estimate."""
    import gtsam

    from chimera.core.gtsam_graph import build_factor_graph, values_to_arrays

    g, values, _ = build_factor_graph(graph, edges, rotations, translations, prior_sigma)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(200)
    try:
        result = gtsam.LevenbergMarquardtOptimizer(g, values, params).optimize()
    except RuntimeError as e:
        raise SolverError(f"Levenberg-Marquardt failed: {e}") from None
    return values_to_arrays(graph, result)


def optimize_gnc(
    graph: PoseGraph,
    odometry: np.ndarray,
    candidates: np.ndarray,
    rotations: np.ndarray,
    translations: np.ndarray,
    config: RobustPgoConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """GTSAM GNC with the priors and odometry as known inliers; returns (R, t, candidate
    weights)."""
    import gtsam

    from chimera.core.gtsam_graph import build_factor_graph, values_to_arrays

    edges = np.concatenate([odometry, candidates])
    g, values, n_priors = build_factor_graph(
        graph, edges, rotations, translations, config.prior_sigma
    )
    cfg = config.gnc
    lm = gtsam.LevenbergMarquardtParams()
    lm.setMaxIterations(100)
    params = gtsam.GncLMParams(lm)
    params.setLossType(gtsam.GncLossType.TLS if cfg.loss == "tls" else gtsam.GncLossType.GM)
    params.setRelativeCostTol(cfg.relative_cost_tol)
    params.setWeightsTol(cfg.weights_tol)
    params.setKnownInliers(list(range(n_priors + len(odometry))))  # priors + odometry
    optimizer = gtsam.GncLMOptimizer(g, values, params)
    optimizer.setInlierCostThresholdsAtProbability(cfg.inlier_probability)
    try:
        result = optimizer.optimize()
    except RuntimeError as e:
        raise SolverError(f"GNC failed: {e}") from None
    weights = np.asarray(optimizer.getWeights(), dtype=float)[n_priors + len(odometry) :]
    R, t = values_to_arrays(graph, result)
    return R, t, weights


def whitened_errors2(
    graph: PoseGraph, edges: np.ndarray, rotations: np.ndarray, translations: np.ndarray
) -> np.ndarray:
    """Squared Mahalanobis error r^2 = xi^T I xi of each edge at an estimate (xi = Log(Z^-1 X_i^-1
    X_j), g2o-order information)."""
    ei, ej = graph.index_of(graph.edge_i[edges]), graph.index_of(graph.edge_j[edges])
    Xi = make_pose(rotations[ei], translations[ei])
    Xj = make_pose(rotations[ej], translations[ej])
    Z = make_pose(graph.edge_R[edges], graph.edge_t[edges])
    xi = se_log(invert_pose(Z) @ invert_pose(Xi) @ Xj)
    return np.einsum("ni,nij,nj->n", xi, graph.information[edges], xi)


def loop_clusters(graph: PoseGraph, loops: np.ndarray, window: int) -> list[np.ndarray]:
    """Group loops whose endpoints are both within ``window`` ids of each other (union-find over
    the pairs), the way perceptual aliasing produces them: runs of loops between two places."""
    a = np.minimum(graph.edge_i[loops], graph.edge_j[loops])
    b = np.maximum(graph.edge_i[loops], graph.edge_j[loops])
    parent = list(range(len(loops)))

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    close = (np.abs(a[:, None] - a[None, :]) <= window) & (
        np.abs(b[:, None] - b[None, :]) <= window
    )
    for u, v in zip(*np.nonzero(np.triu(close, 1)), strict=True):
        parent[find(int(u))] = find(int(v))
    roots = np.array([find(k) for k in range(len(loops))])
    return [loops[roots == r] for r in np.unique(roots)]


def prune_clusters(
    graph: PoseGraph,
    odometry: np.ndarray,
    candidates: np.ndarray,
    pool_all: np.ndarray,
    accepted: np.ndarray,
    rotations: np.ndarray,
    translations: np.ndarray,
    config: RobustPgoConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Drop every cluster of accepted loops whose removal lowers the truncated-least-squares cost.

    A mutually consistent outlier cluster that is also pairwise consistent with the true loops
    (within the odometry drift) survives PCM, and GNC started from the least-squares solution can
    settle in the local minimum that bends the trajectory to fit it. The TLS cost
    sum_odom r^2 + sum_loops min(r^2, c^2) tells the two hypotheses apart: for each cluster the
    graph is re-optimized with every loop of ``pool_all`` but the cluster (GNC may have pushed
    true loops out to make room for it), loops that do not fit are dropped, and the cluster is
    rejected when the result is cheaper. The cost runs over every candidate, so both
    hypotheses are scored on the same terms. Clusters of two or more loops are tested: a lone
    outlier is left to GNC.
    """
    dof = 3 if graph.dim == 2 else 6
    c2 = chi2_quantile(config.gnc.inlier_probability, dof)

    def tls_cost(R: np.ndarray, t: np.ndarray) -> float:
        r_odom = whitened_errors2(graph, odometry, R, t)
        r_loop = whitened_errors2(graph, candidates, R, t)
        return float(r_odom.sum() + np.minimum(r_loop, c2).sum())

    kept = accepted
    R, t = rotations, translations
    cost = tls_cost(R, t)
    clusters = loop_clusters(graph, accepted, config.cluster_window)
    for cluster in sorted((c for c in clusters if len(c) >= 2), key=len):
        # every candidate the pipeline considered except the cluster: loops that GNC pushed out to
        # make room for the cluster come back, and whatever does not fit then is dropped
        trial = np.setdiff1d(pool_all, cluster)
        Rt, tt = optimize_lm(graph, np.concatenate([odometry, trial]), R, t, config.prior_sigma)
        fits = whitened_errors2(graph, trial, Rt, tt) <= c2
        if not fits.all():
            trial = trial[fits]
            Rt, tt = optimize_lm(
                graph, np.concatenate([odometry, trial]), Rt, tt, config.prior_sigma
            )
        trial_cost = tls_cost(Rt, tt)
        if trial_cost < cost:
            kept, R, t, cost = trial, Rt, tt, trial_cost
    return kept, R, t


def robust_pgo(
    graph: PoseGraph,
    method: str = "pcm+gnc",
    config: RobustPgoConfig | None = None,
    initial: tuple[np.ndarray, np.ndarray] | None = None,
    optimize: bool = True,
    pcm: Pcm | None = None,
) -> RobustPgoResult:
    """Reject outlier loop closures with ``method`` and optimize the accepted graph.

    ``initial`` defaults to the graph's own vertex estimate (dead reckoning when the file had no
    vertices, since a spanning tree through an outlier would be a poor start). With
    ``optimize=False`` the final Levenberg-Marquardt solve is skipped (the estimate is then GNC's,
    or the initial one), for callers that solve the inlier graph themselves. ``pcm``: a PCM the
    caller keeps up to date with this graph's odometry and candidates in edge order (an online
    graph tests each new loop once instead of every pair again).
    """
    if method not in ROBUST_METHODS:
        raise ConfigError(
            f"unknown robust method {method!r}; choose one of {', '.join(ROBUST_METHODS)}"
        )
    config = config or RobustPgoConfig()
    if graph.num_poses == 0:
        raise SolverError("the pose graph has no vertices")
    odometry, candidates = classify_edges(graph)
    if initial is None:
        initial = (
            (graph.rotations, graph.translations)
            if graph.estimate_from_file
            else dead_reckoning(graph)
        )
    R0, t0 = initial
    times: dict[str, float] = {}
    kept = candidates
    pcm_solution = None
    weights = None
    if method in ("pcm", "pcm+gnc"):
        tic = time.perf_counter()
        if pcm is None:
            pcm, _ = build_pcm(graph, config.pcm)
        elif pcm.num_loops != len(candidates):
            raise ValueError(f"PCM holds {pcm.num_loops} loops, the graph {len(candidates)}")
        pcm_solution = pcm.solve()
        kept = candidates[pcm_solution.accepted]
        times["pcm"] = time.perf_counter() - tic
    if method in ("gnc", "pcm+gnc") and len(kept):
        tic = time.perf_counter()
        R, t, w = optimize_gnc(graph, odometry, kept, R0, t0, config)
        weights = np.full(len(candidates), np.nan)
        weights[np.searchsorted(candidates, kept)] = w
        kept = kept[w > 0.5]
        R0, t0 = R, t  # the final solve starts from the GNC estimate
        times["gnc"] = time.perf_counter() - tic
        if method == "pcm+gnc" and config.cluster_check and len(kept):
            tic = time.perf_counter()
            pool = candidates[pcm_solution.accepted] if pcm_solution is not None else candidates
            kept, R0, t0 = prune_clusters(graph, odometry, candidates, pool, kept, R0, t0, config)
            times["cluster_check"] = time.perf_counter() - tic
    R, t = R0, t0
    if optimize:
        tic = time.perf_counter()
        R, t = optimize_lm(graph, np.concatenate([odometry, kept]), R0, t0, config.prior_sigma)
        times["optimize"] = time.perf_counter() - tic
    accepted = np.sort(kept)
    rejected = np.setdiff1d(candidates, accepted)
    return RobustPgoResult(
        method, R, t, odometry, candidates, accepted, rejected, weights, pcm_solution, times
    )


def inlier_graph(graph: PoseGraph, result: RobustPgoResult) -> PoseGraph:
    """The graph restricted to odometry and accepted loop closures, with the robust estimate."""
    mask = np.zeros(graph.num_edges, dtype=bool)
    mask[result.odometry] = True
    mask[result.accepted] = True
    return graph.with_edges(mask).with_estimate(result.rotations, result.translations)


def certify_inliers(graph: PoseGraph, result: RobustPgoResult) -> PgoResult:
    """Solve the accepted graph with SE-Sync: a globally optimal estimate of the inlier graph with
    its certificate (or the statement that it could not be certified)."""
    from chimera.pgo.solve import solve

    return solve(inlier_graph(graph, result), solver="sesync")


def loop_report(graph: PoseGraph, result: RobustPgoResult) -> dict[str, Any]:
    """The loop-closure decision as JSON-ready report fields."""
    report: dict[str, Any] = {
        "robust": result.method,
        "loop_candidates": len(result.candidates),
        "loop_closures": result.pairs(graph, result.accepted),
        "rejected": result.pairs(graph, result.rejected),
        "inlier_fraction": result.inlier_fraction,
        "robust_times_s": dict(result.times),
    }
    if result.pcm is not None:
        report["pcm_clique_optimal"] = result.pcm.optimal
    return report
