"""The one GTSAM factor graph of a :class:`PoseGraph`, shared by every GTSAM-based solver.

Convention: GTSAM keys are the graph's vertex ids; the gauge is a tight prior on the first vertex
at its initial estimate, and a loose one (sigma ``LOOSE_PRIOR_SIGMA``) on the first vertex of every
further run of consecutive ids (another robot), which keeps the problem solvable when no loop
joins that robot and changes nothing measurable when one does. Priors come first in the factor
graph, then the edges in the order given, so callers can name factors by position (GNC's known
inliers). Importing this module imports GTSAM: stages import it lazily.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gtsam
import numpy as np

from chimera.core.pose_graph import PoseGraph, swap_tangent

LOOSE_PRIOR_SIGMA = 1e3


def gtsam_pose(R: np.ndarray, t: np.ndarray) -> Any:
    """A GTSAM Pose2 or Pose3 from a (d, d) rotation and a (d,) translation."""
    if len(t) == 2:
        return gtsam.Pose2(float(t[0]), float(t[1]), float(np.arctan2(R[1, 0], R[0, 0])))
    return gtsam.Pose3(gtsam.Rot3(R), np.asarray(t, dtype=float))


def information_noise(information: np.ndarray) -> Any:
    """GTSAM noise model of a g2o-order information matrix (symmetrized)."""
    info = swap_tangent(information)
    return gtsam.noiseModel.Gaussian.Information(0.5 * (info + info.T))


def build_factor_graph(
    graph: PoseGraph,
    edges: np.ndarray,
    rotations: np.ndarray,
    translations: np.ndarray,
    prior_sigma: float,
    noise_models: Sequence[Any] | None = None,
) -> tuple[Any, Any, int]:
    """(NonlinearFactorGraph, initial Values, number of priors) for ``edges`` of ``graph`` at the
    estimate (rotations, translations). ``noise_models`` (one per edge in ``edges``) defaults to
    each edge's full information."""
    d = graph.dim
    prior = gtsam.PriorFactorPose2 if d == 2 else gtsam.PriorFactorPose3
    between = gtsam.BetweenFactorPose2 if d == 2 else gtsam.BetweenFactorPose3
    keys = [int(v) for v in graph.vertex_ids]
    values = gtsam.Values()
    for key, R, t in zip(keys, rotations, translations, strict=True):
        values.insert(key, gtsam_pose(R, t))
    fg = gtsam.NonlinearFactorGraph()
    ids = graph.vertex_ids
    starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1] + 1])
    k = 3 if d == 2 else 6
    for n in starts:
        sigma = prior_sigma if n == 0 else LOOSE_PRIOR_SIGMA
        pose = gtsam_pose(rotations[n], translations[n])
        fg.add(prior(keys[n], pose, gtsam.noiseModel.Isotropic.Sigma(k, sigma)))
    edges = np.asarray(edges, dtype=np.int64)
    if noise_models is None:
        noise_models = [information_noise(graph.information[e]) for e in edges]
    for e, noise in zip(edges, noise_models, strict=True):
        meas = gtsam_pose(graph.edge_R[e], graph.edge_t[e])
        fg.add(between(int(graph.edge_i[e]), int(graph.edge_j[e]), meas, noise))
    return fg, values, len(starts)


def values_to_arrays(graph: PoseGraph, values: Any) -> tuple[np.ndarray, np.ndarray]:
    """(n, d, d) rotations and (n, d) translations of the graph's vertices, in vertex order."""
    d = graph.dim
    R = np.empty((graph.num_poses, d, d))
    t = np.empty((graph.num_poses, d))
    at = values.atPose2 if d == 2 else values.atPose3
    for n, v in enumerate(graph.vertex_ids):
        p = at(int(v))
        R[n] = p.rotation().matrix()
        t[n] = [p.x(), p.y()] if d == 2 else p.translation()
    return R, t
