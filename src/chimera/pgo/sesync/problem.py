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

from chimera.errors import DataError
from chimera.io.g2o import PoseGraph

PRECONDITIONER_MAX_CONDITION = 1e6
_SPD_LU = {
    "permc_spec": "MMD_AT_PLUS_A",
    "diag_pivot_thresh": 0.0,
    "options": {"SymmetricMode": True},
}


def factor_spd(A: sp.spmatrix):
    """Sparse LU of a symmetric positive-definite matrix with symmetric (diagonal) pivoting.

    scipy has no sparse Cholesky; SuperLU with a symmetric ordering and diagonal pivots computes
    the same elimination (U = D L^T), which is also what the certificate's inertia test needs.
    """
    return splu(sp.csc_matrix(A), **_SPD_LU)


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
    L_tau_lu: object  # factor of the anchored translational Laplacian, (n-1, n-1)
    M_full: (
        sp.csr_matrix
    )  # [[L_tau, V~], [V~^T, L + Sigma~]] with all n translations, for certification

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
            L_tau_lu=factor_spd(L_tau[1:, 1:]),
            M_full=M_full,
        )

    @functools.cached_property
    def rotation_factor(self):
        """Factor of the connection Laplacian plus a small shift (condition number <= 1e6): the
        trust region's preconditioner, and the chordal initialization's (see there)."""
        L = self.L_rot
        lam_max = 2.0 * float(np.abs(L).sum(axis=1).max())  # Gershgorin bound
        shift = lam_max / PRECONDITIONER_MAX_CONDITION
        return factor_spd((L + shift * sp.identity(L.shape[0])).tocsc())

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
