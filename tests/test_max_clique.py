"""Maximum clique: always a valid clique, and maximum (checked against brute force)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from chimera.gnc import adjacency_from_edges, core_numbers, greedy_clique, is_clique, max_clique


def random_graph(n: int, p: float, rng: np.random.Generator) -> np.ndarray:
    A = np.triu(rng.random((n, n)) < p, 1)
    return A | A.T


def brute_force_clique_number(A: np.ndarray) -> int:
    n = len(A)
    for k in range(n, 0, -1):
        for c in itertools.combinations(range(n), k):
            if all(A[a, b] for a, b in itertools.combinations(c, 2)):
                return k
    return 0


def bron_kerbosch_clique_number(A: np.ndarray) -> int:
    """Independent exact check: Bron-Kerbosch with pivoting, enumerating maximal cliques."""
    nbrs = [set(np.flatnonzero(row).tolist()) for row in A]
    best = 0

    def expand(size: int, P: set[int], X: set[int]) -> None:
        nonlocal best
        if not P and not X:
            best = max(best, size)
            return
        pivot = max(P | X, key=lambda u: len(nbrs[u] & P))
        for v in list(P - nbrs[pivot]):
            expand(size + 1, P & nbrs[v], X & nbrs[v])
            P.remove(v)
            X.add(v)

    expand(0, set(range(len(A))), set())
    return best


def test_exact_matches_brute_force_on_small_random_graphs():
    rng = np.random.default_rng(0)
    for _ in range(150):
        n = int(rng.integers(1, 14))
        A = random_graph(n, float(rng.uniform(0.1, 0.9)), rng)
        res = max_clique(A)
        assert is_clique(A, res.members)
        assert res.optimal
        assert len(res.members) == brute_force_clique_number(A) == bron_kerbosch_clique_number(A)
        assert len(greedy_clique(A)) <= len(res.members)


@pytest.mark.parametrize("p_outlier_edge", [0.05, 0.2, 0.5])
def test_kimera_rpgo_failure_mode_is_handled(p_outlier_edge):
    """5-25 mutually consistent inliers plus <= 19 outliers whose edges exist with probability p:
    Kimera-RPGO's heuristic returns invalid sets in 28-85 % of these cases."""
    rng = np.random.default_rng(int(p_outlier_edge * 100))
    for _ in range(60):
        n_in, n_out = int(rng.integers(5, 26)), int(rng.integers(0, 20))
        n = n_in + n_out
        perm = rng.permutation(n)
        inl, out = perm[:n_in], np.zeros(n, bool)
        out[perm[n_in:]] = True
        A = random_graph(n, p_outlier_edge, rng) & (out[:, None] | out[None, :])
        A[np.ix_(inl, inl)] = True
        np.fill_diagonal(A, False)
        for method in ("exact", "heuristic"):
            members = max_clique(A, method=method).members
            assert is_clique(A, members)
            assert len(np.unique(members)) == len(members)
        exact = max_clique(A).members
        assert len(exact) >= n_in
        assert len(exact) == bron_kerbosch_clique_number(A)


def test_is_clique_rejects_duplicates_non_adjacent_and_out_of_range():
    A = adjacency_from_edges(4, np.array([[0, 1], [1, 2], [0, 2], [2, 3]]))
    assert is_clique(A, [0, 1, 2])
    assert not is_clique(A, [0, 1, 1])
    assert not is_clique(A, [0, 1, 3])
    assert not is_clique(A, [0, 7])
    assert is_clique(A, [])


def test_core_numbers_of_a_known_graph():
    # a 4-clique {0,1,2,3} with a pendant path 3-4-5
    edges = [(a, b) for a, b in itertools.combinations(range(4), 2)] + [(3, 4), (4, 5)]
    A = adjacency_from_edges(6, np.array(edges))
    np.testing.assert_array_equal(core_numbers(A), [3, 3, 3, 3, 1, 1])


def test_budget_exhaustion_still_returns_a_valid_clique():
    rng = np.random.default_rng(3)
    A = random_graph(150, 0.7, rng)
    res = max_clique(A, node_limit=10)
    assert not res.optimal
    assert is_clique(A, res.members)
    assert len(res.members) >= 5


def test_large_structured_graph_is_fast_and_exact():
    """A PCM-like graph: 400 inliers all consistent, 600 outliers in consistent clusters."""
    rng = np.random.default_rng(4)
    n = 1000
    A = random_graph(n, 0.05, rng)
    A[:400, :400] = True
    for start in range(400, 1000, 20):
        A[start : start + 20, start : start + 20] = True
    np.fill_diagonal(A, False)
    res = max_clique(A)
    assert res.optimal and is_clique(A, res.members)
    np.testing.assert_array_equal(res.members, np.arange(400))
