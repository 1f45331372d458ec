"""Graduated non-convexity (Yang, Antonante, Tzoumas, Carlone, RA-L 2020) over any weighted solver.

GNC turns a *non-minimal* weighted least-squares solver into a robust estimator without an initial
guess: it minimizes a surrogate of the truncated-least-squares (TLS) or Geman-McClure (GM) cost
whose non-convexity is controlled by mu, starting convex and tightening step by step, and
alternates a weighted solve with closed-form weight updates (Black-Rangarajan duality).

Residuals are divided by their noise bound ``c`` (per measurement or shared), so the maths below
runs with ``c = 1``: a measurement is an inlier when ``|r| <= c``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

T = TypeVar("T")

LOSSES = ("tls", "gm")


@dataclass
class GncResult(Generic[T]):
    """Estimate from the last weighted solve, its weights and the inlier mask (weight > 0.5)."""

    estimate: T
    weights: np.ndarray
    inliers: np.ndarray
    iterations: int
    converged: bool
    mu: float
    residuals: np.ndarray  # |r| / c at the estimate


def tls_weights(r2: np.ndarray, mu: float) -> np.ndarray:
    """TLS weights for normalized squared residuals (c = 1): 1 inside mu/(mu+1), 0 beyond
    (mu+1)/mu, and sqrt(mu(mu+1)/r2) - mu in between."""
    r2 = np.asarray(r2, dtype=float)
    lo, hi = mu / (mu + 1.0), (mu + 1.0) / mu
    with np.errstate(divide="ignore"):
        mid = np.sqrt(mu * (mu + 1.0) / np.maximum(r2, 1e-300)) - mu
    return np.where(r2 <= lo, 1.0, np.where(r2 >= hi, 0.0, np.clip(mid, 0.0, 1.0)))


def gm_weights(r2: np.ndarray, mu: float) -> np.ndarray:
    """Geman-McClure weights (c = 1): (mu / (r2 + mu))^2."""
    r2 = np.asarray(r2, dtype=float)
    return (mu / (r2 + mu)) ** 2


def initial_mu(loss: str, r2_max: float) -> float:
    """mu_0 from the largest normalized squared residual: TLS c^2/(2 r_max^2 - c^2) (so that the
    surrogate is convex over every residual); GM 2 r_max^2 / c^2."""
    if loss == "tls":
        return 1.0 / max(2.0 * r2_max - 1.0, 1e-12)
    return max(2.0 * r2_max, 1.0)


def gnc(
    solve: Callable[[np.ndarray], T],
    residuals: Callable[[T], np.ndarray],
    num_measurements: int,
    noise_bound: float | np.ndarray,
    *,
    loss: str = "tls",
    known_inliers: np.ndarray | None = None,
    mu_step: float = 1.4,
    max_iterations: int = 100,
    cost_tol: float = 1e-6,
    weight_tol: float = 1e-4,
) -> GncResult[T]:
    """Robust estimate from a weighted solver.

    ``solve(weights)`` returns the weighted least-squares estimate for weights in [0, 1] (one per
    measurement); ``residuals(estimate)`` returns the (m,) residual norms; ``noise_bound`` is the
    largest inlier residual (scalar or (m,)). ``known_inliers`` (indices or a boolean mask) keep
    weight 1 throughout. TLS multiplies mu by ``mu_step`` until the weights are binary (within
    ``weight_tol``) or the weighted cost stalls (relative change < ``cost_tol``); GM divides it down
    to 1.
    """
    if loss not in LOSSES:
        raise ValueError(f"unknown GNC loss {loss!r} (tls|gm)")
    if mu_step <= 1.0:
        raise ValueError("mu_step must be > 1")
    m = int(num_measurements)
    c2 = np.broadcast_to(np.asarray(noise_bound, dtype=float) ** 2, (m,))
    if np.any(~(c2 > 0)):
        raise ValueError("noise bounds must be positive")
    known = np.zeros(m, dtype=bool)
    if known_inliers is not None:
        ki = np.asarray(known_inliers)
        known[ki if ki.dtype != bool else np.flatnonzero(ki)] = True

    def normalized_r2(x: T) -> np.ndarray:
        r = np.asarray(residuals(x), dtype=float).reshape(m)
        return r * r / c2

    weights = np.ones(m)
    x = solve(weights)
    r2 = normalized_r2(x)
    free = ~known
    r2_max = float(r2[free].max()) if free.any() else 0.0
    if r2_max <= 1.0:  # every residual already within its bound: the LS solution is the answer
        return GncResult(x, weights, np.ones(m, bool), 0, True, np.inf, np.sqrt(r2))
    mu = initial_mu(loss, r2_max)
    prev_cost = float(np.sum(weights * r2))
    converged = False
    it = 0
    for it in range(1, max_iterations + 1):  # noqa: B007 - the count is reported
        weights = tls_weights(r2, mu) if loss == "tls" else gm_weights(r2, mu)
        weights[known] = 1.0
        x = solve(weights)
        r2 = normalized_r2(x)
        cost = float(np.sum(weights * r2))
        stalled = abs(cost - prev_cost) <= cost_tol * max(prev_cost, 1e-12)
        if loss == "tls":
            binary = np.all((weights <= weight_tol) | (weights >= 1.0 - weight_tol))
            if binary or stalled:
                converged = True
                break
            mu *= mu_step
        else:
            if mu <= 1.0:
                converged = True
                break
            mu = max(1.0, mu / mu_step)
        prev_cost = cost
    return GncResult(x, weights, weights > 0.5, it, converged, mu, np.sqrt(r2))
