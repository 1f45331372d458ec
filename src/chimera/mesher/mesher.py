"""Kimera-Mesher: a per-keyframe 2D Delaunay mesh of tracked keypoints, lifted to 3D landmarks
and merged into a local multi-frame mesh.

Differences from Kimera, on purpose: triangulation runs on *rectified* keypoints (Kimera uses
distorted pixels, so its 2D triangles are not those of the pinhole image), and the side-ratio,
max-side and elongation filters are all re-checked when the optimized landmarks move.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import Delaunay, QhullError

from chimera.core.geometry import invert_pose
from chimera.mesher.config import MesherConfig


@dataclass
class Mesh3D:
    """A triangle mesh whose vertices are landmarks: ``vertex_ids[i]`` is vertex i's landmark."""

    vertex_ids: np.ndarray  # (V,) int64
    vertices: np.ndarray  # (V, 3) world metres
    faces: np.ndarray  # (F, 3) int64 indices into vertices

    @classmethod
    def empty(cls) -> Mesh3D:
        return cls(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3), np.int64))


@dataclass
class Mesher:
    """Faces are landmark-id triples (sorted, one row each); vertices follow the latest landmark
    estimates. Every step is an array operation on the keyframe's landmark table: the faces of
    a keyframe number in the thousands, and a Python loop over them cost more than the rest."""

    config: MesherConfig = field(default_factory=MesherConfig)
    _faces: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.int64))
    timing_ms: list[float] = field(default_factory=list)

    def update(
        self,
        keypoints_rect: np.ndarray,
        keypoint_ids: np.ndarray,
        landmarks: dict[int, np.ndarray],
        T_world_cam: np.ndarray,
    ) -> Mesh3D:
        """Add this keyframe's triangles and return the merged local mesh.

        ``keypoints_rect`` (N, 2) and ``keypoint_ids`` (N,) are the keyframe's tracked features;
        ``landmarks`` maps landmark id → world point for every landmark in the smoother's horizon
        with enough observations (ids missing from it leave the mesh).
        """
        t0 = time.perf_counter()
        table = _LandmarkTable(landmarks)
        ids = np.asarray(keypoint_ids, dtype=np.int64).reshape(-1)
        known = table.contains(ids)
        pts2d = np.asarray(keypoints_rect, dtype=float).reshape(-1, 2)[known]
        ids = ids[known]
        if len(ids) >= 3:
            try:
                simplices = Delaunay(pts2d).simplices
            except QhullError:  # collinear or repeated points: no triangles this keyframe
                simplices = np.zeros((0, 3), np.int64)
            new = np.sort(ids[simplices], axis=1).reshape(-1, 3)
            if len(new):
                P = table.points(new)
                ok = _shape_ok(P, self.config) & _not_elongated(P, T_world_cam, self.config)
                self._faces = _unique_rows(np.vstack([self._faces, new[ok]]))
        mesh = self._assemble(table)
        self.timing_ms.append((time.perf_counter() - t0) * 1e3)
        return mesh

    def _assemble(self, table: _LandmarkTable) -> Mesh3D:
        """Drop faces that left the horizon; re-check the shape filters at the moved vertices."""
        faces = self._faces[table.contains(self._faces).all(axis=1)]
        if not len(faces):
            self._faces = np.zeros((0, 3), np.int64)
            return Mesh3D.empty()
        keep = _shape_ok(table.points(faces), self.config)
        self._faces = faces = faces[keep]
        vertex_ids, inverse = np.unique(faces, return_inverse=True)
        vertices = table.points(vertex_ids).reshape(-1, 3)
        return Mesh3D(vertex_ids, vertices, inverse.reshape(-1, 3).astype(np.int64))


class _LandmarkTable:
    """The landmarks as sorted ids and their points, for vectorized lookups."""

    def __init__(self, landmarks: dict[int, np.ndarray]):
        ids = np.fromiter(landmarks.keys(), dtype=np.int64, count=len(landmarks))
        pts = np.array(list(landmarks.values()), dtype=float).reshape(-1, 3)
        order = np.argsort(ids)
        self.ids, self.pts = ids[order], pts[order]

    def contains(self, ids: np.ndarray) -> np.ndarray:
        """Which of ``ids`` (any shape) are landmarks."""
        if not len(self.ids):
            return np.zeros(ids.shape, bool)
        pos = np.minimum(np.searchsorted(self.ids, ids), len(self.ids) - 1)
        return self.ids[pos] == ids

    def points(self, ids: np.ndarray) -> np.ndarray:
        """World points of landmark ``ids`` (every one a landmark), shape ``ids.shape + (3,)``."""
        return self.pts[np.searchsorted(self.ids, ids)]


def _unique_rows(faces: np.ndarray) -> np.ndarray:
    """``np.unique(faces, axis=0)`` of non-negative (F, 3) ids: while every id fits in 21 bits,
    one sort of packed int64 keys (the same lexicographic order), not of row views."""
    if not len(faces) or faces.min() < 0 or faces.max() >= 1 << 21:
        return np.unique(faces, axis=0)
    keys = np.unique((faces[:, 0] << 42) | (faces[:, 1] << 21) | faces[:, 2])
    mask = (1 << 21) - 1
    return np.column_stack([keys >> 42, (keys >> 21) & mask, keys & mask])


def _shape_ok(P: np.ndarray, c: MesherConfig) -> np.ndarray:
    """Side-ratio and max-side tests of (F, 3, 3) triangles."""
    sides = np.linalg.norm(P - np.roll(P, 1, axis=1), axis=2)
    smax = sides.max(axis=1)
    return (sides.min(axis=1) >= c.min_side_ratio * smax) & (smax <= c.max_side_m)


def _not_elongated(P: np.ndarray, T_world_cam: np.ndarray, c: MesherConfig) -> np.ndarray:
    """Reject triangles stretched along the viewing rays (they bridge foreground and background)."""
    T_cam_world = invert_pose(T_world_cam)
    Pc = P @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    z = Pc[..., 2]
    in_front = np.all(z > 1e-3, axis=1)
    zs = np.where(in_front[:, None], z, 1.0)
    xy = Pc[..., :2] / zs[..., None]
    lateral = np.linalg.norm(xy - np.roll(xy, 1, axis=1), axis=2).max(axis=1) * zs.min(axis=1)
    depth_range = z.max(axis=1) - z.min(axis=1)
    return in_front & (lateral >= c.min_elongation * depth_range)
