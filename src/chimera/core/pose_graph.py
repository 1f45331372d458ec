"""The pose graph: vertex estimates and relative-pose measurements with full information.

It is the type every PGO solver reads and :mod:`chimera.io.g2o` reads and writes; it lives here,
not in ``io/``, because the solvers do not care which file format it came from.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from chimera.errors import DataError

G2O_TO_GTSAM_3D = np.array([3, 4, 5, 0, 1, 2])
"""SE(3) tangent permutation between g2o's ``[t, r]`` and GTSAM's Pose3 ``[r, t]`` (its own
inverse). SE(2) needs none: g2o and GTSAM's Pose2 both use ``[x, y, theta]``."""


def swap_tangent(M: np.ndarray) -> np.ndarray:
    """Reorder the rows and columns of (..., 6, 6) SE(3) tangent matrices (information,
    covariance, adjoint) between g2o's ``[t, r]`` and GTSAM's ``[r, t]``, either way; (..., 3, 3)
    SE(2) matrices come back as a copy, as the two orders agree in 2D."""
    M = np.asarray(M, dtype=float)
    if M.shape[-1] == 3:
        return M.copy()
    return M[..., G2O_TO_GTSAM_3D[:, None], G2O_TO_GTSAM_3D]


@dataclass
class PoseGraph:
    """A pose graph: vertex estimates and relative-pose measurements with full information.

    ``information`` is in g2o order (translation block first): (m, 3, 3) in 2D, (m, 6, 6) in 3D.
    Edge ``e`` measures the pose of ``edge_j[e]`` in the frame of ``edge_i[e]``.
    """

    dim: int
    vertex_ids: np.ndarray
    rotations: np.ndarray
    translations: np.ndarray
    edge_i: np.ndarray
    edge_j: np.ndarray
    edge_R: np.ndarray
    edge_t: np.ndarray
    information: np.ndarray
    estimate_from_file: bool = True
    source: Path | None = None
    edge_lines: np.ndarray | None = None  # 1-based line of each edge in ``source``

    @property
    def num_poses(self) -> int:
        return len(self.vertex_ids)

    @property
    def num_edges(self) -> int:
        return len(self.edge_i)

    def index_of(self, ids: np.ndarray | int) -> np.ndarray:
        """Positions of vertex ids in ``vertex_ids``; raises DataError for unknown ids."""
        ids = np.asarray(ids, dtype=np.int64)
        if self.num_poses == 0:
            raise DataError("the graph has no vertices", self.source)
        pos_c = np.minimum(np.searchsorted(self.vertex_ids, ids), self.num_poses - 1)
        bad = self.vertex_ids[pos_c] != ids
        if np.any(bad):
            missing = np.unique(np.atleast_1d(ids)[np.atleast_1d(bad)])[:5].tolist()
            raise DataError(f"unknown vertex id(s) {missing}", self.source)
        return pos_c

    def edge_index(self) -> tuple[np.ndarray, np.ndarray]:
        """Edge endpoints as vertex positions (0..n-1) rather than ids."""
        return self.index_of(self.edge_i), self.index_of(self.edge_j)

    def tau(self) -> np.ndarray:
        """Isotropic translational precision per edge, as SE-Sync derives it: d / tr(I_tt^-1)."""
        d = self.dim
        cov = np.linalg.inv(self.information[:, :d, :d])
        return d / np.trace(cov, axis1=1, axis2=2)

    def kappa(self) -> np.ndarray:
        """Isotropic rotational precision per edge, as SE-Sync derives it.

        3D: 3 / (2 tr(I_RR^-1)); 2D: I_33 (the 2D chordal distance already counts the angle twice).
        """
        if self.dim == 2:
            return self.information[:, 2, 2].copy()
        cov = np.linalg.inv(self.information[:, 3:, 3:])
        return 3.0 / (2.0 * np.trace(cov, axis1=1, axis2=2))

    def with_estimate(self, rotations: np.ndarray, translations: np.ndarray) -> PoseGraph:
        """A copy with new vertex estimates (same edges)."""
        rotations = np.asarray(rotations, dtype=float)
        translations = np.asarray(translations, dtype=float)
        if rotations.shape != self.rotations.shape or translations.shape != self.translations.shape:
            raise ValueError(
                f"estimate shapes {rotations.shape}, {translations.shape} do not match the graph "
                f"{self.rotations.shape}, {self.translations.shape}"
            )
        return dataclasses.replace(
            self,
            rotations=rotations.copy(),
            translations=translations.copy(),
            estimate_from_file=True,
        )

    def with_edges(self, mask: np.ndarray) -> PoseGraph:
        """A copy keeping only the edges where ``mask`` is True (same vertices)."""
        mask = np.asarray(mask)
        lines = None if self.edge_lines is None else self.edge_lines[mask]
        return dataclasses.replace(
            self,
            edge_i=self.edge_i[mask],
            edge_j=self.edge_j[mask],
            edge_R=self.edge_R[mask],
            edge_t=self.edge_t[mask],
            information=self.information[mask],
            edge_lines=lines,
        )
