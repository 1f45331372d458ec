"""Robust estimation: graduated non-convexity, maximum clique and the estimators built on them.

- :func:`gnc` — GNC with truncated least squares or Geman-McClure over any weighted solver;
- :func:`max_clique` — exact (branch and bound) or verified heuristic maximum clique;
- :func:`register` — TEASER-style robust registration (scale, rotation, translation);
- :func:`robust_rotation_averaging` — GNC around chordal rotation averaging.
"""

from chimera.gnc.core import GncResult, gm_weights, gnc, initial_mu, tls_weights
from chimera.gnc.max_clique import (
    CliqueResult,
    adjacency_from_edges,
    core_numbers,
    greedy_clique,
    is_clique,
    max_clique,
)
from chimera.gnc.registration import (
    RegistrationResult,
    interval_voting,
    register,
    weighted_horn_rotation,
    weighted_umeyama,
)
from chimera.gnc.rotation_averaging import (
    average_rotations,
    chordal_bound,
    chordal_residuals,
    chordal_rotation_averaging,
    robust_rotation_averaging,
)

__all__ = [
    "CliqueResult",
    "GncResult",
    "RegistrationResult",
    "adjacency_from_edges",
    "average_rotations",
    "chordal_bound",
    "chordal_residuals",
    "chordal_rotation_averaging",
    "core_numbers",
    "gm_weights",
    "gnc",
    "greedy_clique",
    "initial_mu",
    "interval_voting",
    "is_clique",
    "max_clique",
    "register",
    "robust_rotation_averaging",
    "tls_weights",
    "weighted_horn_rotation",
    "weighted_umeyama",
]
