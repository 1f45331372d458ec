"""Optimality certificate of a truncated-least-squares rotation (TEASER's DRS certifier, T-RO 2020).

Problem: ``min_R sum_k min(||b_k - R a_k||^2 / beta^2, cbar2)`` over N rotation measurements
(TIMs). Written with a unit quaternion q and inlier signs theta_k in {-1, +1} as the QCQP
``min x^T Q x``, ``x = [q; theta_1 q; ...; theta_N q]`` (QUASAR), its Lagrangian dual gives, for
*any* multiplier matrix Lambda of the constraint structure (diagonal blocks summing to mu I,
skew-symmetric off-diagonal blocks), the sound lower bound

    f* >= mu + (N + 1) * lambda_min(Q - Lambda),

since every feasible lifted X = x x^T has trace N + 1 and tr(Lambda X) = mu. Douglas-Rachford
splitting searches for a Lambda whose Q - Lambda is PSD and annihilates the estimate (complementary
slackness); the relative gap ``(f(R) - bound) / f(R)`` is reported, and ``certified`` means it is
below ``tolerance``. The certificate covers this rotation subproblem only: not scale, not
translation, and not inliers that maximum-clique pruning dropped before it. Cost is cubic in N
(one (4N+4)^2 eigendecomposition per iteration): keep N to a few hundred measurements.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import eigh
from scipy.spatial.transform import Rotation
from threadpoolctl import threadpool_limits


@dataclass(frozen=True)
class RotationCertificate:
    """``suboptimality``: certified bound on (f(R) - f*) / f(R); ``certified``: below tolerance."""

    certified: bool
    suboptimality: float
    cost: float
    inliers: np.ndarray
    iterations: int
    gaps: list[float] = field(default_factory=list)


def _rotation_of(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of an (x, y, z, w) quaternion, *without* normalization (a quadratic form)."""
    x, y, z, w = q
    return np.array(
        [
            [w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z],
        ]
    )


def _quadratic_forms() -> np.ndarray:
    """E (3, 3, 4, 4) with R(q)_ij = q^T E_ij q, by polarization of :func:`_rotation_of`."""
    eye = np.eye(4)
    single = np.stack([_rotation_of(eye[a]) for a in range(4)])  # (4, 3, 3)
    E = np.zeros((3, 3, 4, 4))
    for a in range(4):
        E[:, :, a, a] = single[a]
        for b in range(a + 1, 4):
            pair = _rotation_of(eye[a] + eye[b]) - single[a] - single[b]
            E[:, :, a, b] = E[:, :, b, a] = pair / 2
    return E


_E = _quadratic_forms()


def quasar_cost_matrix(a: np.ndarray, b: np.ndarray, noise_bound: float, cbar2: float = 1.0):
    """The (4N+4)^2 symmetric QCQP matrix Q with x^T Q x = the TLS cost for x = [q; theta (x) q]."""
    n_m = len(a)
    P = np.einsum("ki,kj,ijab->kab", b, a, _E) / noise_bound**2  # b^T R a = q^T P q
    s = (np.sum(a * a, axis=1) + np.sum(b * b, axis=1)) / noise_bound**2
    eye = np.eye(4)
    Q = np.zeros((n_m + 1, 4, n_m + 1, 4))
    k = np.arange(1, n_m + 1)
    Q[k, :, k, :] = (s[:, None, None] + cbar2) / 2 * eye - P
    off = ((s[:, None, None] - cbar2) / 2 * eye - P) / 2
    Q[0, :, k, :] = off
    Q[k, :, 0, :] = off
    return Q.reshape(4 * (n_m + 1), 4 * (n_m + 1))


def dual_guess(Q: np.ndarray, theta: np.ndarray, cbar2: float) -> np.ndarray:
    """A starting dual matrix M = Q - Lambda that is PSD and annihilates x for noise-free
    inliers: per measurement the form (u+v)^T B (u+v) + (u-v)^T E (u-v) on blocks (0, k), with
    B = A/2, E = cbar2/4 I for inliers and B = A/2 - cbar2/4 I, E = 0 for outliers
    (A = Q_kk + 2 Q_0k, minus the outlier constant)."""
    n = len(theta)
    Q4 = Q.reshape(n, 4, n, 4)
    eye = np.eye(4)
    M = np.zeros_like(Q4)
    for k in range(1, n):
        A = (Q4[k, :, k, :] + 2 * Q4[0, :, k, :]) / 2  # r^2 / (2 beta^2) as a quadratic form
        if theta[k] > 0:
            B, E = A / 2, cbar2 / 4 * eye
        else:
            B, E = A / 2 - cbar2 / 4 * eye, np.zeros((4, 4))
        M[0, :, 0, :] += B + E
        M[k, :, k, :] = B + E
        M[0, :, k, :] = M[k, :, 0, :] = B - E
    return M.reshape(Q.shape)


