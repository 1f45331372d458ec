"""Rotation and rigid-transform helpers shared by every stage.

Conventions: quaternions are stored w-first (EuRoC, evo); poses are 4x4 homogeneous matrices
``T_a_b`` mapping points from frame b into frame a. Batched functions accept (..., 3, 3) or
(..., 4, 4) arrays.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) w-first quaternions (need not be exactly unit) → (..., 3, 3) rotations."""
    q = np.asarray(q, dtype=float)
    return (
        Rotation.from_quat(q[..., [1, 2, 3, 0]].reshape(-1, 4))
        .as_matrix()
        .reshape((*q.shape[:-1], 3, 3))
    )


def matrix_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations → (..., 4) unit w-first quaternions with w >= 0."""
    R = np.asarray(R, dtype=float)
    xyzw = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat()
    xyzw *= np.where(xyzw[:, 3:4] < 0.0, -1.0, 1.0)
    return xyzw[:, [3, 0, 1, 2]].reshape((*R.shape[:-2], 4))


def make_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Stack rotations (..., 3, 3) and translations (..., 3) into (..., 4, 4) poses."""
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    T = np.zeros((*R.shape[:-2], 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert_pose(T: np.ndarray) -> np.ndarray:
    """Inverse of (..., 4, 4) rigid transforms without a general matrix inverse."""
    R = np.swapaxes(T[..., :3, :3], -1, -2)
    return make_pose(R, -np.einsum("...ij,...j->...i", R, T[..., :3, 3]))


def skew(v: np.ndarray) -> np.ndarray:
    """(..., 3) vectors → (..., 3, 3) cross-product matrices."""
    v = np.asarray(v, dtype=float)
    S = np.zeros((*v.shape[:-1], 3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula for (..., 3) rotation vectors."""
    w = np.asarray(w, dtype=float)
    return Rotation.from_rotvec(w.reshape(-1, 3)).as_matrix().reshape((*w.shape[:-1], 3, 3))


def so3_log(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations → (..., 3) rotation vectors."""
    R = np.asarray(R, dtype=float)
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape((*R.shape[:-2], 3))


def project_to_so(M: np.ndarray) -> np.ndarray:
    """Nearest rotation (Frobenius) to each (..., d, d) matrix, with the determinant fixed."""
    U, _, Vt = np.linalg.svd(M)
    D = np.ones(M.shape[:-1])
    D[..., -1] = np.sign(np.linalg.det(U @ Vt))
    return (U * D[..., None, :]) @ Vt


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Geodesic angle (radians) of (..., 3, 3) rotations."""
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))
