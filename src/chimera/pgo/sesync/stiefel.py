"""The product of Stiefel manifolds St(d, r)^n, stored as (n, d, r) arrays with orthonormal rows.

The two operations of every inner (tCG) iteration, the tangent projection and the block-diagonal
product, are numba loops (4x faster than stacked numpy matmuls on these tiny d x r blocks); the
rest is batched numpy, once per outer iteration.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from chimera.core.geometry import project_to_so, so2_rotation


def sym_blocks(A: np.ndarray) -> np.ndarray:
    """Symmetric part of each (d, d) block."""
    return 0.5 * (A + np.swapaxes(A, 1, 2))


def block_gram(Z: np.ndarray, V: np.ndarray) -> np.ndarray:
    """Z_i V_i^T for every block: (n, d, d)."""
    return Z @ np.swapaxes(V, 1, 2)


# eager signatures: compiled (or loaded from numba's cache) at import, not inside a timed solve
_SIG = "f8[:, :, ::1](f8[:, :, ::1], f8[:, :, ::1])"


def project(V: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """Orthogonal projection of an ambient (n, d, r) array onto the tangent space at V:
    Z_i - sym(Z_i V_i^T) V_i."""
    return _project(np.ascontiguousarray(V), np.ascontiguousarray(Z))


def block_apply(A: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """A_i Z_i for (n, d, d) blocks A and (n, d, r) blocks Z."""
    return _block_apply(np.ascontiguousarray(A), np.ascontiguousarray(Z))


@njit(_SIG, cache=True)
def _project(V: np.ndarray, Z: np.ndarray) -> np.ndarray:
    n, d, r = Z.shape
    out = np.empty_like(Z)
    G = np.empty((d, d))
    for i in range(n):
        for a in range(d):
            for b in range(d):
                acc = 0.0
                for k in range(r):
                    acc += Z[i, a, k] * V[i, b, k]
                G[a, b] = acc
        for a in range(d):
            for k in range(r):
                acc = Z[i, a, k]
                for b in range(d):
                    acc -= 0.5 * (G[a, b] + G[b, a]) * V[i, b, k]
                out[i, a, k] = acc
    return out


@njit(_SIG, cache=True)
def _block_apply(A: np.ndarray, Z: np.ndarray) -> np.ndarray:
    n, d, r = Z.shape
    out = np.zeros_like(Z)
    for i in range(n):
        for a in range(d):
            for b in range(d):
                w = A[i, a, b]
                for k in range(r):
                    out[i, a, k] += w * Z[i, b, k]
    return out


def retract(V: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """Polar retraction: the nearest point of St(d, r)^n to V + Z."""
    M = V + Z
    w, U = np.linalg.eigh(block_gram(M, M))
    inv_sqrt = (U / np.sqrt(w)[:, None, :]) @ np.swapaxes(U, 1, 2)
    return inv_sqrt @ M


def lift(R: np.ndarray, r: int) -> np.ndarray:
    """Rotations (n, d, d) → points of St(d, r)^n: V_i = [R_i^T, 0]."""
    n, d, _ = R.shape
    V = np.zeros((n, d, r))
    V[:, :, :d] = np.swapaxes(R, 1, 2)
    return V


def nearest_rotations(M: np.ndarray) -> np.ndarray:
    """Nearest rotation to each (d, d) block; closed form in 2D (an SVD per block is 10x slower)."""
    if M.shape[-1] != 2:
        return project_to_so(M)
    return so2_rotation(np.arctan2(M[:, 1, 0] - M[:, 0, 1], M[:, 0, 0] + M[:, 1, 1]))


def inner(A: np.ndarray, B: np.ndarray) -> float:
    return float(np.vdot(A, B))
