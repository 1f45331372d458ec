"""The product of Stiefel manifolds St(d, r)^n, stored as (n, d, r) arrays with orthonormal rows.

Batched block operations (einsum over the n blocks) keep every step O(n d^2 r) in numpy.
"""

from __future__ import annotations

import numpy as np


def sym_blocks(A: np.ndarray) -> np.ndarray:
    """Symmetric part of each (d, d) block."""
    return 0.5 * (A + np.swapaxes(A, 1, 2))


def block_gram(Z: np.ndarray, V: np.ndarray) -> np.ndarray:
    """Z_i V_i^T for every block: (n, d, d)."""
    return np.einsum("nar,nbr->nab", Z, V)


def project(V: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """Orthogonal projection of an ambient (n, d, r) array onto the tangent space at V."""
    return Z - np.einsum("nab,nbr->nar", sym_blocks(block_gram(Z, V)), V)


def retract(V: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """Polar retraction: the nearest point of St(d, r)^n to V + Z."""
    M = V + Z
    w, U = np.linalg.eigh(block_gram(M, M))
    inv_sqrt = np.einsum("nab,nb,ncb->nac", U, 1.0 / np.sqrt(w), U)
    return np.einsum("nab,nbr->nar", inv_sqrt, M)


def lift(R: np.ndarray, r: int) -> np.ndarray:
    """Rotations (n, d, d) → points of St(d, r)^n: V_i = [R_i^T, 0]."""
    n, d, _ = R.shape
    V = np.zeros((n, d, r))
    V[:, :, :d] = np.swapaxes(R, 1, 2)
    return V


def inner(A: np.ndarray, B: np.ndarray) -> float:
    return float(np.vdot(A, B))
