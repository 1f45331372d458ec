"""GTSAM's local solvers (Levenberg-Marquardt, Gauss-Newton) on the same pose graph: the baselines.

The noise model is, by default, SE-Sync's isotropic equivalent of each edge (rotation precision
2 kappa, translation precision tau: to second order ||R - I||_F^2 = 2 ||log R||^2), so GTSAM
minimises the same objective and its estimates compare with SE-Sync's on one scale. ``noise="full"``
uses the file's full information instead (a different problem: its optimum is not SE-Sync's).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from chimera.core.pose_graph import PoseGraph, swap_tangent
from chimera.errors import SolverError

PRIOR_SIGMA = 1e-6  # gauge: pin the first pose at its initial value


@dataclass
class GtsamOutput:
    rotations: np.ndarray
    translations: np.ndarray
    iterations: int


def _noise_models(graph: PoseGraph, noise: str) -> list[Any]:
    import gtsam

    from chimera.core.gtsam_graph import information_noise

    d = graph.dim
    if noise == "isotropic":
        # precision tau per translation axis, 2 kappa per rotation axis (g2o order [t, r])
        r = 1 if d == 2 else 3
        info = [
            np.diag(np.r_[np.full(d, t), np.full(r, 2.0 * k)])
            for k, t in zip(graph.kappa(), graph.tau(), strict=True)
        ]
        return [gtsam.noiseModel.Diagonal.Precisions(np.diag(swap_tangent(m))) for m in info]
    if noise == "full":
        return [information_noise(info) for info in graph.information]
    raise ValueError(f"unknown noise model {noise!r}: use 'isotropic' or 'full'")


def solve_gtsam(
    graph: PoseGraph,
    rotations: np.ndarray,
    translations: np.ndarray,
    method: str = "lm",
    noise: str = "isotropic",
    max_iterations: int = 100,
    relative_tol: float = 1e-6,
) -> GtsamOutput:
    """Optimise the pose graph locally from the given initial estimate."""
    import gtsam

    from chimera.core.gtsam_graph import build_factor_graph, values_to_arrays

    models = _noise_models(graph, noise)
    edges = np.arange(graph.num_edges)
    fg, values, _ = build_factor_graph(graph, edges, rotations, translations, PRIOR_SIGMA, models)
    params: Any
    make: Any
    if method == "lm":
        params = gtsam.LevenbergMarquardtParams()
        make = gtsam.LevenbergMarquardtOptimizer
    elif method == "gn":
        params = gtsam.GaussNewtonParams()
        make = gtsam.GaussNewtonOptimizer
    else:
        raise ValueError(f"unknown GTSAM method {method!r}: use 'lm' or 'gn'")
    params.setMaxIterations(max_iterations)
    params.setRelativeErrorTol(relative_tol)
    try:
        optimizer = make(fg, values, params)
        result = optimizer.optimize()
    except RuntimeError as e:
        raise SolverError(
            f"GTSAM {method.upper()} failed: {str(e).strip().splitlines()[0]}"
        ) from None
    R, t = values_to_arrays(graph, result)
    return GtsamOutput(R, t, int(optimizer.iterations()))
