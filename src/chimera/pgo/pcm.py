"""Pairwise consistency maximization (Mangelson, Dominic, Eustice, Vasudevan, ICRA 2018).

Incremental, as in Kimera-RPGO: odometry arrives as chains (one per robot: edges between
consecutive vertex ids), loop-closure candidates arrive one at a time, and each new candidate adds a
row to a consistency matrix. The accepted set is the maximum clique of that matrix (one clique per
pair of chains, as loops between different chain pairs never close a cycle together), computed by
the exact solver of :mod:`chimera.gnc.max_clique`, which always returns a valid clique.

Tests, on the Mahalanobis norm of a cycle error with first-order covariance propagation:

- *odometry consistency* of loop i→j: ``X_i Z_ij X_j^-1`` against the identity, where X is dead
  reckoning along the chain;
- *pairwise consistency* of loops a→b and c→d: ``(X_c Z_cd X_d^-1)(X_a Z_ab X_b^-1)^-1``, i.e. the
  cycle a→c (odometry), c→d (loop), d→b (odometry), b→a (loop).

All errors are expressed in the chain's world frame, where odometry noise accumulates additively
(``w_k = sum_{m<=k} Ad(X_m) n_m``), so the covariance of any odometry segment is a difference of
prefix sums and a pairwise test costs O(1). Tangent vectors are ordered like g2o information,
translation first: ``[v, omega]``. Thresholds are chi-square quantiles at a configurable
probability, or raw Mahalanobis distances (Kimera-RPGO's convention) when given explicitly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chimera.core.geometry import adjoint, invert_pose, make_pose, se_log
from chimera.gnc.max_clique import max_clique
from chimera.pgo.config import PcmConfig


def mahalanobis2(xi: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Batched xi^T cov^-1 xi; inf where cov is singular."""
    try:
        sol = np.linalg.solve(cov, xi[..., None])[..., 0]
    except np.linalg.LinAlgError:
        sol = np.stack([np.linalg.lstsq(c, x, rcond=None)[0] for c, x in zip(cov, xi, strict=True)])
        sol[np.linalg.matrix_rank(cov) < cov.shape[-1]] = np.inf
    return np.sum(xi * sol, axis=-1)


def _segment(S: np.ndarray, slot_x, pos_x, slot_y, pos_y) -> np.ndarray:
    """Covariance of w_x - w_y along one chain: the prefix-sum difference, later minus earlier."""
    later = (pos_x >= pos_y)[:, None, None]
    return np.where(later, S[slot_x] - S[slot_y], S[slot_y] - S[slot_x])


def pairwise_distances2(
    P: np.ndarray, Q: np.ndarray, loops: dict[str, np.ndarray], S: np.ndarray
) -> np.ndarray:
    """Squared Mahalanobis norm of the cycle a→c→d→b→a of loops a→b = P[n] and c→d = Q[n]
    (which join the same pair of chains)."""
    L, C = loops["L"], loops["C"]
    xi = se_log(L[Q] @ invert_pose(L[P]))
    cov = C[P] + C[Q]
    fs, ts, fp, tp = loops["from_slot"], loops["to_slot"], loops["from_pos"], loops["to_pos"]
    same = loops["same"][Q]
    if same.any():
        # cycle noise w_c - w_a + w_b - w_d: each odometry edge counts with the summed signs of the
        # endpoints at or beyond it
        q, p = Q[same], P[same]
        pos = np.stack([fp[q], fp[p], tp[p], tp[q]], axis=1)
        slot = np.stack([fs[q], fs[p], ts[p], ts[q]], axis=1)
        order = np.argsort(pos, axis=1, kind="stable")
        slot = np.take_along_axis(slot, order, axis=1)
        sgn = np.array([1.0, -1.0, 1.0, -1.0])[order]
        coef = np.cumsum(sgn[:, ::-1], axis=1)[:, ::-1]  # coef[:, r] = sum of signs r..3
        acc = np.zeros((len(q), *cov.shape[1:]))
        for r in range(1, 4):
            acc += coef[:, r, None, None] ** 2 * (S[slot[:, r]] - S[slot[:, r - 1]])
        cov[same] += acc
    if (~same).any():
        # different chains A (from) and B (to) are independent: w_c - w_a and Ad(L_q)(w_b - w_d)
        q, p = Q[~same], P[~same]
        segA = _segment(S, fs[q], fp[q], fs[p], fp[p])
        segB = _segment(S, ts[p], tp[p], ts[q], tp[q])
        Ad = adjoint(L[q])
        cov[~same] += segA + Ad @ segB @ np.swapaxes(Ad, 1, 2)
    return mahalanobis2(xi, cov)


