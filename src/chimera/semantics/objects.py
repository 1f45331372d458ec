"""Object instances from a semantic mesh: connected components per label, the seed of a 3D scene
graph (objects -> places -> rooms); and the final mesh's clean-up by the same components.

Two vertices of the same class belong to one object when a mesh edge joins them or, with
``merge_distance``, when they lie that close (this bridges the seams and small holes of a mesh
extracted block by block). Each component gets its label, axis-aligned bounding box, centroid and
vertex count; a pose found by ``chimera.gnc.locate`` can be attached to the component it lands in.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from chimera.io.atomic import atomic_write_json
from chimera.io.euroc import LabelTable

if TYPE_CHECKING:
    from chimera.semantics.marching_cubes import Mesh

#: classes that are structure (the places/rooms layer), not objects
STRUCTURE = ("void", "unknown", "floor", "ceiling", "wall")


@dataclass
class SceneObject:
    """One object instance; ``pose`` (``{"R", "t", "s", ...}``) is set when a model located it."""

    id: int
    label: int
    name: str
    vertex_count: int
    centroid: np.ndarray
    bbox_min: np.ndarray
    bbox_max: np.ndarray
    pose: dict[str, Any] | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "label": self.label,
            "name": self.name,
            "vertex_count": self.vertex_count,
            "centroid": self.centroid.tolist(),
            "bbox_min": self.bbox_min.tolist(),
            "bbox_max": self.bbox_max.tolist(),
            "pose": self.pose,
        }


def object_instances(
    vertices: np.ndarray,
    labels: np.ndarray,
    faces: np.ndarray | None = None,
    *,
    names: Mapping[int, str] | None = None,
    ignore: Iterable[int] = (0,),
    merge_distance: float = 0.0,
    min_vertices: int = 10,
) -> list[SceneObject]:
    """Connected components of same-label vertices (``ignore``: label ids that are not objects,
    e.g. void, floor, walls), largest first within each label; components with fewer than
    ``min_vertices`` vertices are dropped as label noise."""
    v = np.asarray(vertices, dtype=float)
    lab = np.asarray(labels).astype(np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or lab.shape != (len(v),):
        raise ValueError(f"vertices (N, 3) and labels (N,) expected, got {v.shape}, {lab.shape}")
    if faces is None and not merge_distance > 0:
        raise ValueError("without faces, a positive merge_distance defines connectivity")
    edges = [np.zeros((0, 2), dtype=np.int64)]
    if faces is not None and len(faces):
        e = _edges(faces)
        edges.append(e[lab[e[:, 0]] == lab[e[:, 1]]])
    skip = set(int(i) for i in ignore)
    keep_labels = [int(x) for x in np.unique(lab) if int(x) not in skip]
    if merge_distance > 0:
        for lid in keep_labels:
            idx = np.flatnonzero(lab == lid)
            pairs = cKDTree(v[idx]).query_pairs(merge_distance, output_type="ndarray")
            edges.append(idx[pairs.astype(np.int64)])
    comp = _components(len(v), np.concatenate(edges))
    objects: list[SceneObject] = []
    for lid in keep_labels:
        members = np.flatnonzero(lab == lid)
        ids, counts = np.unique(comp[members], return_counts=True)
        for c in ids[np.argsort(-counts, kind="stable")]:
            pts = v[members[comp[members] == c]]
            if len(pts) < min_vertices:
                continue
            name = names.get(lid, str(lid)) if names is not None else str(lid)
            objects.append(
                SceneObject(
                    len(objects),
                    lid,
                    name,
                    len(pts),
                    pts.mean(axis=0),
                    pts.min(axis=0),
                    pts.max(axis=0),
                )
            )
    return objects


def map_objects(
    vertices: np.ndarray,
    faces: np.ndarray | None,
    labels: np.ndarray,
    table: LabelTable | None,
    *,
    merge_distance: float = 0.0,
    min_vertices: int = 10,
) -> list[SceneObject]:
    """Objects of a semantic mesh with the run's label table: names from ``labels.csv``, the
    :data:`STRUCTURE` classes (and id 0) left out."""
    names = {int(i): n for i, n in zip(table.ids, table.names, strict=True)} if table else {}
    ignore = {0} | {i for i, n in names.items() if n.lower() in STRUCTURE}
    return object_instances(
        vertices,
        labels,
        faces,
        names=names or None,
        ignore=ignore,
        merge_distance=merge_distance,
        min_vertices=min_vertices,
    )


def _edges(faces: np.ndarray) -> np.ndarray:
    """The (3F, 2) vertex pairs of a triangle list (each interior edge twice)."""
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    return np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])


def _components(n: int, edges: np.ndarray) -> np.ndarray:
    """Connected component of each of ``n`` vertices under ``edges`` (E, 2)."""
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def clean_mesh(
    mesh: Mesh,
    min_component_vertices: int,
    min_island_vertices: int,
    confidence_base: float = 0.0,
    island_keep_ratio: float = 0.0,
) -> Mesh:
    """The mesh without its pieces of fewer than ``min_component_vertices`` vertices, with
    each label island (same-label vertices joined by edges) of fewer than
    ``min_island_vertices`` that borders other labels relabelled to the label most of its
    border edges reach (its probability: the mean of those neighbours'), unless its mean
    posterior is at least ``island_keep_ratio`` times those neighbours' (0: always relabel).

    Size alone cuts both ways: a strip of a surface the map barely rebuilt (a ceiling dense
    stereo mostly misses) is as small as a 2D blob, and on depth0 the shelf boards between boxes
    are small islands too (tuning rooms 9301 / 9302, GT poses: islands under 20 relabelled by
    size fixed 60 / 138 depth0 vertices and broke 110 / 131). A blob that few views saw holds
    its label more weakly than the surface around it holds its own, a real surface about as
    strongly: with the ratio at 1 the bound can be 30 and fixes 81 / 159, breaks 106 / 84
    (stereo: 421 / 296 fixed and 188 / 175 broken -> 429 / 272 and 128 / 105). It is off by
    default: a phantom island is as weak as a weakly seen surface around it can be (fresh
    warehouse 86204, stereo: a kept ceiling island cost a whole class, mIoU 0.762 -> 0.653).

    Dense stereo's outliers fuse into small free-floating fragments (tuning rooms 9142 / 9144,
    GT poses: RMSE 3.9 / 4.0 -> 3.2 / 3.2 cm without pieces under 15 vertices, 0.4 % of the seen
    surface lost), and 2D segmentation errors that few views saw survive as small islands on
    another class's surface; one such island of a class the scene does not hold is a whole
    phantom class (on room 9141 a few table vertices labelled chair: mIoU 0.77 -> 0.87).

    The fusion discounts correlated views and edge pixels, so a vertex few independent views
    saw keeps a nearly uniform posterior although its top class is right most of the time (the
    vertices at 0.1-0.2 were right 75-87 % of the time on those rooms): the affine map with a
    base of 0.65 brings the label ECE from 0.08-0.11 (stereo) / 0.056 (depth0) to 0.02-0.03 /
    0.01 there."""
    n = len(mesh.vertices)
    if n == 0 or len(mesh.faces) == 0:
        return mesh
    e = _edges(mesh.faces)
    labels = np.asarray(mesh.labels).copy()
    prob = np.asarray(mesh.label_prob, dtype=np.float32).copy()
    if min_island_vertices > 1:
        lab = labels.astype(np.int64)
        same = lab[e[:, 0]] == lab[e[:, 1]]
        comp = _components(n, e[same])
        small = np.bincount(comp)[comp] < min_island_vertices
        a = np.concatenate([e[~same, 0], e[~same, 1]])
        b = np.concatenate([e[~same, 1], e[~same, 0]])
        m = small[a] & (lab[a] != 0) & (lab[b] != 0)
        if m.any():
            # per (island, neighbour label): border edges and the neighbours' probability
            key = comp[a[m]] * 256 + lab[b[m]]
            keys, inv, votes = np.unique(key, return_inverse=True, return_counts=True)
            p_sum = np.bincount(inv, weights=prob[b[m]], minlength=len(keys))
            island = keys // 256
            best = np.lexsort((-votes, island))  # by island, most votes first
            first = best[np.r_[True, island[best][1:] != island[best][:-1]]]
            new_label = np.full(comp.max() + 1, -1, np.int64)
            new_prob = np.zeros(comp.max() + 1, np.float32)
            new_label[island[first]] = keys[first] % 256
            new_prob[island[first]] = p_sum[first] / votes[first]
            if island_keep_ratio > 0.0:
                size = np.maximum(np.bincount(comp), 1)
                own = np.bincount(comp, weights=prob, minlength=len(size)) / size
                new_label[own >= island_keep_ratio * new_prob] = -1
            hit = small & (lab != 0) & (new_label[comp] >= 0)
            labels[hit] = new_label[comp[hit]].astype(labels.dtype)
            prob[hit] = new_prob[comp[hit]]
    keep = np.ones(n, bool)
    if min_component_vertices > 1:
        comp = _components(n, e)
        keep = np.bincount(comp)[comp] >= min_component_vertices
    if confidence_base > 0.0:
        prob = np.where(labels != 0, confidence_base + (1.0 - confidence_base) * prob, prob)
        prob = prob.astype(np.float32)
    if keep.all():
        return replace(mesh, labels=labels, label_prob=prob)
    index = np.cumsum(keep) - 1
    faces = np.asarray(mesh.faces, dtype=np.int64)
    faces = index[faces[keep[faces].all(axis=1)]]
    return replace(
        mesh, vertices=mesh.vertices[keep], faces=faces, intensity=mesh.intensity[keep],
        labels=labels[keep], label_prob=prob[keep],
    )  # fmt: skip


def attach_poses(
    objects: list[SceneObject],
    label: int,
    model_centroid: np.ndarray,
    poses: Iterable[Mapping[str, Any]],
    margin: float = 0.0,
) -> int:
    """Give each located pose (``locate.json`` instance: R, t, s) to the object of ``label`` whose
    bounding box (grown by ``margin``) holds the placed model centroid, nearest centroid first;
    returns how many poses found an object."""
    c = np.asarray(model_centroid, dtype=float)
    attached = 0
    for pose in poses:
        R, t, s = np.asarray(pose["R"], float), np.asarray(pose["t"], float), float(pose["s"])
        p = s * R @ c + t
        hits = [
            o
            for o in objects
            if o.label == label
            and o.pose is None
            and np.all(p >= o.bbox_min - margin)
            and np.all(p <= o.bbox_max + margin)
        ]
        if hits:
            best = min(hits, key=lambda o: float(np.linalg.norm(o.centroid - p)))
            best.pose = dict(pose)
            attached += 1
    return attached


def write_objects_json(path: str | Path, objects: list[SceneObject]) -> None:
    """``objects.json``: ``{"objects": [{id, label, name, vertex_count, centroid, bbox_min,
    bbox_max, pose}]}``, full precision, written atomically."""
    atomic_write_json(path, {"objects": [o.to_json() for o in objects]})
