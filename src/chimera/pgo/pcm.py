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

import numba
import numpy as np
from pydantic import Field
from scipy.stats import chi2

from chimera.config import Section
from chimera.gnc.max_clique import max_clique


class PcmConfig(Section):
    """PCM thresholds. A raw ``*_threshold`` (Mahalanobis distance) overrides the probability;
    a negative threshold disables that test, as in Kimera-RPGO."""

    odom_probability: float = Field(0.999999, gt=0.0, lt=1.0)
    loop_probability: float = Field(0.999999, gt=0.0, lt=1.0)
    odom_threshold: float | None = None
    loop_threshold: float | None = None
    clique_method: str = Field("exact", pattern="^(exact|heuristic)$")
    clique_time_limit: float = Field(10.0, gt=0.0)

    def squared_thresholds(self, dim: int) -> tuple[float, float]:
        """(odometry, loop) thresholds on the squared Mahalanobis distance; inf disables."""
        dof = 3 if dim == 2 else 6

        def one(raw: float | None, prob: float) -> float:
            if raw is None:
                return float(chi2.ppf(prob, dof))
            return np.inf if raw < 0 else float(raw) ** 2

        return one(self.odom_threshold, self.odom_probability), one(
            self.loop_threshold, self.loop_probability
        )


# --- Lie-group helpers (homogeneous matrices, tangent [v, omega]) -----------------------------


