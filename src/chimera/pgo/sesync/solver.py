"""The SE-Sync pipeline: initialization, Riemannian staircase, certificate, rounding."""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field

import numpy as np

from chimera.core.pose_graph import PoseGraph
from chimera.errors import SolverError
from chimera.pgo.sesync import stiefel
from chimera.pgo.sesync.certificate import Certificate, verify
from chimera.pgo.sesync.problem import SESyncProblem
from chimera.pgo.sesync.trust_region import RtrOptions, riemannian_trust_region


@dataclass
class SESyncOptions:
    """Staircase settings; the defaults are the reference implementation's."""

    r0: int = 5  # the reference's initial rank; at least d
    max_rank: int = 10
    init: str = "chordal"  # or "odometry": the graph's own estimate
    eta: float = 1e-3  # certificate tolerance: S + eta I must be positive definite
    rtr: RtrOptions = field(default_factory=RtrOptions)


@dataclass
class SESyncOutput:
    """The rounded estimate and the certificate of the last staircase level (rank ``rank``)."""

    rotations: np.ndarray
    translations: np.ndarray
    objective: float  # F of the rounded estimate
    sdp_value: float  # tr(Lambda) at the last critical point
    certificate: Certificate
    rank: int
    iterations: int
    tcg_iterations: int
    times: dict[str, float]


def chordal_rotations(problem: SESyncProblem, tol: float = 1e-10) -> np.ndarray:
    """Chordal initialization: relax SO(d) to d x d matrices, solve with R_0 = I, project.

    The anchored system L_rr X = -L_r0 is solved by conjugate gradient preconditioned with the
    trust region's factor of L + lambda I (restricted to the unanchored blocks): that inverse
    differs from L_rr^-1 by a rank-d term and a tiny shift, so CG converges in a few steps and
    no second factorization is needed.
    """
    n, d = problem.n, problem.d
    L = problem.L_rot
    lu = problem.rotation_factor
    L_rr = L[d:, d:]
    b = -L[d:, :d].toarray()

    def precond(Z: np.ndarray) -> np.ndarray:
        full = np.zeros((n * d, Z.shape[1]))
        full[d:] = Z
        return lu.solve(full)[d:]

    x = np.zeros_like(b)
    r = b.copy()
    z = precond(r)
    p = z.copy()
    rz = np.sum(r * z, axis=0)
    b_norm = np.linalg.norm(b, axis=0)
    for _ in range(100):
        Ap = L_rr @ p
        alpha = rz / np.sum(p * Ap, axis=0)
        x += alpha * p
        r -= alpha * Ap
        if np.all(np.linalg.norm(r, axis=0) <= tol * b_norm):
            break
        z = precond(r)
        rz_new = np.sum(r * z, axis=0)
        p = z + (rz_new / rz) * p
        rz = rz_new
    X = np.vstack([np.eye(d), x])
    return stiefel.nearest_rotations(np.swapaxes(X.reshape(n, d, d), 1, 2))


def round_solution(problem: SESyncProblem, V: np.ndarray) -> np.ndarray:
    """Project the rank-r solution to SO(d)^n: top-d singular subspace, then the better sign."""
    d = problem.d
    _, U = np.linalg.eigh(np.einsum("ndr,nds->rs", V, V))
    Ud = U[:, ::-1][:, :d]
    best, best_cost = None, np.inf
    for sign in (1.0, -1.0):
        Us = Ud.copy()
        Us[:, -1] *= sign
        R = stiefel.nearest_rotations(np.swapaxes(V @ Us, 1, 2))
        Vr = np.swapaxes(R, 1, 2)
        cost = problem.cost(Vr)
        if cost < best_cost:
            best, best_cost = R, cost
    assert best is not None, "the rounded costs are finite"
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
    """Z -> (L + lambda I)^-1 Z on (n, d, r) arrays (projected to the tangent space by RTR)."""
    lu = problem.rotation_factor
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
        if cert.direction is None:  # the eigenvalue test passed but the bound did not
            break
        V = _escape(
            problem, res.V, res.cost, cert.direction, opts.rtr.grad_norm_tol * problem.scale
        )
        r += 1

    t0 = time.perf_counter()
    R = round_solution(problem, res.V)
    t = problem.translations(R)
    objective = problem.cost(np.swapaxes(R, 1, 2))
    cert.certified = cert.proves(objective)  # of the rounded estimate, not the relaxation's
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
