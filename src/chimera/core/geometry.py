"""Rotation and rigid-transform helpers shared by every stage.

Conventions: quaternions are stored w-first (EuRoC, evo); poses are 4x4 homogeneous matrices
``T_a_b`` mapping points from frame b into frame a (3x3 for SE(2) where noted). Tangent vectors of
SE(d) are ordered like g2o information, translation first: ``[v, omega]``
(:func:`chimera.core.pose_graph.swap_tangent` converts to GTSAM's ``[omega, v]``). Batched
functions accept (..., 3, 3) or (..., 4, 4) arrays.
"""

from __future__ import annotations

import math

import numpy as np

# The rotation conversions below are numpy only: SciPy's ``Rotation`` costs about 0.4 s of
# imports (scipy.spatial, sparse, linalg), more than anything else `chimera vio` loads. They
# follow the formulas and the order of operations of SciPy's implementation (Shepperd's method
# after an orthogonality check, Taylor series below 1e-3 rad), so they give the same bits.


def _matrix_of_quat(x: np.ndarray, y: np.ndarray, z: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(n,) quaternion components (x, y, z, w), taken as they are → (n, 3, 3) matrices."""
    q = np.stack([x, y, z, w])
    x2, y2, z2, w2 = q * q
    a, b = q[[0, 1, 0]], q[[1, 2, 2]]  # xy, yz, xz
    c, d = q[[2, 0, 1]], q[[3, 3, 3]]  # zw, xw, yw
    ab, cd = a * b, c * d
    t = x2 - y2
    M = np.empty((9, len(x)))
    M[0] = t - z2 + w2
    M[4] = -t - z2 + w2  # -x2 + y2 - z2 + w2 (negation is exact)
    M[8] = -x2 - y2 + z2 + w2
    M[[3, 7, 2]] = 2 * (ab + cd)  # 2 (xy + zw), 2 (yz + xw), 2 (xz + yw)
    M[[1, 5, 6]] = 2 * (ab - cd)  # 2 (xy - zw), 2 (yz - xw), 2 (xz - yw)
    return M.T.reshape(-1, 3, 3)


def _rows_of_one_quat(x: float, y: float, z: float, w: float) -> list[list[float]]:
    """:func:`_matrix_of_quat` of one quaternion in scalar arithmetic, as nested lists (the
    same bits, without the cost of numpy calls on one-element arrays)."""
    x2, y2, z2, w2 = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    return [
        [x2 - y2 - z2 + w2, 2 * (xy - zw), 2 * (xz + yw)],
        [2 * (xy + zw), -x2 + y2 - z2 + w2, 2 * (yz - xw)],
        [2 * (xz - yw), 2 * (yz + xw), -x2 - y2 + z2 + w2],
    ]


def _quat_of_one_matrix(m: list[float]) -> tuple[float, float, float, float] | None:
    """:func:`_quat_of_matrix` of one row-major rotation in scalar arithmetic; None when the
    matrix is not orthogonal to 1e-12 with a positive determinant (or not finite): the array
    version then handles it."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
    tol_diag = 1e-12 + 1e-5  # np.isclose(gram, eye, atol=1e-12): atol + rtol |eye|
    if not (
        abs(m00 * m00 + m01 * m01 + m02 * m02 - 1) <= tol_diag
        and abs(m10 * m10 + m11 * m11 + m12 * m12 - 1) <= tol_diag
        and abs(m20 * m20 + m21 * m21 + m22 * m22 - 1) <= tol_diag
        and abs(m00 * m10 + m01 * m11 + m02 * m12) <= 1e-12
        and abs(m00 * m20 + m01 * m21 + m02 * m22) <= 1e-12
        and abs(m10 * m20 + m11 * m21 + m12 * m22) <= 1e-12
        and m00 * (m11 * m22 - m12 * m21)
        - m01 * (m10 * m22 - m12 * m20)
        + m02 * (m10 * m21 - m11 * m20)
        > 0
    ):
        return None
    trace = m00 + m11 + m22
    choice, best = 0, m00
    for c, v in ((1, m11), (2, m22), (3, trace)):
        if v > best:
            choice, best = c, v
    if choice == 0:
        q = (1 - trace + 2 * m00, m10 + m01, m20 + m02, m21 - m12)
    elif choice == 1:
        q = (m10 + m01, 1 - trace + 2 * m11, m21 + m12, m02 - m20)
    elif choice == 2:
        q = (m20 + m02, m21 + m12, 1 - trace + 2 * m22, m10 - m01)
    else:
        q = (m21 - m12, m02 - m20, m10 - m01, 1 + trace)
    x, y, z, w = q
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    return x / norm, y / norm, z / norm, w / norm


def _quats_of_matrices(R: np.ndarray) -> np.ndarray:
    """(n, 3, 3) → (n, 4) quaternions (x, y, z, w): scalar maths for a few rotations (a pose or
    a frame's IMU poses, where numpy calls would cost more than the arithmetic), arrays else."""
    if len(R) <= 16:
        quats = [_quat_of_one_matrix(m) for m in R.reshape(-1, 9).tolist()]
        if all(q is not None for q in quats):
            return np.array(quats, dtype=float).reshape(-1, 4)
    return _quat_of_matrix(R)


def _quat_of_matrix(R: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotations → (n, 4) unit quaternions (x, y, z, w), sign as the formula gives.

    Matrices more than 1e-12 from orthogonal are first replaced by their nearest rotation
    (SVD); ValueError for a non-positive determinant."""
    M = np.array(R, dtype=float)
    n = len(M)
    if n == 0:
        return np.zeros((0, 4))
    dets = np.linalg.det(M)
    if np.any(dets <= 0):
        i = int(np.flatnonzero(dets <= 0)[0])
        raise ValueError(f"Non-positive determinant in rotation matrix {i}: {M[i]}.")
    gram = M @ np.transpose(M, (0, 2, 1))
    skewed = ~np.all(np.isclose(gram, np.eye(3), atol=1e-12), axis=(1, 2))
    if skewed.any():
        U, _, Vt = np.linalg.svd(M[skewed])
        M[skewed] = U @ Vt
    m00, m01, m02 = M[:, 0, 0], M[:, 0, 1], M[:, 0, 2]
    m10, m11, m12 = M[:, 1, 0], M[:, 1, 1], M[:, 1, 2]
    m20, m21, m22 = M[:, 2, 0], M[:, 2, 1], M[:, 2, 2]
    trace = m00 + m11 + m22
    decision = np.column_stack([m00, m11, m22, trace])
    # the first largest, NaN never chosen after the first (a strict ">" scan)
    scan = np.where(np.isnan(decision), -np.inf, decision)
    scan[:, 0] = m00
    choice = np.where(np.isnan(m00), 0, np.argmax(scan, axis=1))
    # Shepperd's four candidates (x, y, z, w), from the largest of the diagonal and the trace
    s01, s02, s12 = m10 + m01, m20 + m02, m21 + m12
    d0, d1, d2 = m21 - m12, m02 - m20, m10 - m01
    one_minus = 1 - trace
    cand = np.empty((n, 4, 4))
    cand[:, 0] = np.column_stack([one_minus + 2 * m00, s01, s02, d0])
    cand[:, 1] = np.column_stack([s01, one_minus + 2 * m11, s12, d1])
    cand[:, 2] = np.column_stack([s02, s12, one_minus + 2 * m22, d2])
    cand[:, 3] = np.column_stack([d0, d1, d2, 1 + trace])
    q = cand[np.arange(n), choice]
    norm = np.sqrt(q[:, 0] * q[:, 0] + q[:, 1] * q[:, 1] + q[:, 2] * q[:, 2] + q[:, 3] * q[:, 3])
    nonzero = norm != 0
    q[nonzero] /= norm[nonzero, None]
    return q


def quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) w-first quaternions (need not be exactly unit) → (..., 3, 3) rotations.
    ValueError for a zero or NaN quaternion."""
    q = np.asarray(q, dtype=float)
    flat = q.reshape(-1, 4)
    w, x, y, z = flat[:, 0], flat[:, 1], flat[:, 2], flat[:, 3]
    norm = np.sqrt(x * x + y * y + z * z + w * w)
    if np.any((norm == 0) | np.isnan(norm)):
        raise ValueError("Found zero norm quaternions in `quat`.")
    M = _matrix_of_quat(x / norm, y / norm, z / norm, w / norm)
    return M.reshape((*q.shape[:-1], 3, 3))


def matrix_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations → (..., 4) unit w-first quaternions with w >= 0."""
    R = np.asarray(R, dtype=float)
    xyzw = _quats_of_matrices(R.reshape(-1, 3, 3))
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


def _quat_of_rotvec(x: float, y: float, z: float) -> tuple[float, float, float, float]:
    angle = math.sqrt(x * x + y * y + z * z)
    if angle <= 1e-3:
        a2 = angle * angle
        scale = 0.5 - a2 / 48 + a2 * a2 / 3840
    else:
        scale = math.sin(angle / 2) / angle
    return scale * x, scale * y, scale * z, math.cos(angle / 2)


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rotation matrices of (..., 3) rotation vectors (through the quaternion; a Taylor series
    of its scale below 1e-3 rad)."""
    w = np.asarray(w, dtype=float)
    if w.shape == (3,):  # the frequent single vector: scalar maths
        return np.array(_rows_of_one_quat(*_quat_of_rotvec(*w.tolist())))
    flat = w.reshape(-1, 3)
    if len(flat) <= 16:  # a few (a frame's gyro samples): cheaper than numpy calls
        M = np.array([_rows_of_one_quat(*_quat_of_rotvec(*v)) for v in flat.tolist()])
        return M.reshape((*w.shape[:-1], 3, 3))
    x, y, z = flat[:, 0], flat[:, 1], flat[:, 2]
    angle = np.sqrt(x * x + y * y + z * z)
    a2 = angle * angle
    small = angle <= 1e-3
    large = np.where(small, 1.0, angle)
    scale = np.where(small, 0.5 - a2 / 48 + a2 * a2 / 3840, np.sin(large / 2) / large)
    M = _matrix_of_quat(scale * x, scale * y, scale * z, np.cos(angle / 2))
    return M.reshape((*w.shape[:-1], 3, 3))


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
    """(..., 3, 3) rotations → (..., 3) rotation vectors, angle in [0, pi] (through the
    quaternion; a Taylor series of its scale below 1e-3 rad)."""
    R = np.asarray(R, dtype=float)
    q = _quats_of_matrices(R.reshape(-1, 3, 3))
    # the canonical sign (w > 0, ties broken by x, y, z) puts the angle in [0, pi]
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    flip = (w < 0) | ((w == 0) & ((x < 0) | ((x == 0) & ((y < 0) | ((y == 0) & (z < 0))))))
    q[flip] *= -1.0
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    angle = 2 * np.arctan2(np.sqrt(x * x + y * y + z * z), w)
    a2 = angle * angle
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(angle <= 1e-3, 2 + a2 / 12 + 7 * a2 * a2 / 2880, angle / np.sin(angle / 2))
    return (scale[:, None] * q[:, :3]).reshape((*R.shape[:-2], 3))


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
