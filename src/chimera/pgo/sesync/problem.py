"""SE-Sync's data matrices, with the translations eliminated analytically (the "simplified" form).

Notation: a lifted rotation estimate is stored as ``V`` of shape (n, d, r), block ``V[i]`` being
the transpose of the r x d Stiefel block Y_i of the paper, so that ``V.reshape(n*d, r)`` is Y^T
and every data-matrix product is one sparse (n d) x (n d) product with r dense columns.

With Y = [R_1 ... R_n] the cost
    sum_e kappa_e ||R_j - R_i R~_e||_F^2 + tau_e ||t_j - t_i - R_i t~_e||^2
minimised over t is tr(Y Q Y^T), Q = L(G~rho) + Sigma~ - C^T L_tau^-1 C, where L(G~rho) is the
connection Laplacian, Sigma~ = T~^T Omega T~, C = A^T Omega T~ and L_tau = A^T Omega A the
translational Laplacian with one vertex anchored (A the oriented incidence matrix).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import splu

from chimera.core.pose_graph import PoseGraph
from chimera.errors import DataError

PRECONDITIONER_MAX_CONDITION = 1e6
#: Measurement weight (geometric mean of the median rotational and translational precisions) at
#: which the absolute tolerances (gradient norm, certificate eta) hold as the reference
#: implementation states them; sphere2500 and the grid benchmarks are at ~32.
REFERENCE_WEIGHT = 32.0
_SPD_LU = {
    "diag_pivot_thresh": 0.0,
    "options": {"SymmetricMode": True},
}


class SymmetricFactor:
    """Sparse LU of a symmetric matrix with symmetric (diagonal) pivoting: an LDL^T in effect.

    scipy has no sparse Cholesky; SuperLU with diagonal pivots computes the same elimination
    (U = D L^T), whose pivot signs are also the inertia the certificate needs. The fill-reducing
    order is computed once on the n-vertex graph and expanded to each vertex's block of unknowns
    (``perm``). Against SuperLU's own minimum degree on the (n d)-sized matrix, measured: the
    same fill on the benchmark files, 26% less on a generated 30k-pose 3D graph, and a 15-20%
    faster factorization at 100k poses.
    """

    def __init__(self, A: sp.spmatrix, perm: np.ndarray):
        A = sp.csc_matrix(A)
        self.perm = perm
        self.lu = splu(A[perm][:, perm].tocsc(), permc_spec="NATURAL", **_SPD_LU)

    def solve(self, B: np.ndarray) -> np.ndarray:
        X = np.empty(B.shape)
        X[self.perm] = self.lu.solve(np.asarray(B, dtype=float)[self.perm])
        return X

    def negative_pivots(self) -> int:
        """Eigenvalues <= 0 of the matrix (Sylvester), or -1 if pivoting left the diagonal."""
        lu = self.lu
        if not np.array_equal(lu.perm_r, lu.perm_c):
            return -1
        return int(np.sum(lu.U.diagonal() <= 0))


def vertex_order(n: int, ei: np.ndarray, ej: np.ndarray) -> np.ndarray:
    """Minimum-degree elimination order of the pose graph's vertices."""
    adj = sp.coo_matrix((np.ones(len(ei)), (ei, ej)), shape=(n, n))
    pattern = (adj + adj.T + sp.identity(n) * (len(ei) + 1.0)).tocsc()
    lu = splu(pattern, permc_spec="MMD_AT_PLUS_A", **_SPD_LU)
    return np.argsort(lu.perm_c)


def block_order(order: np.ndarray, size: int) -> np.ndarray:
    """Expand a vertex order to unknowns stored as ``size`` consecutive entries per vertex."""
    return (order[:, None] * size + np.arange(size)).ravel()


