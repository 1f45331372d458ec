"""Kimera-style mesher: per-keyframe Delaunay of tracked keypoints lifted to a local 3D mesh
(names load on first use)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from chimera.core.lazy import lazy_exports

if TYPE_CHECKING:
    from chimera.mesher.config import MesherConfig, PlaneConfig
    from chimera.mesher.mesher import Mesh3D, Mesher
    from chimera.mesher.planes import PlaneFit, PlaneTracker, TrackedPlane, detect_planes

_WHERE = {
    "Mesh3D": "mesher",
    "Mesher": "mesher",
    "MesherConfig": "config",
    "PlaneConfig": "config",
    "PlaneFit": "planes",
    "PlaneTracker": "planes",
    "TrackedPlane": "planes",
    "detect_planes": "planes",
}

__all__ = [
    "Mesh3D",
    "Mesher",
    "MesherConfig",
    "PlaneConfig",
    "PlaneFit",
    "PlaneTracker",
    "TrackedPlane",
    "detect_planes",
]
__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
