"""Kimera-style mesher: per-keyframe Delaunay of tracked keypoints lifted to a local 3D mesh."""

from chimera.mesher.config import MesherConfig
from chimera.mesher.mesher import Mesh3D, Mesher

__all__ = ["Mesh3D", "Mesher", "MesherConfig"]
