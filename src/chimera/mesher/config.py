"""Configuration of the mesher (importable without the mesher's dependencies)."""

from __future__ import annotations

from pydantic import Field

from chimera.config import Section


class MesherConfig(Section):
    """Which triangles of the per-keyframe 2D Delaunay mesh are kept in 3D."""

    min_side_ratio: float = 0.2  # min side / max side of a 3D triangle
    max_side_m: float = 2.0
    min_elongation: float = 0.2  # lateral extent at the nearest depth / depth range
    min_observations: int = 3  # landmark observations before it may become a vertex


class PlaneConfig(Section):
    """Plane detection on the local mesh and tracking across keyframes (Regular VIO)."""

    max_normal_angle_deg: float = Field(
        20.0, gt=0.0, lt=90.0, description="region growing: face normal vs the region's normal"
    )
    inlier_distance_m: float = Field(
        0.06, gt=0.0, description="a vertex this close to the plane is an inlier"
    )
    min_inliers: int = Field(12, ge=3, description="vertices a plane needs to be reported")
    min_inlier_ratio: float = Field(
        0.8, gt=0.0, le=1.0, description="RANSAC check: share of the region's vertices on the fit"
    )
    ransac_iterations: int = Field(60, ge=1)
    associate_angle_deg: float = Field(
        10.0, gt=0.0, lt=90.0, description="a detection continues a tracked plane within this"
    )
    associate_distance_m: float = Field(
        0.15, gt=0.0, description="... and this offset along the normal"
    )
    merge_angle_deg: float = Field(5.0, gt=0.0, lt=90.0, description="tracked planes coincide")
    merge_distance_m: float = Field(0.08, gt=0.0, description="... within this offset")
