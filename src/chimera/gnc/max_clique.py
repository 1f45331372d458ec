"""Maximum clique that is always a valid clique: exact branch and bound plus a verified heuristic.

PCM (pose-graph loop closures) and TEASER-style registration both reduce outlier rejection to a
maximum clique of a consistency graph. Kimera-RPGO's greedy heuristic returns sets with duplicates
or non-adjacent members once outliers are mutually connected; here every result is checked with
:func:`is_clique` before it is returned, members are tracked explicitly, and the exact solver is the
default.

The exact solver is bitset branch and bound with greedy-colouring bounds (Tomita's MCQ/MCS family,
San Segundo's BBMC bit-parallel form), on Python integers as bitsets, after k-core pruning seeded by
the heuristic's lower bound.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CliqueResult:
    """``members``: sorted vertex indices; ``optimal``: proven maximum (False only when the exact
    search hit its node budget and fell back to the best clique found so far)."""

    members: np.ndarray
    optimal: bool
    nodes: int = 0


def adjacency_from_edges(n: int, edges: np.ndarray) -> np.ndarray:
    """Symmetric boolean (n, n) adjacency from an (m, 2) edge list, without self loops."""
    A = np.zeros((n, n), dtype=bool)
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    A[edges[:, 0], edges[:, 1]] = True
    A[edges[:, 1], edges[:, 0]] = True
    np.fill_diagonal(A, False)
    return A


def _as_adjacency(adjacency: np.ndarray) -> np.ndarray:
    A = np.asarray(adjacency, dtype=bool)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"adjacency must be square, got shape {A.shape}")
    A = A | A.T  # a new array: the caller's matrix is left alone
    np.fill_diagonal(A, False)
    return A


def is_clique(adjacency: np.ndarray, members: Sequence[int] | np.ndarray) -> bool:
    """True when ``members`` are distinct, in range and pairwise adjacent."""
    A = np.asarray(adjacency, dtype=bool)
    m = np.asarray(members, dtype=np.int64).ravel()
    if len(m) == 0:
        return True
    if m.min() < 0 or m.max() >= A.shape[0] or len(np.unique(m)) != len(m):
        return False
    sub = A[np.ix_(m, m)] | A[np.ix_(m, m)].T
    return bool(sub.sum() == len(m) * (len(m) - 1) - np.trace(sub))


def core_numbers(A: np.ndarray) -> np.ndarray:
    """k-core number of every vertex: a clique of size k needs core number >= k-1.

    Peels, for k = 0, 1, ..., every vertex whose remaining degree is <= k, a whole batch at a time
    (vectorized), which yields exactly the k-core decomposition.
    """
    n = A.shape[0]
    Ai = A.astype(np.int32)
    deg = Ai.sum(axis=1)
    core = np.zeros(n, dtype=np.int64)
    alive = np.ones(n, dtype=bool)
    k = 0
    while alive.any():
        batch = alive & (deg <= k)
        if not batch.any():
            k = int(deg[alive].min())
            continue
        core[batch] = k
        alive &= ~batch
        deg -= Ai[:, batch].sum(axis=1)
    return core


def greedy_clique(A: np.ndarray, core: np.ndarray | None = None, starts: int = 64) -> np.ndarray:
    """Fast heuristic: grow a clique from each of the highest-core vertices, always adding the
    candidate with the most neighbours among the remaining candidates. Verified before return."""
    A = _as_adjacency(A)
    n = A.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    if core is None:
        core = core_numbers(A)
    deg = A.sum(axis=1)
    order = np.lexsort((-deg, -core))
    best: list[int] = [int(order[0])]
    for v in order[: min(starts, n)]:
        if core[v] + 1 <= len(best):
            break
        clique = [int(v)]
        cand = np.flatnonzero(A[v] & (core >= len(best)))
        inner = A[np.ix_(cand, cand)].sum(axis=1)  # neighbours of each candidate among candidates
        while len(cand):
            k = int(np.argmax(inner))
            u = int(cand[k])
            clique.append(u)
            stay = A[u, cand]
            gone = cand[~stay]
            cand, inner = cand[stay], inner[stay]
            inner = inner - A[np.ix_(cand, gone)].sum(axis=1)  # gone includes u itself
        if len(clique) > len(best):
            best = clique
    members = np.array(sorted(best), dtype=np.int64)
    if not is_clique(A, members):  # pragma: no cover - guards the invariant, never expected
        raise AssertionError("greedy_clique produced a non-clique")
    return members


class _BranchAndBound:
    """Bit-parallel branch and bound; vertices relabelled so that bit i is the i-th vertex of a
    degeneracy order (high-core vertices first, which keeps colour bounds tight)."""

    def __init__(self, nbrs: list[int], lower_bound: int, node_limit: int, deadline: float):
        self.nbrs = nbrs
        self.deadline = deadline
        self.best: list[int] = []
        self.best_size = lower_bound  # only cliques larger than this are of interest
        self.node_limit = node_limit
        self.nodes = 0
        self.aborted = False

    def colour_sort(self, P: int, kmin: int) -> tuple[list[int], list[int]]:
        """Greedy sequential colouring of P; returns the vertices with colour >= kmin (in colour
        order) and their colours: the branching list of BBMC."""
        order: list[int] = []
        colours: list[int] = []
        U = P
        k = 0
        nbrs = self.nbrs
        while U:
            k += 1
            Q = U
            while Q:
                low = Q & -Q
                v = low.bit_length() - 1
                Q &= ~nbrs[v]
                Q ^= low
                U ^= low
                if k >= kmin:
                    order.append(v)
                    colours.append(k)
        return order, colours

    def expand(self, clique: list[int], P: int) -> None:
        self.nodes += 1
        if self.nodes > self.node_limit or (
            self.nodes % 1024 == 0 and time.perf_counter() > self.deadline
        ):
            self.aborted = True
            return
        kmin = self.best_size - len(clique) + 1
        order, colours = self.colour_sort(P, kmin)
        for idx in range(len(order) - 1, -1, -1):
            if len(clique) + colours[idx] <= self.best_size or self.aborted:
                return
            v = order[idx]
            clique.append(v)
            newP = P & self.nbrs[v]
            if newP:
                self.expand(clique, newP)
            elif len(clique) > self.best_size:
                self.best = list(clique)
                self.best_size = len(clique)
            clique.pop()
            P &= ~(1 << v)


def max_clique(
    adjacency: np.ndarray,
    *,
    method: str = "exact",
    node_limit: int = 200_000,
    time_limit: float = 10.0,
) -> CliqueResult:
    """Maximum clique of an undirected graph given as a symmetric boolean adjacency matrix.

    ``method="exact"`` proves optimality unless ``node_limit`` branch-and-bound nodes or
    ``time_limit`` seconds are exceeded (then ``optimal`` is False and the best clique found is
    returned); ``"heuristic"`` returns the greedy clique only. Either way the result is verified
    to be a clique.
    """
    if method not in ("exact", "heuristic"):
        raise ValueError(f"unknown max-clique method {method!r} (exact|heuristic)")
    A = _as_adjacency(adjacency)
    n = A.shape[0]
    if n == 0:
        return CliqueResult(np.zeros(0, dtype=np.int64), True)
    core = core_numbers(A)
    lower = greedy_clique(A, core)
    if method == "heuristic":
        return CliqueResult(lower, bool(len(lower) == core.max() + 1))
    if len(lower) == core.max() + 1:  # the core bound is met: already maximum
        return CliqueResult(lower, True)

    keep = np.flatnonzero(core >= len(lower))  # only these can be in a larger clique
    keep = keep[np.lexsort((-A[np.ix_(keep, keep)].sum(axis=1), -core[keep]))]
    packed = np.packbits(A[np.ix_(keep, keep)], axis=1, bitorder="little")
    nbrs = [int.from_bytes(row.tobytes(), "little") for row in packed]
    bb = _BranchAndBound(nbrs, len(lower), node_limit, time.perf_counter() + time_limit)
    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(max(limit, 2 * len(keep) + 200))  # recursion depth = clique size
    try:
        bb.expand([], (1 << len(keep)) - 1)
    finally:
        sys.setrecursionlimit(limit)
    best = keep[bb.best] if bb.best else lower
    members = np.array(sorted(int(v) for v in best), dtype=np.int64)
    if not is_clique(A, members):  # pragma: no cover - guards the invariant, never expected
        raise AssertionError("max_clique produced a non-clique")
    return CliqueResult(members, not bb.aborted, bb.nodes)
