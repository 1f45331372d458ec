"""Global-optimality certificate: Lambda from the first-order conditions, then S = Q - Lambda >= 0?

Verification works on the sparse full data matrix M (translations kept) because Q itself is
dense: by the Schur complement, Q - Lambda is positive semidefinite exactly when
S_full = M - diag(0, Lambda) is. As in the reference implementation, the test is a factorization
of S_full + eta I: with diagonal pivoting its inertia (the signs of the pivots, Sylvester's law)
counts the eigenvalues below -eta. The factor then drives a shift-invert Lanczos run that returns
the minimum eigenvalue itself, or a direction of negative curvature to escape a saddle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import LinearOperator, eigsh, lobpcg

from chimera.pgo.sesync import stiefel
from chimera.pgo.sesync.problem import SESyncProblem, factor_spd


@dataclass
class Certificate:
    lambda_blocks: np.ndarray  # (n, d, d)
    lambda_min: float  # minimum eigenvalue of S (of the full form, equal sign and certificate)
    certified: bool
    direction: np.ndarray | None  # (n, d) rotational part of a negative-curvature eigenvector
    dual_value: float  # tr(Lambda): the SDP's value, a lower bound on the optimum when S >= 0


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


def verify(
    problem: SESyncProblem, V: np.ndarray, QV: np.ndarray, eta: float = 1e-3
) -> Certificate:
    """Certify the critical point V of the rank-r problem, or find an escape direction."""
    n, d = problem.n, problem.d
    lam = lagrange_multipliers(V, QV)
    Lam = sp.block_diag([sp.csr_matrix((n, n)), _block_diag_fast(lam)], format="csr")
    S = (problem.M_full - Lam).tocsc()
    N = S.shape[0]
    shifted = (S + eta * sp.identity(N, format="csc")).tocsc()
    lu = factor_spd(shifted)
    pivots = lu.U.diagonal()
    symmetric_pivoting = np.array_equal(lu.perm_r, lu.perm_c)
    negatives = int(np.sum(pivots <= 0)) if symmetric_pivoting else -1

    # shift-invert Lanczos around -eta with the same factor: when S + eta I is positive definite
    # the eigenvalue nearest -eta is the minimum one
    op = LinearOperator((N, N), matvec=lu.solve, dtype=float)
    rng = np.random.default_rng(0)
    k = 1 if negatives == 0 else min(d + 2, N - 1)
    vals, vecs = eigsh(
        S, k=k, sigma=-eta, OPinv=op, which="LM", v0=rng.standard_normal(N), tol=1e-6
    )
    lam_min = float(vals.min())
    vec = vecs[:, int(np.argmin(vals))]
    if negatives > 0 and lam_min >= -eta / 2:
        # every eigenvalue near -eta is close to zero, the negative ones lie far below: LOBPCG
        X0 = rng.standard_normal((N, 1))
        vals2, vecs2 = lobpcg(S, X0, largest=False, tol=1e-6, maxiter=2000)
        lam_min, vec = float(vals2[0]), vecs2[:, 0]
    certified = (negatives == 0) if negatives >= 0 else lam_min > -eta
    direction = None if certified else vec[n:].reshape(n, d)
    return Certificate(
        lambda_blocks=lam,
        lambda_min=lam_min,
        certified=certified,
        direction=direction,
        dual_value=float(np.trace(lam, axis1=1, axis2=2).sum()),
    )
