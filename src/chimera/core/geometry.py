"""Rotation and rigid-transform helpers shared by every stage.

Conventions: quaternions are stored w-first (EuRoC, evo); poses are 4x4 homogeneous matrices
``T_a_b`` mapping points from frame b into frame a (3x3 for SE(2) where noted). Tangent vectors of
SE(d) are ordered like g2o information, translation first: ``[v, omega]``
(:func:`chimera.core.pose_graph.swap_tangent` converts to GTSAM's ``[omega, v]``). Batched
functions accept (..., 3, 3) or (..., 4, 4) arrays.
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
    """Stack rotations (..., d, d) and translations (..., d) into (..., d+1, d+1) poses."""
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    d = R.shape[-1]
    T = np.zeros((*R.shape[:-2], d + 1, d + 1))
    T[..., :d, :d] = R
    T[..., :d, d] = t
    T[..., d, d] = 1.0
    return T


def invert_pose(T: np.ndarray) -> np.ndarray:
    """Inverse of (..., d+1, d+1) rigid transforms without a general matrix inverse."""
    d = T.shape[-1] - 1
    R = np.swapaxes(T[..., :d, :d], -1, -2)
    return make_pose(R, -np.einsum("...ij,...j->...i", R, T[..., :d, d]))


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


def integrate_gyro(
    gyro: np.ndarray, stamps_ns: np.ndarray, start_ns: int, bias: np.ndarray, R_BI: np.ndarray
) -> np.ndarray:
    """Body rotation from ``start_ns`` to the last of ``stamps_ns``: the product of the
    bias-corrected gyro samples (IMU frame, rotated into the body by ``R_BI``), each held until
    its stamp. The rotation prior a frontend takes between two frames."""
    R = np.eye(3)
    stamps = np.concatenate([[start_ns], stamps_ns])
    for w, dt in zip(gyro, np.diff(stamps) * 1e-9, strict=True):
        R = R @ so3_exp(R_BI @ (w - bias) * dt)
    return R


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
    """Geodesic angle (radians) of (..., 3, 3) rotations. From the sine and cosine together, so
    it stays accurate for the tiny angles of a good estimate (arccos of the trace alone loses
    half the digits there)."""
    R = np.asarray(R, dtype=float)
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    v = np.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1
    )
    return np.arctan2(0.5 * np.linalg.norm(v, axis=-1), c)


def so2_rotation(theta: np.ndarray | float) -> np.ndarray:
    """(...) angles → (..., 2, 2) planar rotations."""
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def so3_left_jacobian(w: np.ndarray) -> np.ndarray:
    """SO(3) left Jacobian V(w) of (..., 3) rotation vectors: the translation part of SE(3) exp."""
    w = np.asarray(w, dtype=float)
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    W = skew(w)
    small = theta < 1e-6
    th = np.where(small, 1.0, theta)
    a = np.where(small, 0.5, (1.0 - np.cos(th)) / th**2)
    b = np.where(small, 1.0 / 6.0, (th - np.sin(th)) / th**3)
    return np.eye(3) + a * W + b * (W @ W)


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """(..., 6) twists [v, omega] → (..., 4, 4) poses."""
    xi = np.asarray(xi, dtype=float)
    w = xi[..., 3:]
    t = np.einsum("...ij,...j->...i", so3_left_jacobian(w), xi[..., :3])
    return make_pose(so3_exp(w), t)


def _log_se3(T: np.ndarray) -> np.ndarray:
    """SE(3) logarithm of (m, 4, 4) → (m, 6) [v, omega], robust near theta = 0 and pi."""
    R, t = T[:, :3, :3], T[:, :3, 3]
    c = np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(c)
    vee = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], 1)
    small = theta < 1e-6
    near_pi = np.pi - theta < 1e-4
    sin_t = np.where(small | near_pi, 1.0, np.sin(theta))
    w = (
        np.where(
            small[:, None],
            0.5 * (1.0 + theta[:, None] ** 2 / 6.0),
            0.5 * theta[:, None] / sin_t[:, None],
        )
        * vee
    )
    if near_pi.any():
        # near pi the antisymmetric part vanishes: (R + I) / 2 = a a^T gives the axis
        Rp = R[near_pi]
        k = np.argmax(np.diagonal(Rp, axis1=1, axis2=2), axis=1)
        col = 0.5 * (np.take_along_axis(Rp, k[:, None, None].repeat(3, 1), axis=2)[:, :, 0])
        col[np.arange(len(k)), k] += 0.5
        col /= np.linalg.norm(col, axis=1, keepdims=True)
        flip = np.sum(col * vee[near_pi], axis=1) < 0.0
        col[flip] *= -1.0
        w[near_pi] = theta[near_pi, None] * col
    W = skew(w)
    th2 = np.where(small, 1.0, theta**2)
    one_minus_cos = np.where(small, 1.0, 1.0 - np.cos(theta))
    coef = np.where(small, 1.0 / 12.0, (1.0 - theta * np.sin(theta) / (2.0 * one_minus_cos)) / th2)
    Vinv = np.eye(3) - 0.5 * W + coef[:, None, None] * (W @ W)
    return np.concatenate([np.einsum("mij,mj->mi", Vinv, t), w], axis=1)


def _log_se2(T: np.ndarray) -> np.ndarray:
    """SE(2) logarithm of (m, 3, 3) → (m, 3) [v, theta]."""
    theta = np.arctan2(T[:, 1, 0], T[:, 0, 0])
    small = np.abs(theta) < 1e-6
    one_minus_cos = np.where(small, 1.0, 1.0 - np.cos(theta))
    a = np.where(small, 1.0 - theta**2 / 12.0, theta * np.sin(theta) / (2.0 * one_minus_cos))
    b = theta / 2.0
    x, y = T[:, 0, 2], T[:, 1, 2]
    return np.stack([a * x + b * y, -b * x + a * y, theta], axis=1)


def se_log(T: np.ndarray) -> np.ndarray:
    """Logarithm of (..., d+1, d+1) SE(2)/SE(3) elements → (..., 3 or 6) twists [v, omega]."""
    T = np.asarray(T, dtype=float)
    n = T.shape[-1]
    flat = T.reshape(-1, n, n)
    xi = _log_se2(flat) if n == 3 else _log_se3(flat)
    return xi.reshape((*T.shape[:-2], xi.shape[-1]))


def adjoint(T: np.ndarray) -> np.ndarray:
    """Adjoint of (..., d+1, d+1) SE(2)/SE(3) elements for tangent order [v, omega]:
    ``T Exp(xi) = Exp(Ad(T) xi) T``."""
    d = T.shape[-1] - 1
    R, t = T[..., :d, :d], T[..., :d, d]
    k = 3 if d == 2 else 6
    A = np.zeros((*T.shape[:-2], k, k))
    if d == 2:
        A[..., :2, :2] = R
        A[..., 0, 2] = t[..., 1]
        A[..., 1, 2] = -t[..., 0]
        A[..., 2, 2] = 1.0
    else:
        A[..., :3, :3] = R
        A[..., :3, 3:] = skew(t) @ R
        A[..., 3:, 3:] = R
    return A