def to_homogeneous(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    d = R.shape[-1]
    T = np.zeros(R.shape[:-2] + (d + 1, d + 1))
    T[..., :d, :d] = R
    T[..., :d, d] = t
    T[..., d, d] = 1.0
    return T


def adjoint(T: np.ndarray) -> np.ndarray:
    """Adjoint of SE(2)/SE(3) elements (..., d+1, d+1) for tangent order [v, omega]."""
    d = T.shape[-1] - 1
    R, t = T[..., :d, :d], T[..., :d, d]
    k = 3 if d == 2 else 6
    A = np.zeros(T.shape[:-2] + (k, k))
    if d == 2:
        A[..., :2, :2] = R
        A[..., 0, 2] = t[..., 1]
        A[..., 1, 2] = -t[..., 0]
        A[..., 2, 2] = 1.0
    else:
        tx = np.zeros(T.shape[:-2] + (3, 3))
        tx[..., 0, 1], tx[..., 0, 2] = -t[..., 2], t[..., 1]
        tx[..., 1, 0], tx[..., 1, 2] = t[..., 2], -t[..., 0]
        tx[..., 2, 0], tx[..., 2, 1] = -t[..., 1], t[..., 0]
        A[..., :3, :3] = R
        A[..., :3, 3:] = tx @ R
        A[..., 3:, 3:] = R
    return A


@numba.njit(cache=True)
def _log_se3(T: np.ndarray) -> np.ndarray:
    R = T[:3, :3]
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    c = min(1.0, max(-1.0, (tr - 1.0) / 2.0))
    theta = np.arccos(c)
    w = np.empty(3)
    vee = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-6:
        w[:] = 0.5 * vee * (1.0 + theta * theta / 6.0)
    elif np.pi - theta < 1e-4:
        # near pi the antisymmetric part vanishes: take the axis from (R + I) / 2 = a a^T
        k = 0
        for i in range(1, 3):
            if R[i, i] > R[k, k]:
                k = i
        a = np.empty(3)
        for i in range(3):
            a[i] = 0.5 * (R[i, k] + (1.0 if i == k else 0.0))
        a /= np.sqrt(a @ a)
        if a @ vee < 0.0:
            a = -a
        w[:] = theta * a
    else:
        w[:] = 0.5 * theta / np.sin(theta) * vee
    W = np.zeros((3, 3))
    W[0, 1], W[0, 2], W[1, 2] = -w[2], w[1], -w[0]
    W[1, 0], W[2, 0], W[2, 1] = w[2], -w[1], w[0]
    if theta < 1e-6:
        coef = 1.0 / 12.0
    else:
        coef = (1.0 - theta * np.sin(theta) / (2.0 * (1.0 - np.cos(theta)))) / (theta * theta)
    Vinv = np.eye(3) - 0.5 * W + coef * (W @ W)
    out = np.empty(6)
    out[:3] = Vinv @ np.ascontiguousarray(T[:3, 3])
    out[3:] = w
    return out


@numba.njit(cache=True)
def _log_se2(T: np.ndarray) -> np.ndarray:
    theta = np.arctan2(T[1, 0], T[0, 0])
    if abs(theta) < 1e-6:
        a = 1.0 - theta * theta / 12.0
    else:
        a = theta * np.sin(theta) / (2.0 * (1.0 - np.cos(theta)))
    b = theta / 2.0
    x, y = T[0, 2], T[1, 2]
    return np.array([a * x + b * y, -b * x + a * y, theta])


@numba.njit(cache=True)
def _log(T: np.ndarray) -> np.ndarray:
    return _log_se2(T) if T.shape[0] == 3 else _log_se3(T)


@numba.njit(cache=True)
def _adjoint_nb(T: np.ndarray) -> np.ndarray:
    d = T.shape[0] - 1
    if d == 2:
        A = np.zeros((3, 3))
        A[:2, :2] = T[:2, :2]
        A[0, 2], A[1, 2], A[2, 2] = T[1, 2], -T[0, 2], 1.0
        return A
    R = np.ascontiguousarray(T[:3, :3])
    t = T[:3, 3]
    tx = np.zeros((3, 3))
    tx[0, 1], tx[0, 2], tx[1, 2] = -t[2], t[1], -t[0]
    tx[1, 0], tx[2, 0], tx[2, 1] = t[2], -t[1], t[0]
    A = np.zeros((6, 6))
    A[:3, :3] = R
    A[:3, 3:] = tx @ R
    A[3:, 3:] = R
    return A


@numba.njit(cache=True)
def _mahalanobis2(xi: np.ndarray, cov: np.ndarray) -> float:
    """xi^T cov^-1 xi by Cholesky; inf when cov is not positive definite."""
    k = len(xi)
    Lc = np.zeros((k, k))
    for i in range(k):
        for j in range(i + 1):
            s = cov[i, j]
            for m in range(j):
                s -= Lc[i, m] * Lc[j, m]
            if i == j:
                if s <= 0.0:
                    return np.inf
                Lc[i, i] = np.sqrt(s)
            else:
                Lc[i, j] = s / Lc[j, j]
    y = np.empty(k)
    for i in range(k):
        s = xi[i]
        for m in range(i):
            s -= Lc[i, m] * y[m]
        y[i] = s / Lc[i, i]
    return float(y @ y)


@numba.njit(cache=True)
def _inverse(T: np.ndarray) -> np.ndarray:
    d = T.shape[0] - 1
    Ti = np.zeros_like(T)
    Rt = np.ascontiguousarray(T[:d, :d].T)
    Ti[:d, :d] = Rt
    Ti[:d, d] = -(Rt @ np.ascontiguousarray(T[:d, d]))
    Ti[d, d] = 1.0
    return Ti


@numba.njit(cache=True)
def _consistency_row(
    q: int,
    L: np.ndarray,
    C: np.ndarray,
    from_slot: np.ndarray,
    to_slot: np.ndarray,
    from_pos: np.ndarray,
    to_pos: np.ndarray,
    same_chain: np.ndarray,
    group: np.ndarray,
    active: np.ndarray,
    S: np.ndarray,
    threshold2: float,
    out: np.ndarray,
) -> None:
    """Pairwise test of loop q against every loop p < q; writes out[p]."""
    k = C.shape[1]
    Lq = L[q]
    for p in range(q):
        out[p] = False
        if not active[p] or group[p] != group[q]:
            continue
        xi = _log(Lq @ _inverse(L[p]))
        cov = C[q] + C[p]
        if same_chain[q]:
            # cycle noise w_c - w_a + w_b - w_d; coefficient of each odometry edge from the signs
            pos = np.array([from_pos[q], from_pos[p], to_pos[p], to_pos[q]])
            slot = np.array([from_slot[q], from_slot[p], to_slot[p], to_slot[q]])
            sgn = np.array([1.0, -1.0, 1.0, -1.0])
            order = np.argsort(pos)
            coef = 0.0
            for r in range(3, 0, -1):
                coef += sgn[order[r]]
                if coef != 0.0:
                    cov = cov + coef * coef * (S[slot[order[r]]] - S[slot[order[r - 1]]])
        else:
            # chains A (from) and B (to) are independent: w_c - w_a and Ad(L_q)(w_b - w_d)
            sa, sc = from_slot[p], from_slot[q]
            segA = S[sc] - S[sa] if from_pos[q] >= from_pos[p] else S[sa] - S[sc]
            sb, sd = to_slot[p], to_slot[q]
            segB = S[sb] - S[sd] if to_pos[p] >= to_pos[q] else S[sd] - S[sb]
            Ad = _adjoint_nb(Lq)
            cov = cov + segA + Ad @ segB @ Ad.T
        if threshold2 == np.inf:
            out[p] = True
        else:
            out[p] = _mahalanobis2(xi, cov) <= threshold2
    _ = k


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
        self.data = np.zeros((16, *shape), dtype=dtype)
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
        self._groups: dict[tuple[int, int], int] = {}
        self._adj = np.zeros((16, 16), dtype=bool)
        self._row = np.zeros(16, dtype=bool)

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
        Xj = self._X.data[si] @ to_homogeneous(np.asarray(R, float), np.asarray(t, float))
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

    def add_loop(
        self, i: int, j: int, R: np.ndarray, t: np.ndarray, information: np.ndarray
    ) -> bool:
        """Add candidate ``i → j``; returns whether it passed the odometry check."""
        for v in (i, j):
            if int(v) not in self._slot:
                raise ValueError(f"loop closure to unknown vertex {v}")
        Z = to_homogeneous(np.asarray(R, float), np.asarray(t, float))
        cov = np.linalg.inv(np.asarray(information, float))
        si, sj = self._slot[int(i)], self._slot[int(j)]
        ci, cj = int(self._chain_of_slot.data[si]), int(self._chain_of_slot.data[sj])
        if ci > cj:  # orient inter-chain loops from the lower chain id: Z^-1, Ad(Z) cov Ad(Z)^T
            AdZ = adjoint(Z)
            cov = AdZ @ cov @ AdZ.T
            Z = np.linalg.inv(Z)
            si, sj, ci, cj = sj, si, cj, ci
        Xi, Xj = self._X.data[si], self._X.data[sj]
        L = Xi @ Z @ np.linalg.inv(Xj)
        AdXZ = adjoint(Xi @ Z)
        C = AdXZ @ cov @ AdXZ.T
        same = ci == cj
        ok = True
        if same and self.odom_thr2 != np.inf:
            Si, Sj = self._S.data[si], self._S.data[sj]
            seg = Sj - Si if self._pos_of_slot.data[sj] >= self._pos_of_slot.data[si] else Si - Sj
            ok = _mahalanobis2(_log(L), seg + C) <= self.odom_thr2
        key = (ci, cj)
        group = self._groups.setdefault(key, len(self._groups))
        q = self.num_loops
        self._L.append(L)
        self._C.append(C)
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
        if q >= len(self._adj):
            cap = 2 * len(self._adj)
            adj = np.zeros((cap, cap), dtype=bool)
            adj[:q, :q] = self._adj[:q, :q]
            self._adj = adj
            self._row = np.zeros(cap, dtype=bool)
        if ok:
            _consistency_row(
                q,
                self._L.data,
                self._C.data,
                self._ints["from_slot"].data,
                self._ints["to_slot"].data,
                self._ints["from_pos"].data,
                self._ints["to_pos"].data,
                self._same.data,
                self._ints["group"].data,
                self._active.data,
                self._S.data,
                self.loop_thr2,
                self._row,
            )
            self._adj[q, :q] = self._row[:q]
            self._adj[:q, q] = self._row[:q]
        return bool(ok)

    @property
    def consistency(self) -> np.ndarray:
        """The symmetric (num_loops, num_loops) pairwise-consistency matrix (a copy)."""
        q = self.num_loops
        return self._adj[:q, :q].copy()

    @property
    def odometry_consistent(self) -> np.ndarray:
        return self._active.view.copy()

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