def check_connected(graph: PoseGraph, ei: np.ndarray, ej: np.ndarray) -> None:
    """A disconnected graph has no unique optimum up to one global gauge: name the components."""
    n = graph.num_poses
    if graph.num_edges == 0:
        raise DataError("the pose graph has no edges: nothing to optimize", graph.source)
    adj = sp.coo_matrix((np.ones(len(ei)), (ei, ej)), shape=(n, n))
    count, labels = connected_components(adj, directed=False)
    if count <= 1:
        return
    parts = []
    for c in range(min(count, 4)):
        ids = graph.vertex_ids[labels == c]
        span = f"{ids[0]}" if len(ids) == 1 else f"{ids[0]}..{ids[-1]}"
        parts.append(f"{{{span}: {len(ids)} poses}}")
    more = f" and {count - 4} more" if count > 4 else ""
    raise DataError(
        f"the pose graph is disconnected: {count} components {', '.join(parts)}{more}; "
        "relative measurements cannot place them in one frame",
        graph.source,
    )


def _block_rows_cols(ei: np.ndarray, ej: np.ndarray, d: int) -> tuple[np.ndarray, np.ndarray]:
    """Row/col indices of the d x d blocks (ei, ej), flattened in C order per block."""
    k = np.arange(d)
    shape = (len(ei), d, d)
    rows = np.broadcast_to(ei[:, None, None] * d + k[None, :, None], shape)
    cols = np.broadcast_to(ej[:, None, None] * d + k[None, None, :], shape)
    return rows.ravel(), cols.ravel()


def data_scale(kappa: np.ndarray, tau: np.ndarray) -> float:
    """Typical measurement weight over REFERENCE_WEIGHT (1 for the benchmark graphs' weights)."""
    typical = float(np.sqrt(np.median(kappa) * np.median(tau))) if len(kappa) else 0.0
    return typical / REFERENCE_WEIGHT if np.isfinite(typical) and typical > 0 else 1.0


