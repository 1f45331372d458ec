"""Object instances from a semantic mesh: connected components per label, the seed of a 3D scene
graph (objects -> places -> rooms).

Two vertices of the same class belong to one object when a mesh edge joins them or, with
``merge_distance``, when they lie that close (this bridges the seams and small holes of a mesh
extracted block by block). Each component gets its label, axis-aligned bounding box, centroid and
vertex count; a pose found by ``chimera.gnc.locate`` can be attached to the component it lands in.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from chimera.io.atomic import atomic_write_json
from chimera.io.euroc import LabelTable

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
        f = np.asarray(faces, dtype=np.int64)
        e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        edges.append(e[lab[e[:, 0]] == lab[e[:, 1]]])
    skip = set(int(i) for i in ignore)
    keep_labels = [int(x) for x in np.unique(lab) if int(x) not in skip]
    if merge_distance > 0:
        for lid in keep_labels:
            idx = np.flatnonzero(lab == lid)
            pairs = cKDTree(v[idx]).query_pairs(merge_distance, output_type="ndarray")
            edges.append(idx[pairs.astype(np.int64)])
    e = np.concatenate(edges)
    graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(v), len(v)))
    _, comp = connected_components(graph, directed=False)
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
