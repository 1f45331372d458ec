"""Synthetic pose graphs with known ground truth, for the tests and benchmarks.

- :func:`synthetic_pose_graph`, shaped like the SE-Sync benchmarks. 3D: a sphere traced ring by
  ring (like sphere2500); 2D: a lawnmower grid (like manhattan). Each pose has an odometry edge to
  the next and a loop closure to the pose one ring (row) back, so the graph has ~2 edges per pose
  whatever its size (noise-free graphs have F* = 0; the 10k -> 100k scaling benchmark).
- :func:`make_outlier_graph`, for robust PGO: a helix tour with loop closures of which a known
  fraction are outliers, of two kinds. *Random*: each outlier relates a random pair of poses by a
  random relative pose. *Clustered* (the hard case, perceptual aliasing): a cluster applies one
  wrong world transform W to a neighbourhood, ``Z_ij = T_i^-1 W T_j`` for pairs (i, j) near a
  random (i0, j0), so the members of a cluster are mutually consistent and only their
  inconsistency with the true loops and the odometry gives them away.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from chimera.core.geometry import so2_rotation, so3_exp
from chimera.core.pose_graph import PoseGraph


def _relative(
    Ri: np.ndarray, ti: np.ndarray, Rj: np.ndarray, tj: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Relative poses T_i^-1 T_j of batches of poses."""
    RiT = np.swapaxes(Ri, -1, -2)
    return RiT @ Rj, np.einsum("nij,nj->ni", RiT, tj - ti)


