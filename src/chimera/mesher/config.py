"""Configuration of the mesher (importable without the mesher's dependencies)."""

from __future__ import annotations

from chimera.config import Section


class MesherConfig(Section):
    """Which triangles of the per-keyframe 2D Delaunay mesh are kept in 3D."""

    min_side_ratio: float = 0.2  # min side / max side of a 3D triangle
    max_side_m: float = 2.0
    min_elongation: float = 0.2  # lateral extent at the nearest depth / depth range
    min_observations: int = 3  # landmark observations before it may become a vertex
