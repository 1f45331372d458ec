"""The product of Stiefel manifolds St(d, r)^n, stored as (n, d, r) arrays with orthonormal rows.

Batched block operations (stacked matmul over the n blocks, faster than einsum for these tiny
blocks) keep every step O(n d^2 r) in numpy.
"""

from __future__ import annotations

import numpy as np


def sym_blocks(A: np.ndarray) -> np.ndarray:
    """Symmetric part of each (d, d) block."""
    return 0.5 * (A + np.swapaxes(A, 1, 2))


def block_gram(Z: np.ndarray, V: np.ndarray) -> np.ndarray:
    """Z_i V_i^T for every block: (n, d, d)."""
    return Z @ np.swapaxes(V, 1, 2)


def project(V: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """Orthogonal projection of an ambient (n, d, r) array onto the tangent space at V."""
    return Z - sym_blocks(block_gram(Z, V)) @ V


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


def inner(A: np.ndarray, B: np.ndarray) -> float:
    return float(np.vdot(A, B))
