"""Riemannian trust-region (RTR) with truncated, preconditioned conjugate gradient (Steihaug-Toint).

The same method as SE-Sync's reference implementation (and Manopt's ``trustregions``): each outer
iteration solves the trust-region model approximately with tCG, measured in the preconditioner's
norm, then accepts or rejects the retracted step by the ratio of actual to predicted decrease.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from chimera.pgo.sesync import stiefel
from chimera.pgo.sesync.problem import SESyncProblem

Precond = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass
class RtrOptions:
    """Stopping rules, with the reference implementation's defaults."""

    grad_norm_tol: float = 1e-2
    preconditioned_grad_norm_tol: float = 1e-4
    rel_func_decrease_tol: float = 1e-5
    stepsize_tol: float = 1e-3
    max_iterations: int = 1000
    max_tcg_iterations: int = 10000
    tcg_kappa: float = 0.1
    tcg_theta: float = 0.5


@dataclass
class RtrResult:
    V: np.ndarray
    QV: np.ndarray
    cost: float
    grad_norm: float
    iterations: int
    tcg_iterations: int
    stop_reason: str


def _tcg(
    hess: Callable[[np.ndarray], np.ndarray],
    grad: np.ndarray,
    precond: Callable[[np.ndarray], np.ndarray],
    radius: float,
    proj: Callable[[np.ndarray], np.ndarray],
    opts: RtrOptions,
    scale: float = 1.0,
) -> tuple[np.ndarray, np.ndarray, int, bool]:
    """Approximately minimise <g, e> + 1/2 <e, H e> for ||e||_P <= radius.

    ``scale`` is the data's weight scale: the preconditioner's norm (a Laplacian's) and the
    superlinear rule ||r|| <= ||r0||^(1+theta) are normalized by it, so that the same steps are
    taken under any scaling of the information matrices.
    Returns (eta, H eta, inner iterations, hit the boundary)."""
    eta = np.zeros_like(grad)
    Heta = np.zeros_like(grad)
    r = grad.copy()
    r0 = np.sqrt(stiefel.inner(r, r))
    radius2 = radius * radius * scale  # ||e||_P^2 scales with the data
    z = precond(r)
    z_r = stiefel.inner(z, r)
    d_Pd = z_r
    delta = -z
    e_Pe = 0.0
    e_Pd = 0.0
    for j in range(1, opts.max_tcg_iterations + 1):
        Hd = hess(delta)
        d_Hd = stiefel.inner(delta, Hd)
        alpha = z_r / d_Hd if d_Hd != 0 else np.inf
        e_Pe_new = e_Pe + 2.0 * alpha * e_Pd + alpha * alpha * d_Pd
        if d_Hd <= 0 or e_Pe_new >= radius2:
            tau = (-e_Pd + np.sqrt(e_Pd * e_Pd + d_Pd * (radius2 - e_Pe))) / d_Pd
            return eta + tau * delta, Heta + tau * Hd, j, True
        e_Pe = e_Pe_new
        eta += alpha * delta
        Heta += alpha * Hd
        r += alpha * Hd
        if j % 10 == 0:
            r = proj(r)  # keep the residual tangent despite round-off
        r_norm = np.sqrt(stiefel.inner(r, r))
        if r_norm <= r0 * min((r0 / scale) ** opts.tcg_theta, opts.tcg_kappa):
            return eta, Heta, j, False
        z = precond(r)
        z_r_old = z_r
        z_r = stiefel.inner(z, r)
        beta = z_r / z_r_old
        delta = -z + beta * delta
        e_Pd = beta * (e_Pd + alpha * d_Pd)
        d_Pd = z_r + beta * beta * d_Pd
    return eta, Heta, opts.max_tcg_iterations, False


def riemannian_trust_region(
    problem: SESyncProblem,
    V0: np.ndarray,
    precond_solve: Callable[[np.ndarray], np.ndarray],
    opts: RtrOptions | None = None,
) -> RtrResult:
    """Minimise tr(Y Q Y^T) over St(d, r)^n from V0 (shape (n, d, r))."""
    opts = opts or RtrOptions()
    V = V0
    QV = problem.Q_product(V)
    f = stiefel.inner(V, QV)
    radius_max = np.sqrt(V.size)
    radius = radius_max / 8.0
    total_inner = 0
    reason = "max iterations"
    grad_norm = np.inf
    it = 0
    for it in range(1, opts.max_iterations + 1):
        G = 2.0 * QV
        grad = stiefel.project(V, G)
        grad_norm = np.sqrt(stiefel.inner(grad, grad))
        if grad_norm < opts.grad_norm_tol * problem.scale:
            reason = "gradient norm"
            it -= 1
            break

        def precond(Z: np.ndarray, V: np.ndarray = V) -> np.ndarray:
            return stiefel.project(V, precond_solve(Z))

        Pg = precond(grad)
        if np.sqrt(stiefel.inner(Pg, Pg)) < opts.preconditioned_grad_norm_tol:
            reason = "preconditioned gradient norm"
            it -= 1
            break
        lam = stiefel.sym_blocks(stiefel.block_gram(G, V))

        def hess(Z: np.ndarray, V: np.ndarray = V, lam: np.ndarray = lam) -> np.ndarray:
            HZ = 2.0 * problem.Q_product(Z) - stiefel.block_apply(lam, Z)
            return stiefel.project(V, HZ)

        def proj(Z: np.ndarray, V: np.ndarray = V) -> np.ndarray:
            return stiefel.project(V, Z)

        eta, Heta, inner_its, boundary = _tcg(
            hess, grad, precond, radius, proj, opts, problem.scale
        )
        total_inner += inner_its
        V_new = stiefel.retract(V, eta)
        QV_new = problem.Q_product(V_new)
        f_new = stiefel.inner(V_new, QV_new)
        predicted = -(stiefel.inner(grad, eta) + 0.5 * stiefel.inner(eta, Heta))
        actual = f - f_new
        rho = actual / predicted if predicted > 0 else -np.inf
        step = np.sqrt(stiefel.inner(eta, eta))
        if rho < 0.25:
            radius *= 0.25
        elif rho > 0.75 and boundary:
            radius = min(2.0 * radius, radius_max)
        if rho > 0.1:
            rel_decrease = actual / max(abs(f), 1e-300)
            V, QV, f = V_new, QV_new, f_new
            if rel_decrease < opts.rel_func_decrease_tol:
                reason = "relative decrease"
                break
        if step < opts.stepsize_tol and rho > 0.1:
            reason = "step size"
            break
        if radius < 1e-12:
            reason = "trust region collapsed"
            break
    return RtrResult(V, QV, f, float(grad_norm), it, total_inner, reason)
