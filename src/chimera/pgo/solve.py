"""One entry point for every pose-graph solver, each result scored and certified the same way."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from chimera.core.pose_graph import PoseGraph
from chimera.errors import SolverError
from chimera.pgo.gtsam_solvers import solve_gtsam
from chimera.pgo.objective import sesync_objective
from chimera.pgo.sesync import stiefel
from chimera.pgo.sesync.certificate import Certificate, verify
from chimera.pgo.sesync.problem import SESyncProblem, check_connected
from chimera.pgo.sesync.solver import (
    SESyncOptions,
    chordal_rotations,
    single_threaded_blas,
    solve_sesync,
)

SOLVERS = ("sesync", "gtsam-lm", "gtsam-gn")
INITS = ("chordal", "odometry")


@dataclass
class OptimalityBound:
    """What the certificate proves about an estimate (see :func:`certify`)."""

    certified: bool
    lambda_min: float
    lower_bound: float  # no pose graph estimate can have a smaller F
    duality_gap: float  # F(estimate) - tr(Lambda)
    suboptimality_bound: float  # F(estimate) - lower_bound >= F(estimate) - F*


@dataclass
class PgoResult:
    """An optimised estimate with its SE-Sync objective and optimality certificate.

    ``certified`` is the certificate's test (S = Q - Lambda + eta I positive definite at the
    estimate, eta = 1e-3 as in the reference); what it proves is ``suboptimality_bound``:
    F(estimate) - F* <= suboptimality_bound, with F* the global optimum.
    """

    solver: str
    init: str
    rotations: np.ndarray  # (n, d, d)
    translations: np.ndarray  # (n, d)
    objective: float  # SE-Sync objective F of this estimate
    certified: bool
    suboptimality_bound: float
    duality_gap: float
    lower_bound: float
    lambda_min: float
    rank: int
    iterations: int
    time_s: float  # solver wall time
    cpu_s: float  # solver CPU time of this process (all threads): steadier on a busy machine
    times: dict[str, float] = field(default_factory=dict)

    @classmethod
    def from_bound(
        cls,
        solver: str,
        init: str,
        rotations: np.ndarray,
        translations: np.ndarray,
        objective: float,
        bound: OptimalityBound,
        rank: int,
        iterations: int,
        time_s: float,
        cpu_s: float,
        times: dict[str, float],
    ) -> PgoResult:
        return cls(
            solver, init, rotations, translations, objective, bound.certified,
            bound.suboptimality_bound, bound.duality_gap, bound.lower_bound, bound.lambda_min,
            rank, iterations, time_s, cpu_s, times,
        )  # fmt: skip

    def to_graph(self, graph: PoseGraph) -> PoseGraph:
        """The input graph with this estimate as its vertices."""
        return graph.with_estimate(self.rotations, self.translations)


def _bound(cert: Certificate, objective: float, n: int, d: int) -> OptimalityBound:
    # tr(Q Z) = tr(S Z) + tr(Lambda Z) >= lambda_min * tr(Z) + tr(Lambda) for every feasible Z
    lower = cert.dual_value + n * d * min(cert.lambda_min, 0.0)
    return OptimalityBound(
        certified=cert.certified,
        lambda_min=cert.lambda_min,
        lower_bound=lower,
        duality_gap=objective - cert.dual_value,
        suboptimality_bound=objective - lower,
    )


def certify(
    graph: PoseGraph,
    rotations: np.ndarray,
    translations: np.ndarray,
    eta: float = 1e-3,
    problem: SESyncProblem | None = None,
) -> OptimalityBound:
    """Check any estimate for global optimality with SE-Sync's certificate.

    Lambda comes from the first-order conditions at the rotations; when S = Q - Lambda is
    positive semidefinite (up to ``eta``) tr(Lambda) is a lower bound on every estimate's F.
    """
    with single_threaded_blas():
        problem = problem or SESyncProblem.from_graph(graph)
        V = stiefel.lift(np.asarray(rotations, dtype=float), graph.dim)
        cert = verify(problem, V, problem.Q_product(V), eta)
    objective = sesync_objective(graph, rotations, translations)
    return _bound(cert, objective, graph.num_poses, graph.dim)


def solve(
    graph: PoseGraph,
    solver: str = "sesync",
    init: str = "chordal",
    options: SESyncOptions | None = None,
    max_iterations: int = 100,
    noise: str = "isotropic",
    certify_result: bool = True,
) -> PgoResult:
    """Optimise a pose graph with ``solver`` in {"sesync", "gtsam-lm", "gtsam-gn"}.

    ``init`` is "chordal" (rotations by chordal relaxation, then optimal translations) or
    "odometry" (the graph's own estimate). GTSAM results are certified like SE-Sync's unless
    ``certify_result`` is False (then ``certified`` is False and the bounds are NaN).
    """
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}: use one of {', '.join(SOLVERS)}")
    if init not in INITS:
        raise ValueError(f"unknown initialization {init!r}: use one of {', '.join(INITS)}")
    t_start, c_start = time.perf_counter(), time.process_time()
    if solver == "sesync":
        opts = dataclasses.replace(options or SESyncOptions(), init=init)
        out = solve_sesync(graph, opts)
        elapsed, cpu = time.perf_counter() - t_start, time.process_time() - c_start
        objective = sesync_objective(graph, out.rotations, out.translations)
        bound = _bound(out.certificate, objective, graph.num_poses, graph.dim)
        return PgoResult.from_bound(
            solver, init, out.rotations, out.translations, objective, bound, out.rank,
            out.iterations, elapsed, cpu, out.times,
        )  # fmt: skip

    problem = None
    if init == "chordal":
        problem = SESyncProblem.from_graph(graph)
        R0 = chordal_rotations(problem)
        t0 = problem.translations(R0)
    else:
        check_connected(graph, *graph.edge_index())
        R0, t0 = graph.rotations, graph.translations
    local = solve_gtsam(
        graph, R0, t0, method=solver.split("-")[1], noise=noise, max_iterations=max_iterations
    )
    elapsed, cpu = time.perf_counter() - t_start, time.process_time() - c_start
    if not (np.isfinite(local.rotations).all() and np.isfinite(local.translations).all()):
        raise SolverError(f"GTSAM {solver[6:].upper()} diverged to a non-finite estimate")
    objective = sesync_objective(graph, local.rotations, local.translations)
    times = {"solve": elapsed}
    nan = float("nan")
    bound = OptimalityBound(False, nan, nan, nan, nan)
    if certify_result:
        t_c = time.perf_counter()
        bound = certify(graph, local.rotations, local.translations, problem=problem)
        times["certify"] = time.perf_counter() - t_c
    return PgoResult.from_bound(
        solver, init, local.rotations, local.translations, objective, bound, graph.dim,
        local.iterations, elapsed, cpu, times,
    )  # fmt: skip