# --- incremental PCM ------------------------------------------------------------------------


@dataclass
class PcmSolution:
    """Loop indices (in the order they were added) accepted and rejected, and why."""

    accepted: np.ndarray
    rejected: np.ndarray
    odometry_consistent: np.ndarray  # (num_loops,) bool
    optimal: bool  # every clique proven maximum


class _Growable:
    """An array that doubles its capacity along axis 0."""

    def __init__(self, shape: tuple[int, ...], dtype: type = float):
        self.data: np.ndarray = np.zeros((16, *shape), dtype=dtype)
        self.size = 0

    def append(self, value: np.ndarray | float | int) -> None:
        if self.size == len(self.data):
            self.data = np.concatenate([self.data, np.zeros_like(self.data)])
        self.data[self.size] = value
        self.size += 1

    @property
    def view(self) -> np.ndarray:
        return self.data[: self.size]


class Pcm:
    """Incremental PCM over one or more odometry chains (robots).

    Vertex ids are integers (GTSAM symbol keys are fine); odometry is an edge between consecutive
    ids ``i → i + 1`` and starts a new chain when ``i`` is unknown. Loops may be added whenever both
    endpoints exist; :meth:`solve` returns the maximum consistent set so far.
    """

    def __init__(self, dim: int, config: PcmConfig | None = None):
        if dim not in (2, 3):
            raise ValueError(f"dim must be 2 or 3, got {dim}")
        self.dim = dim
        self.k = 3 if dim == 2 else 6
        self.config = config or PcmConfig()
        self.odom_thr2, self.loop_thr2 = self.config.squared_thresholds(dim)
        h = dim + 1
        # per vertex
        self._slot: dict[int, int] = {}
        self._chain_of_slot = _Growable((), np.int64)
        self._pos_of_slot = _Growable((), np.int64)
        self._X = _Growable((h, h))
        self._S = _Growable((self.k, self.k))
        self._chain_end: dict[int, int] = {}  # chain id -> last vertex id
        # per loop
        self._L = _Growable((h, h))
        self._C = _Growable((self.k, self.k))
        self._ints = {
            name: _Growable((), np.int64)
            for name in ("from_slot", "to_slot", "from_pos", "to_pos", "group")
        }
        self._same = _Growable((), np.bool_)
        self._active = _Growable((), np.bool_)
        self._odom_d2 = _Growable(())
        self._groups: dict[tuple[int, int], int] = {}
        self._adj = np.zeros((16, 16), dtype=bool)

    # vertices and odometry

    def _new_vertex(self, vid: int, chain: int, pos: int, X: np.ndarray, S: np.ndarray) -> None:
        self._slot[vid] = self._X.size
        self._chain_of_slot.append(chain)
        self._pos_of_slot.append(pos)
        self._X.append(X)
        self._S.append(S)
        self._chain_end[chain] = vid

    def add_odometry(
        self, i: int, j: int, R: np.ndarray, t: np.ndarray, information: np.ndarray
    ) -> None:
        """Odometry ``i → j = i + 1`` (measurement of pose j in frame i, g2o-order information)."""
        i, j = int(i), int(j)
        if j != i + 1:
            raise ValueError(f"odometry must join consecutive ids, got {i} -> {j}")
        if j in self._slot:
            raise ValueError(f"vertex {j} already has odometry")
        if i not in self._slot:
            chain = len(self._chain_end)
            self._new_vertex(i, chain, 0, np.eye(self.dim + 1), np.zeros((self.k, self.k)))
        si = self._slot[i]
        chain = int(self._chain_of_slot.data[si])
        if self._chain_end[chain] != i:
            raise ValueError(f"odometry {i} -> {j} does not extend the end of its chain")
        Xj = self._X.data[si] @ make_pose(np.asarray(R, float), np.asarray(t, float))
        Ad = adjoint(Xj)
        S = self._S.data[si] + Ad @ np.linalg.inv(np.asarray(information, float)) @ Ad.T
        self._new_vertex(j, chain, int(self._pos_of_slot.data[si]) + 1, Xj, S)

    def add_vertex(self, vid: int) -> None:
        """A vertex without odometry (e.g. the first of a chain that has no edges yet)."""
        if int(vid) not in self._slot:
            chain = len(self._chain_end)
            self._new_vertex(int(vid), chain, 0, np.eye(self.dim + 1), np.zeros((self.k, self.k)))

    # loops

    @property
    def num_loops(self) -> int:
        return self._L.size

    def _append_loop(
        self, i: int, j: int, R: np.ndarray, t: np.ndarray, information: np.ndarray
    ) -> bool:
        for v in (i, j):
            if int(v) not in self._slot:
                raise ValueError(f"loop closure to unknown vertex {v}")
        Z = make_pose(np.asarray(R, float), np.asarray(t, float))
        cov = np.linalg.inv(np.asarray(information, float))
        si, sj = self._slot[int(i)], self._slot[int(j)]
        ci, cj = int(self._chain_of_slot.data[si]), int(self._chain_of_slot.data[sj])
        if ci > cj:  # orient inter-chain loops from the lower chain id: Z^-1, Ad(Z) cov Ad(Z)^T
            AdZ = adjoint(Z)
            cov = AdZ @ cov @ AdZ.T
            Z = invert_pose(Z)
            si, sj, ci, cj = sj, si, cj, ci
        Xi, Xj = self._X.data[si], self._X.data[sj]
        L = Xi @ Z @ invert_pose(Xj)
        AdXZ = adjoint(Xi @ Z)
        C = AdXZ @ cov @ AdXZ.T
        same = ci == cj
        d2 = np.nan  # no odometry cycle between different chains
        if same:
            pi, pj = self._pos_of_slot.data[si], self._pos_of_slot.data[sj]
            seg = _segment(
                self._S.data, np.array([sj]), np.array([pj]), np.array([si]), np.array([pi])
            )
            d2 = float(mahalanobis2(se_log(L[None]), seg + C[None])[0])
        ok = not (d2 > self.odom_thr2)
        self._L.append(L)
        self._C.append(C)
        group = self._groups.setdefault((ci, cj), len(self._groups))
        for name, val in (
            ("from_slot", si),
            ("to_slot", sj),
            ("from_pos", self._pos_of_slot.data[si]),
            ("to_pos", self._pos_of_slot.data[sj]),
            ("group", group),
        ):
            self._ints[name].append(val)
        self._same.append(same)
        self._active.append(ok)
        self._odom_d2.append(d2)
        q = self.num_loops
        if q > len(self._adj):
            cap = max(2 * len(self._adj), q)
            adj = np.zeros((cap, cap), dtype=bool)
            adj[: q - 1, : q - 1] = self._adj[: q - 1, : q - 1]
            self._adj = adj
        return bool(ok)

    def pairwise_distances(self, P: np.ndarray, Q: np.ndarray) -> np.ndarray:
        """Mahalanobis distances of the pairwise cycles of loops P[n], Q[n] (NaN when the two loops
        join different pairs of chains), for diagnostics and threshold tuning."""
        P, Q = np.asarray(P, dtype=np.int64), np.asarray(Q, dtype=np.int64)
        group = self._ints["group"].view
        d2 = np.full(len(P), np.nan)
        ok = group[P] == group[Q]
        d2[ok] = pairwise_distances2(P[ok], Q[ok], self._loops(), self._S.view)
        return np.sqrt(d2)

    def _loops(self) -> dict[str, np.ndarray]:
        views = {name: g.view for name, g in self._ints.items()}
        views.update(L=self._L.view, C=self._C.view, same=self._same.view)
        return views

    def _test_pairs(self, P: np.ndarray, Q: np.ndarray, chunk: int = 50_000) -> None:
        """Fill the consistency matrix for the candidate pairs (P[n], Q[n])."""
        loops = self._loops()
        active, group = self._active.view, loops["group"]
        keep = active[P] & active[Q] & (group[P] == group[Q])
        P, Q = P[keep], Q[keep]
        for start in range(0, len(P), chunk):
            p, q = P[start : start + chunk], Q[start : start + chunk]
            if self.loop_thr2 == np.inf:
                ok = np.ones(len(p), dtype=bool)
            else:
                ok = pairwise_distances2(p, q, loops, self._S.view) <= self.loop_thr2
            self._adj[p[ok], q[ok]] = True
            self._adj[q[ok], p[ok]] = True

    def add_loop(
        self, i: int, j: int, R: np.ndarray, t: np.ndarray, information: np.ndarray
    ) -> bool:
        """Add candidate ``i → j`` and test it against every earlier candidate; returns whether it
        passed the odometry check."""
        ok = self._append_loop(i, j, R, t, information)
        q = self.num_loops - 1
        if ok and q:
            self._test_pairs(np.arange(q), np.full(q, q))
        return ok

    def add_loops(
        self, i: np.ndarray, j: np.ndarray, R: np.ndarray, t: np.ndarray, information: np.ndarray
    ) -> np.ndarray:
        """Add a batch of candidates (same result as one :meth:`add_loop` each, but the pairwise
        tests run in large vectorized chunks); returns the odometry-check outcomes."""
        first = self.num_loops
        ok = np.array(
            [self._append_loop(*args) for args in zip(i, j, R, t, information, strict=True)],
            dtype=bool,
        )
        # every new loop against every earlier loop (old ones and new ones before it), in blocks
        # of about ``chunk`` pairs to bound memory
        chunk = 200_000
        q = first
        while q < self.num_loops:
            q_end = q + 1
            while q_end < self.num_loops and (q_end - q + 1) * q_end <= chunk:
                q_end += 1
            qs = np.arange(q, q_end)
            Q = np.repeat(qs, qs)
            P = np.arange(len(Q)) - np.repeat(np.cumsum(qs) - qs, qs)
            self._test_pairs(P, Q)
            q = q_end
        return ok

    @property
    def consistency(self) -> np.ndarray:
        """The symmetric (num_loops, num_loops) pairwise-consistency matrix (a copy)."""
        q = self.num_loops
        return self._adj[:q, :q].copy()

    @property
    def odometry_consistent(self) -> np.ndarray:
        return self._active.view.copy()

    @property
    def odometry_distances(self) -> np.ndarray:
        """Mahalanobis distance of each loop's odometry cycle (NaN between different chains)."""
        return np.sqrt(self._odom_d2.view)

    def solve(self) -> PcmSolution:
        """Maximum clique of the consistency graph per chain pair, among odometry-consistent
        loops."""
        q = self.num_loops
        active = self._active.view
        group = self._ints["group"].view
        accepted: list[np.ndarray] = []
        optimal = True
        for g in range(len(self._groups)):
            members = np.flatnonzero(active & (group == g))
            if len(members) == 0:
                continue
            res = max_clique(
                self._adj[np.ix_(members, members)],
                method=self.config.clique_method,
                time_limit=self.config.clique_time_limit,
            )
            optimal &= res.optimal
            accepted.append(members[res.members])
        acc = np.sort(np.concatenate(accepted)) if accepted else np.zeros(0, np.int64)
        rejected = np.setdiff1d(np.arange(q), acc)
        return PcmSolution(acc, rejected, active.copy(), bool(optimal))
