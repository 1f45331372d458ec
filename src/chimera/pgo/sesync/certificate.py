"""Global-optimality certificate: Lambda from the first-order conditions, then S = Q - Lambda >= 0?

Verification works on the sparse full data matrix M (translations kept) because Q itself is
dense: by the Schur complement, Q - Lambda is positive semidefinite exactly when
S_full = M - diag(0, Lambda) is. As in the reference implementation, the test is a factorization
of S_full + eta I: with diagonal pivoting its inertia (the signs of the pivots, Sylvester's law)
counts the eigenvalues below -eta. The factor then drives a shift-invert Lanczos run that returns
the minimum eigenvalue itself, or a direction of negative curvature to escape a saddle (after
bracketing the minimum eigenvalue from below by inertia when it lies far from -eta).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from chimera.pgo.sesync import stiefel
from chimera.pgo.sesync.problem import SESyncProblem, SymmetricFactor

#: Relative suboptimality allowed on top of the eigenvalue test's slack (rounding, round-off).
CERTIFIED_REL_GAP = 1e-6


@dataclass
class Certificate:
    lambda_blocks: np.ndarray  # (n, d, d)
    lambda_min: float  # minimum eigenvalue of S (of the full form, equal sign and certificate)
    certified: bool
    direction: np.ndarray | None  # (n, d) rotational part of a negative-curvature eigenvector
    dual_value: float  # tr(Lambda): the SDP's value, a lower bound on the optimum when S >= 0
    eta: float = 0.0  # the absolute tolerance used: S + eta I positive definite was tested
    n: int = 0
    d: int = 0

    @property
    def lower_bound(self) -> float:
        """No estimate has a smaller F: tr(Q Z) >= lambda_min tr(Z) + tr(Lambda), tr(Z) = n d."""
        return self.dual_value + self.n * self.d * min(self.lambda_min, 0.0)

    def proves(self, objective: float) -> bool:
        """Whether the bound certifies an estimate of objective F: S + eta I positive definite
        *and* F - lower bound within the test's own slack (n d eta) plus 1e-6 F of rounding.
        Without the second test a loose eta "certifies" a point far from the optimum."""
        slack = self.n * self.d * self.eta + CERTIFIED_REL_GAP * abs(objective)
        return self.certified and objective - self.lower_bound <= slack


def _minimum_eigenpair(
    S: sp.csc_matrix, perm: np.ndarray, eta: float, rng: np.random.Generator
) -> tuple[float, np.ndarray]:
    """Bracket lambda_min from below by inertia (S - sigma I positive definite), then Lanczos."""
    N = S.shape[0]
    identity = sp.identity(N, format="csc")
    sigma = -10.0 * eta
    for _ in range(15):
        lu = SymmetricFactor(S - sigma * identity, perm)
        if lu.negative_pivots() == 0:
            break
        sigma *= 10.0
    return _nearest_eigenpair(lu.solve, N, sigma, rng)


def _nearest_eigenpair(
    solve, N: int, shift: float, rng: np.random.Generator, max_steps: int = 25, tol: float = 1e-8
) -> tuple[float, np.ndarray]:
    """Eigenpair of S nearest ``shift``: Lanczos (full reorthogonalization) on (S - shift I)^-1.

    When S - shift I is positive definite this is the minimum eigenvalue. It stops as soon as the
    Ritz residual is below ``tol`` relative, or after ``max_steps``: the value is only reported,
    and ARPACK's restarts would spend hundreds of solves separating the near-zero cluster of
    weakly connected graphs, which nobody needs.
    """
    m = min(max_steps, N)
    Qb = np.zeros((N, m))
    alpha = np.zeros(m)
    beta = np.zeros(m)
    q = rng.standard_normal(N)
    q /= np.linalg.norm(q)
    for j in range(m):
        Qb[:, j] = q
        w = solve(q)
        alpha[j] = q @ w
        for _ in range(2):  # classical Gram-Schmidt, twice
            w -= Qb[:, : j + 1] @ (Qb[:, : j + 1].T @ w)
        beta[j] = np.linalg.norm(w)
        k = j + 1
        T = np.diag(alpha[:k]) + np.diag(beta[: k - 1], 1) + np.diag(beta[: k - 1], -1)
        theta, s = np.linalg.eigh(T)
        i = int(np.argmax(np.abs(theta)))
        if beta[j] * abs(s[-1, i]) <= tol * abs(theta[i]) or k == m:
            break
        q = w / beta[j]
    return float(shift + 1.0 / theta[i]), Qb[:, :k] @ s[:, i]


def lagrange_multipliers(V: np.ndarray, QV: np.ndarray) -> np.ndarray:
    """Lambda_i = sym((Q Y^T Y)_ii), the multipliers of the first-order conditions."""
    return stiefel.sym_blocks(stiefel.block_gram(QV, V))


def _block_diag_fast(lam: np.ndarray) -> sp.csr_matrix:
    n, d, _ = lam.shape
    k = np.arange(d)
    base = np.arange(n)[:, None, None] * d
    rows = np.broadcast_to(base + k[None, :, None], lam.shape).ravel()
    cols = np.broadcast_to(base + k[None, None, :], lam.shape).ravel()
    return sp.csr_matrix((lam.ravel(), (rows, cols)), shape=(n * d, n * d))


def verify(problem: SESyncProblem, V: np.ndarray, QV: np.ndarray, eta: float = 1e-3) -> Certificate:
    """Certify the critical point V of the rank-r problem, or find an escape direction.

    ``eta`` is relative to the data's weight scale (``problem.scale``), like every tolerance.
    """
    n, d = problem.n, problem.d
    eta = eta * problem.scale
    lam = lagrange_multipliers(V, QV)
    Lam = sp.block_diag([sp.csr_matrix((n, n)), _block_diag_fast(lam)], format="csr")
    S = (problem.M_full - Lam).tocsc()
    N = S.shape[0]
    shifted = (S + eta * sp.identity(N, format="csc")).tocsc()
    perm = problem.full_order()
    lu = SymmetricFactor(shifted, perm)
    negatives = lu.negative_pivots()

    rng = np.random.default_rng(0)
    lam_min, vec = _nearest_eigenpair(lu.solve, N, -eta, rng)
    if negatives != 0 and lam_min > -eta:
        # the eigenvalues nearest -eta are the near-zero ones: the negative ones lie far below
        lam_min, vec = _minimum_eigenpair(S, perm, eta, rng)
    certified = (negatives == 0) if negatives >= 0 else lam_min > -eta
    direction = None if certified else vec[n:].reshape(n, d)
    cert = Certificate(
        lambda_blocks=lam,
        lambda_min=lam_min,
        certified=certified,
        direction=direction,
        dual_value=float(np.trace(lam, axis1=1, axis2=2).sum()),
        eta=eta,
        n=n,
        d=d,
    )
    cert.certified = cert.proves(problem.cost(V, QV))
    return cert
