"""The SE-Sync pipeline: initialization, Riemannian staircase, certificate, rounding."""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from chimera.errors import SolverError
from chimera.geometry import project_to_so
from chimera.io.g2o import PoseGraph
from chimera.pgo.sesync import stiefel
from chimera.pgo.sesync.certificate import Certificate, verify
from chimera.pgo.sesync.problem import SESyncProblem, factor_spd
from chimera.pgo.sesync.trust_region import RtrOptions, riemannian_trust_region

PRECONDITIONER_MAX_CONDITION = 1e6


@dataclass
class SESyncOptions:
    r0: int = 5  # the reference's initial rank; at least d
    max_rank: int = 10
    init: str = "chordal"  # or "odometry": the graph's own estimate
    eta: float = 1e-3  # certificate tolerance: S + eta I must be positive definite
    rtr: RtrOptions = field(default_factory=RtrOptions)


@dataclass
class SESyncOutput:
    rotations: np.ndarray
    translations: np.ndarray
    objective: float  # F of the rounded estimate
    sdp_value: float  # tr(Lambda) at the last critical point
    certificate: Certificate
    rank: int
    iterations: int
    tcg_iterations: int
    times: dict[str, float]


def chordal_rotations(problem: SESyncProblem) -> np.ndarray:
    """Chordal initialization: relax SO(d) to d x d matrices, solve with R_0 = I, project."""
    n, d = problem.n, problem.d
    L = problem.L_rot.tocsc()
    rhs = -L[d:, :d].toarray()
    X = np.empty((n * d, d))
    X[:d] = np.eye(d)
    X[d:] = factor_spd(L[d:, d:]).solve(rhs)
    return project_to_so(np.swapaxes(X.reshape(n, d, d), 1, 2))


def round_solution(problem: SESyncProblem, V: np.ndarray) -> np.ndarray:
    """Project the rank-r solution to SO(d)^n: top-d singular subspace, then the better sign."""
    d = problem.d
    _, U = np.linalg.eigh(np.einsum("ndr,nds->rs", V, V))
    Ud = U[:, ::-1][:, :d]
    best, best_cost = None, np.inf
    for sign in (1.0, -1.0):
        Us = Ud.copy()
        Us[:, -1] *= sign
        R = project_to_so(np.swapaxes(V @ Us, 1, 2))
        Vr = np.swapaxes(R, 1, 2)
        cost = problem.cost(Vr)
        if cost < best_cost:
            best, best_cost = R, cost
    return best


def _escape(
    problem: SESyncProblem, V: np.ndarray, f: float, direction: np.ndarray, grad_tol: float
) -> np.ndarray:
    """Step from the saddle V (rank r) along the negative-curvature direction at rank r + 1."""
    n, d, r = V.shape
    Vp = np.concatenate([V, np.zeros((n, d, 1))], axis=2)
    Z = np.zeros_like(Vp)
    Z[:, :, r] = direction / np.linalg.norm(direction)
    alpha = 1.0
    for _ in range(50):
        Vt = stiefel.retract(Vp, alpha * Z)
        QVt = problem.Q_product(Vt)
        grad = stiefel.project(Vt, 2.0 * QVt)
        if stiefel.inner(Vt, QVt) < f and np.sqrt(stiefel.inner(grad, grad)) > grad_tol:
            return Vt
        alpha /= 2.0
    raise SolverError(
        "SE-Sync: could not escape the saddle point along the certificate's direction"
    )


def _preconditioner(problem: SESyncProblem):
    """Factor of the connection Laplacian plus a small shift (condition number <= 1e6)."""
    L = problem.L_rot
    lam_max = 2.0 * float(np.abs(L).sum(axis=1).max())  # Gershgorin bound
    P = (L + (lam_max / PRECONDITIONER_MAX_CONDITION) * sp.identity(L.shape[0])).tocsc()
    lu = factor_spd(P)
    n, d = problem.n, problem.d

    def solve(Z: np.ndarray) -> np.ndarray:
        return lu.solve(Z.reshape(n * d, -1)).reshape(Z.shape)

    return solve


def single_threaded_blas() -> contextlib.AbstractContextManager:
    """Limit BLAS to one thread: SE-Sync's dense work is tiny per call (d x r blocks, Lanczos
    vectors), so thread start-up and, on a shared machine, contention cost far more than they
    give (measured: 10x slower on CSAIL under load). No-op without threadpoolctl."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def solve_sesync(
    graph: PoseGraph, options: SESyncOptions | None = None, problem: SESyncProblem | None = None
) -> SESyncOutput:
    """Certifiably correct pose-graph optimization (Rosen et al., IJRR 2019)."""
    with single_threaded_blas():
        return _solve_sesync(graph, options or SESyncOptions(), problem)


def _solve_sesync(
    graph: PoseGraph, opts: SESyncOptions, problem: SESyncProblem | None
) -> SESyncOutput:
    times: dict[str, float] = {}
    t0 = time.perf_counter()
    problem = problem or SESyncProblem.from_graph(graph)
    precond = _preconditioner(problem)
    times["setup"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    if opts.init == "chordal":
        R0 = chordal_rotations(problem)
    elif opts.init == "odometry":
        R0 = graph.rotations
    else:
        raise ValueError(f"unknown initialization {opts.init!r}: use 'chordal' or 'odometry'")
    r = max(opts.r0, problem.d)
    V = stiefel.lift(R0, r)
    times["init"] = time.perf_counter() - t0

    times["rtr"] = times["verify"] = 0.0
    iterations = tcg = 0
    while True:
        t0 = time.perf_counter()
        res = riemannian_trust_region(problem, V, precond, opts.rtr)
        times["rtr"] += time.perf_counter() - t0
        iterations += res.iterations
        tcg += res.tcg_iterations
        t0 = time.perf_counter()
        cert = verify(problem, res.V, res.QV, opts.eta)
        times["verify"] += time.perf_counter() - t0
        if cert.certified or r >= opts.max_rank:
            break
        V = _escape(problem, res.V, res.cost, cert.direction, opts.rtr.grad_norm_tol)
        r += 1

    t0 = time.perf_counter()
    R = round_solution(problem, res.V)
    t = problem.translations(R)
    objective = problem.cost(np.swapaxes(R, 1, 2))
    times["round"] = time.perf_counter() - t0
    return SESyncOutput(
        rotations=R,
        translations=t,
        objective=objective,
        sdp_value=cert.dual_value,
        certificate=cert,
        rank=r,
        iterations=iterations,
        tcg_iterations=tcg,
        times=times,
    )
