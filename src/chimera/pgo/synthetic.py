"""Synthetic pose graphs with known ground truth, shaped like the SE-Sync benchmarks.

3D: a sphere traced ring by ring (like sphere2500); 2D: a lawnmower grid (like manhattan). Each
pose has an odometry edge to the next and a loop closure to the pose one ring (row) back, so the
graph has ~2 edges per pose whatever its size: used by the tests (noise-free graphs have F* = 0)
and by the 10k -> 100k scaling benchmark.
"""

from __future__ import annotations

import numpy as np

from chimera.core.geometry import so3_exp
from chimera.core.pose_graph import PoseGraph


def _rot2(theta: np.ndarray) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def _ground_truth(n: int, dim: int, ring: int) -> tuple[np.ndarray, np.ndarray]:
    k = np.arange(n)
    a, b = k // ring, k % ring
    if dim == 3:
        rings = int(np.ceil(n / ring))
        phi = np.pi * (a + 0.5) / rings
        theta = 2.0 * np.pi * b / ring
        radius = ring / (2.0 * np.pi)
        t = radius * np.stack(
            [np.sin(phi) * np.cos(theta), np.sin(phi) * np.sin(theta), np.cos(phi)], 1
        )
        R = so3_exp(np.stack([np.zeros(n), np.zeros(n), theta], 1)) @ so3_exp(
            np.stack([np.zeros(n), phi, np.zeros(n)], 1)
        )
        return R, t
    x = np.where(a % 2 == 0, b, ring - 1 - b).astype(float)
    heading = np.where(a % 2 == 0, 0.0, np.pi)
    return _rot2(heading), np.stack([x, a.astype(float)], 1)


def synthetic_pose_graph(
    n: int,
    dim: int = 3,
    ring: int | None = None,
    rot_sigma: float = 0.01,
    trans_sigma: float = 0.05,
    seed: int = 0,
) -> tuple[PoseGraph, np.ndarray, np.ndarray]:
    """A pose graph with ``n`` poses, its ground truth (R, t), and the file-like odometry estimate.

    Measurements are the true relative poses perturbed by isotropic Gaussian noise of the given
    sigmas (radians, metres); sigma 0 gives a noise-free graph whose SE-Sync optimum is 0.
    """
    rng = np.random.default_rng(seed)
    ring = ring or max(4, round(np.sqrt(n)))
    R, t = _ground_truth(n, dim, ring)
    odo = np.arange(n - 1)
    loop = np.arange(ring, n)
    ei = np.concatenate([odo, loop - ring])
    ej = np.concatenate([odo + 1, loop])
    m = len(ei)
    R_rel = np.swapaxes(R[ei], 1, 2) @ R[ej]
    t_rel = np.einsum("eba,eb->ea", R[ei], t[ej] - t[ei])
    if dim == 3:
        R_rel = R_rel @ so3_exp(rot_sigma * rng.standard_normal((m, 3)))
    else:
        R_rel = R_rel @ _rot2(rot_sigma * rng.standard_normal(m))
    t_rel = t_rel + trans_sigma * rng.standard_normal((m, dim))
    k_rot = 1 if dim == 2 else 3
    prec_t = 1.0 / max(trans_sigma, 1e-3) ** 2
    prec_r = 1.0 / max(rot_sigma, 1e-3) ** 2
    info = np.diag([prec_t] * dim + [prec_r] * k_rot)
    graph = PoseGraph(
        dim=dim,
        vertex_ids=np.arange(n, dtype=np.int64),
        rotations=R.copy(),
        translations=t.copy(),
        edge_i=ei.astype(np.int64),
        edge_j=ej.astype(np.int64),
        edge_R=R_rel,
        edge_t=t_rel,
        information=np.broadcast_to(info, (m, dim + k_rot, dim + k_rot)).copy(),
    )
    # the vertices hold dead reckoning along the odometry chain, as a SLAM front end would
    R0, t0 = np.empty_like(R), np.empty_like(t)
    R0[0], t0[0] = R[0], t[0]
    for k in range(n - 1):
        R0[k + 1] = R0[k] @ R_rel[k]
        t0[k + 1] = t0[k] + R0[k] @ t_rel[k]
    return graph.with_estimate(R0, t0), R, t
