"""Pose-graph optimization: certifiably correct SE-Sync, GTSAM baselines, one objective for all.

``solve(graph, solver="sesync")`` returns a :class:`PgoResult` whose ``objective`` is the SE-Sync
objective F of the estimate, with its global-optimality certificate; ``sesync_objective`` scores
and ``certify`` checks any estimate on the same scale. ``robust_pgo`` first rejects outlier loop
closures (PCM, GNC or both) and ``certify_inliers`` certifies the accepted graph.
"""

from chimera.pgo.config import PcmConfig, RobustPgoConfig
from chimera.pgo.objective import edge_residuals, sesync_objective
from chimera.pgo.pcm import Pcm, PcmSolution
from chimera.pgo.robust import (
    ROBUST_METHODS,
    RobustPgoResult,
    certify_inliers,
    classify_edges,
    inlier_graph,
    robust_pgo,
)
from chimera.pgo.sesync import SESyncOptions, SESyncProblem
from chimera.pgo.solve import INITS, SOLVERS, OptimalityBound, PgoResult, certify, solve

__all__ = [
    "INITS",
    "ROBUST_METHODS",
    "SOLVERS",
    "OptimalityBound",
    "Pcm",
    "PcmConfig",
    "PcmSolution",
    "PgoResult",
    "RobustPgoConfig",
    "RobustPgoResult",
    "SESyncOptions",
    "SESyncProblem",
    "certify",
    "certify_inliers",
    "classify_edges",
    "edge_residuals",
    "inlier_graph",
    "robust_pgo",
    "sesync_objective",
    "solve",
]
