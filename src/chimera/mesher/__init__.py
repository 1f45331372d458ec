"""Kimera-style mesher: per-keyframe Delaunay of tracked keypoints lifted to a local 3D mesh
(names load on first use)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from chimera.core.lazy import lazy_exports

if TYPE_CHECKING:
    from chimera.mesher.config import MesherConfig
    from chimera.mesher.mesher import Mesh3D, Mesher

_WHERE = {
    "Mesh3D": "mesher",
    "Mesher": "mesher",
    "MesherConfig": "config",
}

__all__ = [
    "Mesh3D",
    "Mesher",
    "MesherConfig",
]
__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