def project_multipliers(Z: np.ndarray) -> np.ndarray:
    """Frobenius projection of a symmetric matrix onto the valid multipliers: skew-symmetric
    off-diagonal 4x4 blocks, symmetric diagonal blocks summing to a multiple of the identity."""
    n = Z.shape[0] // 4
    Z4 = Z.reshape(n, 4, n, 4)
    L = (Z4 - Z4.transpose(0, 3, 2, 1)) / 2
    diag = Z4[np.arange(n), :, np.arange(n), :]
    diag = (diag + diag.transpose(0, 2, 1)) / 2
    S = diag.sum(axis=0)
    D = (S - np.trace(S) / 4 * np.eye(4)) / n
    L[np.arange(n), :, np.arange(n), :] = diag - D
    return L.reshape(Z.shape)


def _slackness_operator(q: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """G = A A^* for A(Lambda) = Lambda x (x = [q; theta (x) q]), in closed form: its
    pseudo-inverse gives the least-norm multiplier correction that restores Lambda x = Q x."""
    n = len(theta)
    m = 4 * n
    Y = np.eye(m).reshape(n, 4, m)
    a = np.einsum("c,ncm->nm", q, Y)
    u = np.einsum("n,ncm->cm", theta, Y)
    T = q @ u
    qT = q[:, None] * T[None, :]  # (4, m)
    th = theta[:, None, None]
    G = (
        (n * (Y - a[:, None, :] * q[None, :, None]) + th * (qT - u)[None]) / 4
        + (Y + a[:, None, :] * q[None, :, None]) / 2
        - th * (u / 2 + qT / 4)[None] / n
    )
    return G.reshape(m, m)


def certify_rotation(
    R: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    noise_bound: float,
    *,
    cbar2: float = 1.0,
    tolerance: float = 1e-3,
    max_iterations: int = 200,
    gamma: float = 1.999999,
) -> RotationCertificate:
    """Certify R as the global TLS optimum of ``b_k ≈ R a_k`` (``||residual|| <= noise_bound``
    for inliers) up to a relative gap ``tolerance``; a, b: (N, 3) rotation measurements."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3 or len(a) == 0:
        raise ValueError(f"a and b must both be (N, 3) with N >= 1, got {a.shape}, {b.shape}")
    if not noise_bound > 0:
        raise ValueError(f"noise bound must be positive, got {noise_bound}")
    r2 = np.sum((b - a @ np.asarray(R).T) ** 2, axis=1) / noise_bound**2
    inl = r2 <= cbar2
    cost = float(np.sum(np.minimum(r2, cbar2)))
    q = Rotation.from_matrix(R).as_quat()
    theta = np.concatenate([[1.0], np.where(inl, 1.0, -1.0)])
    x = np.kron(theta, q)
    Q = quasar_cost_matrix(a, b, noise_bound, cbar2)
    n = len(theta)
    G = _slackness_operator(q, theta)
    w, V = np.linalg.eigh(G)
    keep = w > 1e-10 * max(w.max(), 1e-300)
    G_pinv = (V[:, keep] / w[keep]) @ V[:, keep].T
    Qx = Q @ x

    def affine(Y: np.ndarray) -> tuple[np.ndarray, float]:
        """Closest Q - Lambda to Y with (Q - Lambda) x = 0, and that Lambda's mu."""
        L = project_multipliers(Q - Y)
        y = G_pinv @ (Qx - L @ x)
        L = L + project_multipliers((np.outer(y, x) + np.outer(x, y)) / 2)
        mu = float(np.trace(L.reshape(n, 4, n, 4)[np.arange(n), :, np.arange(n), :].sum(0))) / 4
        return Q - L, mu

    def gap(M: np.ndarray, mu: float) -> float:
        lam = float(eigh(M, eigvals_only=True, subset_by_index=[0, 0])[0])
        lower = max(mu + n * lam, 0.0)  # the TLS cost is non-negative
        return max(cost - lower, 0.0) / cost if cost > 0 else 0.0

    M, mu = affine(dual_guess(Q, theta, cbar2))
    gaps = [gap(M, mu)]
    it = 0
    with threadpool_limits(1):  # small dense eigendecompositions: threads only contend
        while gaps[-1] >= tolerance and it < max_iterations:
            it += 1
            ev, EV = np.linalg.eigh(M)
            M_psd = (EV * np.maximum(ev, 0.0)) @ EV.T
            M_aff, mu = affine(2 * M_psd - M)
            gaps.append(gap(M_aff, mu))
            M = M + gamma * (M_aff - M_psd)
    best = min(gaps)
    return RotationCertificate(bool(best < tolerance), best, cost, np.flatnonzero(inl), it, gaps)