@dataclass
class SESyncProblem:
    """Data matrices of one pose graph, pre-factored for repeated products."""

    n: int
    d: int
    ei: np.ndarray
    ej: np.ndarray
    kappa: np.ndarray
    tau: np.ndarray
    edge_R: np.ndarray
    edge_t: np.ndarray
    L_rot: sp.csr_matrix  # connection Laplacian L(G~rho), (nd, nd)
    M_rr: sp.csr_matrix  # L(G~rho) + Sigma~, (nd, nd)
    C: sp.csr_matrix  # A_red^T Omega T~, (n-1, nd)
    Ct: sp.csr_matrix
    L_tau_lu: SymmetricFactor  # anchored translational Laplacian, (n-1, n-1)
    M_full: sp.csr_matrix  # [[L_tau, V~], [V~^T, L + Sigma~]]: translations kept, to certify
    order: np.ndarray  # fill-reducing vertex order
    #: The data's weight scale relative to REFERENCE_WEIGHT. The objective, its gradient and
    #: the certificate's eigenvalues all scale linearly with the information matrices, so every
    #: absolute tolerance is multiplied by this: the same graph with information x1e-4 stops at
    #: the same poses and is certified (or not) the same way.
    scale: float = 1.0

    @classmethod
    def from_graph(cls, graph: PoseGraph) -> SESyncProblem:
        d, n = graph.dim, graph.num_poses
        ei, ej = graph.edge_index()
        check_connected(graph, ei, ej)
        kappa, tau = graph.kappa(), graph.tau()
        R, t = graph.edge_R, graph.edge_t
        m = len(ei)
        eye = np.eye(d)

        # connection Laplacian: diagonal kappa I, off-diagonal (i, j) -kappa R~_ij
        deg = np.bincount(ei, kappa, n) + np.bincount(ej, kappa, n)
        r_ij, c_ij = _block_rows_cols(ei, ej, d)
        r_ii, c_ii = _block_rows_cols(np.arange(n), np.arange(n), d)
        off = (-kappa[:, None, None] * R).ravel()
        L_rot = sp.coo_matrix(
            (
                np.concatenate([(deg[:, None, None] * eye).ravel(), off, off]),
                (np.concatenate([r_ii, r_ij, c_ij]), np.concatenate([c_ii, c_ij, r_ij])),
            ),
            shape=(n * d, n * d),
        ).tocsr()

        # Sigma~ = sum_e tau_e t~_e t~_e^T on the diagonal block of the edge's tail
        r_e, c_e = _block_rows_cols(ei, ei, d)
        sig = (tau[:, None, None] * t[:, :, None] * t[:, None, :]).ravel()
        Sigma = sp.coo_matrix((sig, (r_e, c_e)), shape=(n * d, n * d)).tocsr()
        M_rr = (L_rot + Sigma).tocsr()

        # translational Laplacian and the coupling V~ (n, nd): row i gets +tau t~^T, row j -tau t~^T
        # in the columns of block i, from the cross term -2 tau (t_j - t_i)^T R_i t~
        A = sp.coo_matrix(
            (
                np.concatenate([-np.ones(m), np.ones(m)]),
                (np.tile(np.arange(m), 2), np.concatenate([ei, ej])),
            ),
            shape=(m, n),
        ).tocsr()
        L_tau = (A.T @ sp.diags(tau) @ A).tocsr()
        cols = (ei[:, None] * d + np.arange(d)).ravel()
        tw = (tau[:, None] * t).ravel()
        Vt = sp.coo_matrix(
            (
                np.concatenate([tw, -tw]),
                (np.concatenate([np.repeat(ei, d), np.repeat(ej, d)]), np.tile(cols, 2)),
            ),
            shape=(n, n * d),
        ).tocsr()
        M_full = sp.bmat([[L_tau, Vt], [Vt.T, M_rr]], format="csr")
        C = Vt[1:].tocsr()  # anchor vertex 0 at the origin
        order = vertex_order(n, ei, ej)
        tau_order = order[order != 0] - 1
        return cls(
            n=n,
            d=d,
            ei=ei,
            ej=ej,
            kappa=kappa,
            tau=tau,
            edge_R=R,
            edge_t=t,
            L_rot=L_rot,
            M_rr=M_rr,
            C=C,
            Ct=C.T.tocsr(),
            L_tau_lu=SymmetricFactor(L_tau[1:, 1:], tau_order),
            M_full=M_full,
            order=order,
            scale=data_scale(kappa, tau),
        )

    @functools.cached_property
    def rotation_factor(self):
        """Factor of the connection Laplacian plus a small shift (condition number <= 1e6): the
        trust region's preconditioner, and the chordal initialization's (see there)."""
        L = self.L_rot
        lam_max = 2.0 * float(np.abs(L).sum(axis=1).max())  # Gershgorin bound
        shift = lam_max / PRECONDITIONER_MAX_CONDITION
        return SymmetricFactor(L + shift * sp.identity(L.shape[0]), block_order(self.order, self.d))

    def full_order(self) -> np.ndarray:
        """Order of M_full's unknowns (n translations, then n d rotation entries) by vertex."""
        n, d = self.n, self.d
        rot = n + block_order(self.order, d).reshape(n, d)
        return np.column_stack([self.order, rot]).ravel()

    def Q_product(self, V: np.ndarray) -> np.ndarray:
        """Q V for V of shape (n, d, r)."""
        shape = V.shape
        X = V.reshape(self.n * self.d, -1)
        CX = self.C @ X
        out = self.M_rr @ X - self.Ct @ self.L_tau_lu.solve(CX)
        return out.reshape(shape)

    def cost(self, V: np.ndarray, QV: np.ndarray | None = None) -> float:
        """tr(Y Q Y^T), the SE-Sync objective with translations optimised out."""
        if QV is None:
            QV = self.Q_product(V)
        return float(np.vdot(V, QV))

    def translations(self, R: np.ndarray) -> np.ndarray:
        """Optimal translations (n, d) for rotations (n, d, d), vertex 0 at the origin."""
        X = np.swapaxes(R, 1, 2).reshape(self.n * self.d, self.d)
        t = np.zeros((self.n, self.d))
        t[1:] = -self.L_tau_lu.solve(self.C @ X)
        return t
