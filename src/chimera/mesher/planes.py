"""Planes in the local multi-frame mesh (the structure Regular VIO feeds back into the smoother).

:func:`detect_planes` grows regions of edge-connected faces with similar normals, checks each
region with RANSAC (a region that is really two surfaces, or a noisy fan, fails the inlier
ratio) and refits the inliers by least squares; coinciding fits (a floor split by a box) are
merged. :class:`PlaneTracker` keeps planes across keyframes: a detection continues the tracked
plane it agrees with in normal and offset, tracked planes that come to coincide are merged, and
planes that have not been seen for the smoother's horizon are retired.

Planes are ``n·x = d`` with unit ``n`` pointing to the side the camera saw them from.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from chimera.mesher.config import PlaneConfig
from chimera.mesher.mesher import Mesh3D


@dataclass
class PlaneFit:
    """One detected plane: ``normal·x = d``, and the landmark ids of its inlier vertices."""

    normal: np.ndarray  # (3,) unit
    d: float
    landmark_ids: np.ndarray  # (M,) int64
    rms: float  # inlier distance RMS [m]

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distances of (N, 3) points to the plane."""
        return np.asarray(points, dtype=float) @ self.normal - self.d


def fit_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane through (N>=3, 3) points: unit normal and offset."""
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    n = vt[2]
    return n, float(n @ c)


def _face_geometry(mesh: Mesh3D) -> tuple[np.ndarray, np.ndarray]:
    P = mesh.vertices[mesh.faces]  # (F, 3, 3)
    cross = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
    area2 = np.linalg.norm(cross, axis=1)
    normals = cross / np.where(area2 > 1e-12, area2, 1.0)[:, None]
    return normals, 0.5 * area2


def _face_pairs(faces: np.ndarray) -> np.ndarray:
    """(M, 2) pairs of faces that share an edge."""
    F = len(faces)
    edges = np.sort(faces[:, [0, 1, 1, 2, 0, 2]].reshape(-1, 2), axis=1)  # 3 per face
    owner = np.repeat(np.arange(F), 3)
    order = np.lexsort((edges[:, 1], edges[:, 0]))
    e, o = edges[order], owner[order]
    same = np.all(e[1:] == e[:-1], axis=1)  # consecutive equal edges: neighbouring faces
    return np.c_[o[:-1][same], o[1:][same]]


def _grow_regions(mesh: Mesh3D, c: PlaneConfig) -> list[np.ndarray]:
    """Face index sets of edge-connected faces whose normals agree pairwise (the connected
    components of the agreeing-neighbour graph; the RANSAC check then refuses regions that
    bend slowly)."""
    normals, area = _face_geometry(mesh)
    pairs = _face_pairs(mesh.faces)
    ok = area > 0
    cos_tol = np.cos(np.radians(c.max_normal_angle_deg))
    agree = np.abs(np.einsum("ij,ij->i", normals[pairs[:, 0]], normals[pairs[:, 1]])) >= cos_tol
    pairs = pairs[agree & ok[pairs[:, 0]] & ok[pairs[:, 1]]]
    F = len(mesh.faces)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(F, F))
    _, label = connected_components(graph, directed=False)
    label = np.where(ok, label, -1)
    order = np.argsort(label, kind="stable")
    label_sorted = label[order]
    starts = np.flatnonzero(np.r_[True, label_sorted[1:] != label_sorted[:-1]])
    groups = np.split(order, starts[1:])
    return [g for g in groups if label[g[0]] >= 0]


def _ransac(points: np.ndarray, c: PlaneConfig, rng: np.random.Generator) -> np.ndarray:
    """Inlier mask of the best 3-point plane (the check that a region is one flat surface);
    every hypothesis is scored at once."""
    idx = np.argsort(rng.random((c.ransac_iterations, len(points))), axis=1)[:, :3]
    a, b, e = points[idx[:, 0]], points[idx[:, 1]], points[idx[:, 2]]
    n = np.cross(b - a, e - a)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9
    if not ok.any():
        return np.zeros(len(points), dtype=bool)
    n = n[ok] / norm[ok, None]
    dist = np.abs(points @ n.T - np.einsum("ij,ij->i", a[ok], n))  # (N, hypotheses)
    inl = dist < c.inlier_distance_m
    return inl[:, int(np.argmax(inl.sum(axis=0)))]


def detect_planes(mesh: Mesh3D, config: PlaneConfig | None = None, seed: int = 0) -> list[PlaneFit]:
    """Planes of ``mesh`` with at least ``min_inliers`` vertices, coinciding ones merged."""
    c = config or PlaneConfig()
    if len(mesh.faces) == 0:
        return []
    rng = np.random.default_rng(seed)
    fits: list[PlaneFit] = []
    for faces in _grow_regions(mesh, c):
        vidx = np.unique(mesh.faces[faces])
        if len(vidx) < c.min_inliers:
            continue
        pts = mesh.vertices[vidx]
        inl = _ransac(pts, c, rng)
        if inl.sum() < max(c.min_inliers, c.min_inlier_ratio * len(pts)):
            continue
        n, d = fit_plane(pts[inl])
        res = pts @ n - d
        inl = np.abs(res) < c.inlier_distance_m  # refit once on the least-squares inliers
        if inl.sum() < c.min_inliers:
            continue
        n, d = fit_plane(pts[inl])
        res = pts[inl] @ n - d
        fits.append(PlaneFit(n, d, mesh.vertex_ids[vidx[inl]], float(np.sqrt(np.mean(res**2)))))
    return _merge_fits(fits, mesh, c)


def _coincide(n1: np.ndarray, d1: float, n2: np.ndarray, d2: float, cos_tol: float, dist: float):
    """Whether two planes agree in normal (either orientation) and offset."""
    s = float(n1 @ n2)
    if abs(s) < cos_tol:
        return False
    return abs(d1 - np.sign(s) * d2) < dist


def _merge_fits(fits: list[PlaneFit], mesh: Mesh3D, c: PlaneConfig) -> list[PlaneFit]:
    cos_tol = np.cos(np.radians(c.merge_angle_deg))
    fits = sorted(fits, key=lambda f: -len(f.landmark_ids))
    pos = {int(v): i for i, v in enumerate(mesh.vertex_ids.tolist())}
    merged: list[PlaneFit] = []
    for f in fits:
        for i, m in enumerate(merged):
            if _coincide(m.normal, m.d, f.normal, f.d, cos_tol, c.merge_distance_m):
                ids = np.union1d(m.landmark_ids, f.landmark_ids)
                pts = mesh.vertices[[pos[int(v)] for v in ids]]
                n, d = fit_plane(pts)
                if n @ m.normal < 0:
                    n, d = -n, -d
                rms = float(np.sqrt(np.mean((pts @ n - d) ** 2)))
                merged[i] = PlaneFit(n, d, ids, rms)
                break
        else:
            merged.append(f)
    return merged


@dataclass
class TrackedPlane:
    """A plane followed across keyframes; ``landmark_ids`` are every inlier it has had."""

    plane_id: int
    normal: np.ndarray
    d: float
    landmark_ids: set[int] = field(default_factory=set)
    first_kf: int = 0
    last_kf: int = 0


@dataclass
class PlaneCounters:
    detected: int = 0  # tracked planes ever started
    merged: int = 0  # tracked planes folded into an older one
    retired: int = 0  # tracked planes dropped with the horizon


class PlaneTracker:
    """Planes across keyframes: associate, merge, retire (``lag``: the smoother's horizon)."""

    def __init__(self, config: PlaneConfig | None = None, lag_keyframes: int = 15):
        self.cfg = config or PlaneConfig()
        self.lag = lag_keyframes
        self.planes: dict[int, TrackedPlane] = {}
        self.counters = PlaneCounters()
        self._next_id = 0
        #: (older, younger) plane ids merged by the last update (the backend re-links them)
        self.last_merges: list[tuple[int, int]] = []

    def update(
        self,
        k: int,
        fits: list[PlaneFit],
        camera_center: np.ndarray,
        live_ids: set[int] | None = None,
    ) -> None:
        """Fold keyframe ``k``'s detections in; retire planes unseen for the horizon.

        ``live_ids``: the landmarks still in the horizon (a plane forgets the others, so its
        inlier set stays bounded however long it is seen).
        """
        c = self.cfg
        cos_a = np.cos(np.radians(c.associate_angle_deg))
        for f in fits:
            n, d = f.normal, f.d
            if n @ camera_center - d < 0:  # face the camera
                n, d = -n, -d
            ids = set(f.landmark_ids.tolist())
            best, best_key = None, (-1, np.inf)
            for p in self.planes.values():
                if n @ p.normal < cos_a or abs(d - p.d) > c.associate_distance_m:
                    continue
                key = (len(ids & p.landmark_ids), abs(d - p.d))
                if key[0] > best_key[0] or (key[0] == best_key[0] and key[1] < best_key[1]):
                    best, best_key = p, key
            if best is None:
                best = TrackedPlane(self._next_id, n, d, set(), first_kf=k)
                self.planes[best.plane_id] = best
                self._next_id += 1
                self.counters.detected += 1
            else:
                best.normal, best.d = n, d
            best.landmark_ids |= ids
            best.last_kf = k
        self._merge()
        if live_ids is not None:
            for p in self.planes.values():
                p.landmark_ids &= live_ids
        for pid in [p.plane_id for p in self.planes.values() if p.last_kf < k - self.lag]:
            self.retire(pid)

    def set_estimate(self, plane_id: int, normal: np.ndarray, d: float) -> None:
        """The smoother's optimized plane replaces the last detection."""
        p = self.planes[plane_id]
        if normal @ p.normal < 0:
            normal, d = -normal, -d
        p.normal, p.d = np.asarray(normal, dtype=float), float(d)

    def retire(self, plane_id: int) -> None:
        if self.planes.pop(plane_id, None) is not None:
            self.counters.retired += 1

    def _merge(self) -> None:
        c = self.cfg
        cos_m = np.cos(np.radians(c.merge_angle_deg))
        self.last_merges = []
        ids = sorted(self.planes)
        for i, a in enumerate(ids):
            if a not in self.planes:
                continue
            for b in ids[i + 1 :]:
                pa, pb = self.planes[a], self.planes.get(b)
                if pb is None or pb.normal @ pa.normal < cos_m:
                    continue
                if abs(pa.d - pb.d) < c.merge_distance_m:
                    pa.landmark_ids |= pb.landmark_ids
                    pa.last_kf = max(pa.last_kf, pb.last_kf)
                    del self.planes[b]
                    self.counters.merged += 1
                    self.last_merges.append((a, b))
