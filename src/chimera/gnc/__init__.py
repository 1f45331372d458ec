"""Robust estimation: graduated non-convexity, maximum clique and the estimators built on them.

- :func:`gnc` — GNC with truncated least squares or Geman-McClure over any weighted solver;
- :func:`max_clique` — exact (branch and bound) or verified heuristic maximum clique;
- :func:`register` — TEASER-style robust registration (scale, rotation, translation);
- :func:`robust_rotation_averaging` — GNC around chordal rotation averaging;
- :func:`locate` — every instance of a known object in a scene (FPFH, max clique, GNC-TLS), with
  :func:`certify_rotation` as the DRS optimality certificate of a TLS rotation.

Public names load on first use, so importing one submodule does not import the others.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from chimera.core.lazy import lazy_exports

if TYPE_CHECKING:
    from chimera.gnc.certify import RotationCertificate, certify_rotation
    from chimera.gnc.core import GncResult, gm_weights, gnc, initial_mu, tls_weights
    from chimera.gnc.correspondences import match_features
    from chimera.gnc.features import estimate_normals, fpfh, mesh_vertex_normals, voxel_downsample
    from chimera.gnc.locate import (
        DescribedCloud,
        Instance,
        PoseEstimate,
        describe,
        estimate_pose,
        locate,
        tls_voting,
    )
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

_EXPORTS = {
    "RotationCertificate": "chimera.gnc.certify",
    "certify_rotation": "chimera.gnc.certify",
    "match_features": "chimera.gnc.correspondences",
    "estimate_normals": "chimera.gnc.features",
    "fpfh": "chimera.gnc.features",
    "mesh_vertex_normals": "chimera.gnc.features",
    "voxel_downsample": "chimera.gnc.features",
    "DescribedCloud": "chimera.gnc.locate",
    "Instance": "chimera.gnc.locate",
    "PoseEstimate": "chimera.gnc.locate",
    "describe": "chimera.gnc.locate",
    "estimate_pose": "chimera.gnc.locate",
    "locate": "chimera.gnc.locate",
    "tls_voting": "chimera.gnc.locate",
    "GncResult": "chimera.gnc.core",
    "gm_weights": "chimera.gnc.core",
    "gnc": "chimera.gnc.core",
    "initial_mu": "chimera.gnc.core",
    "tls_weights": "chimera.gnc.core",
    "CliqueResult": "chimera.gnc.max_clique",
    "adjacency_from_edges": "chimera.gnc.max_clique",
    "core_numbers": "chimera.gnc.max_clique",
    "greedy_clique": "chimera.gnc.max_clique",
    "is_clique": "chimera.gnc.max_clique",
    "max_clique": "chimera.gnc.max_clique",
    "RegistrationResult": "chimera.gnc.registration",
    "interval_voting": "chimera.gnc.registration",
    "register": "chimera.gnc.registration",
    "weighted_horn_rotation": "chimera.gnc.registration",
    "weighted_umeyama": "chimera.gnc.registration",
    "average_rotations": "chimera.gnc.rotation_averaging",
    "chordal_bound": "chimera.gnc.rotation_averaging",
    "chordal_residuals": "chimera.gnc.rotation_averaging",
    "chordal_rotation_averaging": "chimera.gnc.rotation_averaging",
    "robust_rotation_averaging": "chimera.gnc.rotation_averaging",
}

__all__ = [
    "CliqueResult",
    "DescribedCloud",
    "GncResult",
    "Instance",
    "PoseEstimate",
    "RegistrationResult",
    "RotationCertificate",
    "adjacency_from_edges",
    "average_rotations",
    "certify_rotation",
    "chordal_bound",
    "chordal_residuals",
    "chordal_rotation_averaging",
    "core_numbers",
    "describe",
    "estimate_normals",
    "estimate_pose",
    "fpfh",
    "gm_weights",
    "gnc",
    "greedy_clique",
    "initial_mu",
    "interval_voting",
    "is_clique",
    "locate",
    "match_features",
    "max_clique",
    "mesh_vertex_normals",
    "register",
    "robust_rotation_averaging",
    "tls_voting",
    "tls_weights",
    "voxel_downsample",
    "weighted_horn_rotation",
    "weighted_umeyama",
]


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
