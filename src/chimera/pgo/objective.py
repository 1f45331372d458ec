"""The SE-Sync objective F, the one scale on which every solver's estimate is compared."""

from __future__ import annotations

import numpy as np

from chimera.core.pose_graph import PoseGraph


def edge_residuals(
    graph: PoseGraph, rotations: np.ndarray, translations: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per-edge squared residuals (||R_j - R_i R~_ij||_F^2, ||t_j - t_i - R_i t~_ij||^2)."""
    ei, ej = graph.edge_index()
    Ri = rotations[ei]
    rot = np.sum((rotations[ej] - Ri @ graph.edge_R) ** 2, axis=(1, 2))
    pred = translations[ei] + np.einsum("eab,eb->ea", Ri, graph.edge_t)
    trans = np.sum((translations[ej] - pred) ** 2, axis=1)
    return rot, trans


def sesync_objective(graph: PoseGraph, rotations: np.ndarray, translations: np.ndarray) -> float:
    """F = sum_e kappa_e ||R_j - R_i R~_e||_F^2 + tau_e ||t_j - t_i - R_i t~_e||^2."""
    rot, trans = edge_residuals(graph, np.asarray(rotations), np.asarray(translations))
    return float(graph.kappa() @ rot + graph.tau() @ trans)
