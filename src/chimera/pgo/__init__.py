"""Pose-graph optimization: certifiably correct SE-Sync, GTSAM baselines, one objective for all.

``solve(graph, solver="sesync")`` returns a :class:`PgoResult` whose ``objective`` is the SE-Sync
objective F of the estimate, with its global-optimality certificate; ``sesync_objective`` scores
and ``certify`` checks any estimate on the same scale. ``robust_pgo`` first rejects outlier loop
closures (PCM, GNC or both) and ``certify_inliers`` certifies the accepted graph.

Public names load on first use, so ``chimera.pgo.config`` (and ``--help``) imports neither
GTSAM nor numba.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from chimera.core.lazy import lazy_exports

if TYPE_CHECKING:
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

_EXPORTS = {
    "PcmConfig": "chimera.pgo.config",
    "RobustPgoConfig": "chimera.pgo.config",
    "edge_residuals": "chimera.pgo.objective",
    "sesync_objective": "chimera.pgo.objective",
    "Pcm": "chimera.pgo.pcm",
    "PcmSolution": "chimera.pgo.pcm",
    "ROBUST_METHODS": "chimera.pgo.robust",
    "RobustPgoResult": "chimera.pgo.robust",
    "certify_inliers": "chimera.pgo.robust",
    "classify_edges": "chimera.pgo.robust",
    "inlier_graph": "chimera.pgo.robust",
    "robust_pgo": "chimera.pgo.robust",
    "SESyncOptions": "chimera.pgo.sesync",
    "SESyncProblem": "chimera.pgo.sesync",
    "INITS": "chimera.pgo.solve",
    "OptimalityBound": "chimera.pgo.solve",
    "PgoResult": "chimera.pgo.solve",
    "SOLVERS": "chimera.pgo.solve",
    "certify": "chimera.pgo.solve",
    "solve": "chimera.pgo.solve",
}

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


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