def _dead_reckoning(
    R_first: np.ndarray, t_first: np.ndarray, R_rel: np.ndarray, t_rel: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Odometry composed along the chain from the first pose, as a SLAM front end would."""
    n = len(R_rel) + 1
    R = np.empty((n, *R_first.shape))
    t = np.empty((n, *t_first.shape))
    R[0], t[0] = R_first, t_first
    for k in range(n - 1):
        R[k + 1] = R[k] @ R_rel[k]
        t[k + 1] = t[k] + R[k] @ t_rel[k]
    return R, t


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
    return so2_rotation(heading), np.stack([x, a.astype(float)], 1)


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
    R_rel, t_rel = _relative(R[ei], t[ei], R[ej], t[ej])
    if dim == 3:
        R_rel = R_rel @ so3_exp(rot_sigma * rng.standard_normal((m, 3)))
    else:
        R_rel = R_rel @ so2_rotation(rot_sigma * rng.standard_normal(m))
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
    R0, t0 = _dead_reckoning(R[0], t[0], R_rel[: n - 1], t_rel[: n - 1])
    return graph.with_estimate(R0, t0), R, t


@dataclass
class OutlierGraph:
    """A graph, its ground truth and which loop candidates are true (edge-indexed masks)."""

    graph: PoseGraph
    gt_rotations: np.ndarray
    gt_translations: np.ndarray
    is_odometry: np.ndarray
    is_inlier_loop: np.ndarray
    is_outlier_loop: np.ndarray


def _random_rotations(dim: int, n: int, rng: np.random.Generator, max_angle: float) -> np.ndarray:
    if dim == 2:
        return so2_rotation(rng.uniform(-max_angle, max_angle, n))
    axis = Rotation.random(n, random_state=rng).as_rotvec()
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return so3_exp(axis * rng.uniform(0, max_angle, n)[:, None])


def helix_trajectory(
    num_poses: int, rng: np.random.Generator, step: float = 0.5, radius: float = 10.0
) -> tuple[np.ndarray, np.ndarray]:
    """A 3D tour that revisits places: laps around a wobbling circle with varying height, heading
    along the path, small roll. Returns (R (n,3,3), t (n,3))."""
    s = np.arange(num_poses) * step / radius
    lap = s / (2 * np.pi)
    r = radius + 1.0 * np.sin(0.7 * lap)
    pos = np.column_stack([r * np.cos(s), r * np.sin(s), 2.0 * np.sin(0.5 * s + 0.3 * lap)])
    tangent = np.gradient(pos, axis=0)
    yaw = np.arctan2(tangent[:, 1], tangent[:, 0])
    pitch = -np.arctan2(tangent[:, 2], np.linalg.norm(tangent[:, :2], axis=1))
    roll = 0.05 * np.sin(0.1 * np.arange(num_poses)) + rng.normal(0, 0.01, num_poses)
    R = Rotation.from_euler("ZYX", np.column_stack([yaw, pitch, roll])).as_matrix()
    return R, pos


def _perturb(
    R: np.ndarray, t: np.ndarray, sigma_t: float, sigma_r: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Right-multiply each pose by a random (Gaussian, tangent-space) perturbation."""
    n, d = t.shape
    if d == 2:
        dR = so2_rotation(rng.normal(0, sigma_r, n))
    else:
        dR = so3_exp(rng.normal(0, sigma_r, (n, 3)))
    dt = rng.normal(0, sigma_t, (n, d))
    return R @ dR, t + np.einsum("nij,nj->ni", R, dt)


def _information(dim: int, sigma_t: float, sigma_r: float, m: int) -> np.ndarray:
    k = 3 if dim == 2 else 6
    diag = np.r_[np.full(dim, sigma_t**-2), np.full(k - dim, sigma_r**-2)]
    return np.broadcast_to(np.diag(diag), (m, k, k)).copy()


def revisit_pairs(
    t: np.ndarray, radius: float, min_separation: int, rng: np.random.Generator, count: int
) -> np.ndarray:
    """``count`` random pose pairs (i < j) closer than ``radius`` and ``min_separation`` apart."""
    pairs = np.array(sorted(cKDTree(t).query_pairs(radius)), dtype=np.int64).reshape(-1, 2)
    pairs = pairs[pairs[:, 1] - pairs[:, 0] >= min_separation]
    if len(pairs) < count:
        raise ValueError(f"only {len(pairs)} revisit pairs available, {count} requested")
    return pairs[np.sort(rng.choice(len(pairs), count, replace=False))]


def outlier_loops(
    gt_R: np.ndarray,
    gt_t: np.ndarray,
    count: int,
    rng: np.random.Generator,
    clustered: bool,
    cluster_size: tuple[int, int] = (5, 15),
    spread: int = 25,
    min_separation: int = 50,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pairs (count, 2), R (count, d, d), t (count, d)) of wrong loop closures (noise-free)."""
    n, d = gt_t.shape
    extent = float(np.ptp(gt_t, axis=0).max())
    pairs: list[tuple[int, int]] = []
    Rs: list[np.ndarray] = []
    ts: list[np.ndarray] = []
    while len(pairs) < count:
        if clustered:
            size = min(int(rng.integers(cluster_size[0], cluster_size[1] + 1)), count - len(pairs))
            i0 = int(rng.integers(spread, n - spread))
            j0 = int(rng.integers(spread, n - spread))
            if abs(i0 - j0) < min_separation + 2 * spread:
                continue
            # a wrong alignment of the j-neighbourhood onto the i-neighbourhood
            WR = _random_rotations(d, 1, rng, np.pi)[0]
            centre = gt_t[j0]
            Wt = gt_t[i0] + rng.normal(0, 2.0, d) - WR @ centre
            ii = np.clip(i0 + rng.integers(-spread, spread + 1, size), 0, n - 1)
            jj = np.clip(j0 + rng.integers(-spread, spread + 1, size), 0, n - 1)
            Rj = WR @ gt_R[jj]
            tj = gt_t[jj] @ WR.T + Wt
            Rz, tz = _relative(gt_R[ii], gt_t[ii], Rj, tj)
        else:
            size = count - len(pairs)
            ii = rng.integers(0, n, size)
            jj = rng.integers(0, n, size)
            keep = np.abs(ii - jj) >= min_separation
            ii, jj = ii[keep], jj[keep]
            Rz = _random_rotations(d, len(ii), rng, np.pi)
            tz = rng.uniform(-0.1 * extent, 0.1 * extent, (len(ii), d))
        for a, b, R, t in zip(ii, jj, Rz, tz, strict=True):
            if a != b:
                pairs.append((int(a), int(b)))
                Rs.append(R)
                ts.append(t)
    return (
        np.array(pairs[:count], dtype=np.int64).reshape(-1, 2),
        np.array(Rs[:count]).reshape(-1, d, d),
        np.array(ts[:count]).reshape(-1, d),
    )


def make_outlier_graph(
    num_poses: int = 2000,
    num_loops: int = 200,
    outlier_fraction: float = 0.5,
    clustered: bool = True,
    seed: int = 0,
    odom_sigma: tuple[float, float] = (0.05, 0.005),
    loop_sigma: tuple[float, float] = (0.1, 0.01),
) -> OutlierGraph:
    """A 3D helix tour with noisy odometry and ``num_loops`` candidates, a fraction of them
    outliers (random or clustered). Vertices hold dead reckoning; sigmas are (m, rad)."""
    rng = np.random.default_rng(seed)
    gt_R, gt_t = helix_trajectory(num_poses, rng)
    n_out = round(outlier_fraction * num_loops)
    n_in = num_loops - n_out
    inl = revisit_pairs(gt_t, 2.0, 50, rng, n_in)
    Rin, tin = _relative(gt_R[inl[:, 0]], gt_t[inl[:, 0]], gt_R[inl[:, 1]], gt_t[inl[:, 1]])
    out, Rout, tout = outlier_loops(gt_R, gt_t, n_out, rng, clustered)
    return assemble_graph(gt_R, gt_t, inl, Rin, tin, out, Rout, tout, odom_sigma, loop_sigma, rng)


def assemble_graph(
    gt_R: np.ndarray,
    gt_t: np.ndarray,
    inlier_pairs: np.ndarray,
    inlier_R: np.ndarray,
    inlier_t: np.ndarray,
    outlier_pairs: np.ndarray,
    outlier_R: np.ndarray,
    outlier_t: np.ndarray,
    odom_sigma: tuple[float, float],
    loop_sigma: tuple[float, float],
    rng: np.random.Generator,
    odom_information: np.ndarray | None = None,
    loop_information: np.ndarray | None = None,
) -> OutlierGraph:
    """Noisy odometry from ground truth plus noisy inlier and outlier loops, shuffled together.

    ``*_information`` overrides the information derived from the sigmas (the noise added is always
    drawn from the sigmas)."""
    n, d = gt_t.shape
    Ro, to = _relative(gt_R[:-1], gt_t[:-1], gt_R[1:], gt_t[1:])
    Ro, to = _perturb(Ro, to, *odom_sigma, rng)
    loops_p = np.concatenate([inlier_pairs, outlier_pairs]).reshape(-1, 2)
    loops_R = np.concatenate([inlier_R, outlier_R]).reshape(-1, d, d)
    loops_t = np.concatenate([inlier_t, outlier_t]).reshape(-1, d)
    loops_R, loops_t = _perturb(loops_R, loops_t, *loop_sigma, rng)
    is_out = np.r_[np.zeros(len(inlier_pairs), bool), np.ones(len(outlier_pairs), bool)]
    order = rng.permutation(len(loops_p))
    loops_p, loops_R, loops_t, is_out = (
        loops_p[order],
        loops_R[order],
        loops_t[order],
        is_out[order],
    )
    m = len(loops_p)
    info_o = _information(d, *odom_sigma, n - 1) if odom_information is None else odom_information
    info_l = _information(d, *loop_sigma, m) if loop_information is None else loop_information
    R, t = _dead_reckoning(gt_R[0], gt_t[0], Ro, to)
    graph = PoseGraph(
        dim=d,
        vertex_ids=np.arange(n, dtype=np.int64),
        rotations=R,
        translations=t,
        edge_i=np.r_[np.arange(n - 1), loops_p[:, 0]].astype(np.int64),
        edge_j=np.r_[np.arange(1, n), loops_p[:, 1]].astype(np.int64),
        edge_R=np.concatenate([Ro, loops_R]),
        edge_t=np.concatenate([to, loops_t]),
        information=np.concatenate([info_o, info_l]),
    )
    is_odom = np.r_[np.ones(n - 1, bool), np.zeros(m, bool)]
    is_out_all = np.r_[np.zeros(n - 1, bool), is_out]
    return OutlierGraph(graph, gt_R, gt_t, is_odom, ~is_odom & ~is_out_all, is_out_all)
