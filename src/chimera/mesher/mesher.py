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
    """Faces are landmark-id triples; vertices follow the latest landmark estimates."""

    config: MesherConfig = field(default_factory=MesherConfig)
    _faces: set[tuple[int, int, int]] = field(default_factory=set)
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
        ids = np.asarray(keypoint_ids, dtype=np.int64)
        known = np.array([int(i) in landmarks for i in ids], dtype=bool)
        pts2d = np.asarray(keypoints_rect, dtype=float)[known]
        ids = ids[known]
        if len(ids) >= 3:
            try:
                simplices = Delaunay(pts2d).simplices
            except QhullError:  # collinear or repeated points: no triangles this keyframe
                simplices = np.zeros((0, 3), np.int64)
            new = np.sort(ids[simplices], axis=1)
            if len(new):
                P = np.array([[landmarks[int(v)] for v in f] for f in new], dtype=float)
                ok = _shape_ok(P, self.config) & _not_elongated(P, T_world_cam, self.config)
                self._faces.update((int(a), int(b), int(c)) for a, b, c in new[ok])
        mesh = self._assemble(landmarks)
        self.timing_ms.append((time.perf_counter() - t0) * 1e3)
        return mesh

    def _assemble(self, landmarks: dict[int, np.ndarray]) -> Mesh3D:
        """Drop faces that left the horizon; re-check the shape filters at the moved vertices."""
        faces = [f for f in self._faces if all(v in landmarks for v in f)]
        if not faces:
            self._faces = set()
            return Mesh3D.empty()
        F_ids = np.array(faces, dtype=np.int64)
        P = np.array([[landmarks[v] for v in f] for f in faces], dtype=float)  # (F, 3, 3)
        keep = _shape_ok(P, self.config)
        self._faces = {faces[i] for i in np.flatnonzero(keep)}
        F_ids = F_ids[keep]
        vertex_ids, inverse = np.unique(F_ids, return_inverse=True)
        vertices = np.array([landmarks[int(v)] for v in vertex_ids], dtype=float).reshape(-1, 3)
        return Mesh3D(vertex_ids, vertices, inverse.reshape(-1, 3).astype(np.int64))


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
