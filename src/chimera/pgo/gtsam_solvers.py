"""GTSAM's local solvers (Levenberg-Marquardt, Gauss-Newton) on the same pose graph: the baselines.

The noise model is, by default, SE-Sync's isotropic equivalent of each edge (rotation precision
2 kappa, translation precision tau: to second order ||R - I||_F^2 = 2 ||log R||^2), so GTSAM
minimises the same objective and its estimates compare with SE-Sync's on one scale. ``noise="full"``
uses the file's full information instead (a different problem: its optimum is not SE-Sync's).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chimera.core.pose_graph import PoseGraph
from chimera.errors import SolverError

PRIOR_SIGMA = 1e-6  # gauge: pin the first pose at its initial value


@dataclass
class GtsamOutput:
    rotations: np.ndarray
    translations: np.ndarray
    iterations: int


def _noise_models(graph: PoseGraph, noise: str) -> list:
    import gtsam

    d = graph.dim
    kappa, tau = graph.kappa(), graph.tau()
    models = []
    if noise == "isotropic":
        for k, t in zip(kappa, tau, strict=True):
            rot = [1.0 / np.sqrt(2.0 * k)] * (1 if d == 2 else 3)
            trans = [1.0 / np.sqrt(t)] * d
            # GTSAM's tangent order: Pose2 (x, y, theta), Pose3 (rotation, translation)
            sig = trans + rot if d == 2 else rot + trans
            models.append(gtsam.noiseModel.Diagonal.Sigmas(np.array(sig)))
    elif noise == "full":
        order = np.arange(3) if d == 2 else np.r_[3:6, 0:3]
        for info in graph.information:
            models.append(gtsam.noiseModel.Gaussian.Information(info[np.ix_(order, order)]))
    else:
        raise ValueError(f"unknown noise model {noise!r}: use 'isotropic' or 'full'")
    return models


def _pose(gtsam, d: int, R: np.ndarray, t: np.ndarray):
    if d == 2:
        return gtsam.Pose2(float(t[0]), float(t[1]), float(np.arctan2(R[1, 0], R[0, 0])))
    return gtsam.Pose3(gtsam.Rot3(R), np.asarray(t, dtype=float))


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

    d = graph.dim
    ei, ej = graph.edge_index()
    fg = gtsam.NonlinearFactorGraph()
    between = gtsam.BetweenFactorPose2 if d == 2 else gtsam.BetweenFactorPose3
    prior = gtsam.PriorFactorPose2 if d == 2 else gtsam.PriorFactorPose3
    for e, model in enumerate(_noise_models(graph, noise)):
        meas = _pose(gtsam, d, graph.edge_R[e], graph.edge_t[e])
        fg.add(between(int(ei[e]), int(ej[e]), meas, model))
    values = gtsam.Values()
    for i in range(graph.num_poses):
        values.insert(i, _pose(gtsam, d, rotations[i], translations[i]))
    fg.add(
        prior(
            0,
            _pose(gtsam, d, rotations[0], translations[0]),
            gtsam.noiseModel.Isotropic.Sigma(3 if d == 2 else 6, PRIOR_SIGMA),
        )
    )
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
    if d == 2:
        xyt = gtsam.utilities.extractPose2(result)
        R = np.stack(
            [np.cos(xyt[:, 2]), -np.sin(xyt[:, 2]), np.sin(xyt[:, 2]), np.cos(xyt[:, 2])], 1
        )
        return GtsamOutput(R.reshape(-1, 2, 2), xyt[:, :2].copy(), int(optimizer.iterations()))
    flat = gtsam.utilities.extractPose3(result)  # rows: R (row-major, 9) then t (3)
    return GtsamOutput(
        flat[:, :9].reshape(-1, 3, 3), flat[:, 9:].copy(), int(optimizer.iterations())
    )
