"""Robust rotation averaging: GNC around a weighted chordal least-squares solver.

The chordal problem min sum_e w_e ||R_j - R_i R_ij||_F^2 is linear in the rotation entries once the
orthogonality constraint is dropped; solving it with one rotation anchored and projecting each block
back to SO(3) is the standard non-minimal solver (chordal initialization) that GNC needs.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from chimera.core.geometry import project_to_so
from chimera.gnc.core import GncResult, gnc


def chordal_bound(angle_rad: float) -> float:
    """Chordal distance ||R_a - R_b||_F of two rotations that differ by ``angle_rad``."""
    return float(2.0 * np.sqrt(2.0) * np.sin(angle_rad / 2.0))


def average_rotations(rotations: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Weighted chordal mean of (k, 3, 3) rotations of the same quantity."""
    R = np.asarray(rotations, dtype=float)
    w = np.ones(len(R)) if weights is None else np.asarray(weights, dtype=float)
    return project_to_so(np.einsum("k,kij->ij", w, R))


def chordal_rotation_averaging(
    num_nodes: int,
    edges: np.ndarray,
    relative: np.ndarray,
    weights: np.ndarray | None = None,
    anchor: int = 0,
) -> np.ndarray:
    """Absolute rotations (n, 3, 3) with ``R[anchor] = I`` from relative ``R_ij`` (R_j = R_i R_ij).

    A tiny ridge keeps the system solvable when zero weights disconnect the graph; the rotations
    of a disconnected part are then meaningless, as they are unobservable.
    """
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    Rij = np.asarray(relative, dtype=float).reshape(-1, 3, 3)
    m, n = len(edges), int(num_nodes)
    w = np.ones(m) if weights is None else np.asarray(weights, dtype=float)
    # Each row r of R satisfies x_j = R_ij^T x_i (x = row r as a column); the same 3n system holds
    # for the three rows, so the normal matrix is factored once.
    i, j = edges[:, 0], edges[:, 1]
    eye = np.broadcast_to(np.eye(3), (m, 3, 3))
    r_idx = (3 * np.arange(m))[:, None, None] + np.arange(3)[None, :, None]
    r_idx = np.broadcast_to(r_idx, (m, 3, 3))
    rows, cols, vals = [], [], []
    for node, B in ((j, eye), (i, -np.swapaxes(Rij, 1, 2))):
        c_idx = (3 * node)[:, None, None] + np.arange(3)[None, None, :]
        rows.append(r_idx.ravel())
        cols.append(np.broadcast_to(c_idx, (m, 3, 3)).ravel())
        vals.append((np.sqrt(w)[:, None, None] * B).ravel())
    A = sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(3 * m, 3 * n)
    )
    free = np.ones(3 * n, dtype=bool)
    free[3 * anchor : 3 * anchor + 3] = False
    Af, Aa = A[:, free], A[:, ~free]
    H = (Af.T @ Af).tocsc() + 1e-10 * sp.identity(int(free.sum()), format="csc")
    lu = spla.splu(H)
    X = np.zeros((3 * n, 3))  # column r = row r of every rotation, stacked
    X[~free] = np.eye(3)
    X[free] = lu.solve(np.asarray(-(Af.T @ (Aa @ np.eye(3)))))
    R = X.reshape(n, 3, 3).transpose(0, 2, 1)  # X[3k + c, r] = R_k[r, c]
    return project_to_so(R)


def chordal_residuals(rotations: np.ndarray, edges: np.ndarray, relative: np.ndarray) -> np.ndarray:
    """||R_j - R_i R_ij||_F per edge."""
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    pred = rotations[edges[:, 0]] @ relative
    return np.linalg.norm(rotations[edges[:, 1]] - pred, axis=(1, 2))


def robust_rotation_averaging(
    num_nodes: int,
    edges: np.ndarray,
    relative: np.ndarray,
    noise_bound_rad: float,
    *,
    loss: str = "tls",
    known_inliers: np.ndarray | None = None,
    anchor: int = 0,
) -> GncResult[np.ndarray]:
    """GNC rotation averaging: edges whose rotation error exceeds ``noise_bound_rad`` are rejected.

    Returns a GncResult whose ``estimate`` is the (n, 3, 3) rotations and ``inliers`` the edge mask.
    """
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    relative = np.asarray(relative, dtype=float).reshape(-1, 3, 3)
    return gnc(
        lambda w: chordal_rotation_averaging(num_nodes, edges, relative, w, anchor),
        lambda R: chordal_residuals(R, edges, relative),
        len(edges),
        chordal_bound(noise_bound_rad),
        loss=loss,
        known_inliers=known_inliers,
    )
