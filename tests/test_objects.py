"""Object instances from a labelled mesh: connected components per label, boxes, poses, JSON."""

from __future__ import annotations

import json

import numpy as np
import pytest

from chimera.io.euroc import LabelTable
from chimera.semantics.objects import (
    attach_poses,
    map_objects,
    object_instances,
    write_objects_json,
)

CUBE = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
CUBE_FACES = np.array(
    [
        [0, 1, 3],
        [0, 3, 2],
        [4, 6, 7],
        [4, 7, 5],
        [0, 4, 5],
        [0, 5, 1],
        [2, 3, 7],
        [2, 7, 6],
        [0, 2, 6],
        [0, 6, 4],
        [1, 5, 7],
        [1, 7, 3],
    ]
)


def box_mesh(lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return lo + CUBE * (hi - lo), CUBE_FACES.copy()


def assemble(parts):
    verts, faces, labels, off = [], [], [], 0
    for (v, f), lab in parts:
        verts.append(v)
        faces.append(f + off)
        labels.append(np.full(len(v), lab))
        off += len(v)
    return np.concatenate(verts), np.concatenate(faces), np.concatenate(labels)


def test_two_boxes_on_a_floor_give_two_instances_with_exact_boxes():
    floor = (
        np.array([[-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0.0]]),
        np.array([[0, 1, 2], [0, 2, 3]]),
    )
    a = box_mesh([0.0, 0.0, 0.0], [0.4, 0.3, 0.2])
    b = box_mesh([2.0, 1.0, 0.0], [2.5, 1.6, 0.35])
    v, f, lab = assemble([(floor, 1), (a, 9), (b, 9)])
    objs = object_instances(v, lab, f, names={1: "floor", 9: "box"}, ignore=(0, 1), min_vertices=4)
    assert [o.name for o in objs] == ["box", "box"]
    boxes = sorted((tuple(o.bbox_min), tuple(o.bbox_max)) for o in objs)
    assert boxes == [((0.0, 0.0, 0.0), (0.4, 0.3, 0.2)), ((2.0, 1.0, 0.0), (2.5, 1.6, 0.35))]
    for o in objs:
        assert o.vertex_count == 8
        np.testing.assert_allclose(o.centroid, (o.bbox_min + o.bbox_max) / 2)
    with_floor = object_instances(v, lab, f, ignore=(0,), min_vertices=4)
    assert sorted(o.label for o in with_floor) == [1, 9, 9]


def test_touching_pieces_merge_only_with_a_merge_distance():
    left = box_mesh([0, 0, 0], [0.5, 1, 1])
    right = box_mesh([0.5, 0, 0], [1, 1, 1])  # its own vertices on the shared face
    v, f, lab = assemble([(left, 4), (right, 4)])
    assert len(object_instances(v, lab, f, min_vertices=4)) == 2
    merged = object_instances(v, lab, f, merge_distance=1e-6, min_vertices=4)
    assert len(merged) == 1 and merged[0].vertex_count == 16
    np.testing.assert_allclose(merged[0].bbox_max - merged[0].bbox_min, [1, 1, 1])


def test_label_noise_below_min_vertices_is_dropped_and_faceless_input_needs_a_distance():
    v, f, lab = assemble([(box_mesh([0, 0, 0], [1, 1, 1]), 9)])
    lab[0] = 5  # one stray vertex of another class
    objs = object_instances(v, lab, f, min_vertices=3)
    assert [(o.label, o.vertex_count) for o in objs] == [(9, 7)]
    with pytest.raises(ValueError, match="merge_distance"):
        object_instances(v, lab)


def test_poses_attach_to_the_containing_object_and_json_round_trips(tmp_path):
    v, f, lab = assemble([(box_mesh([0, 0, 0], [1, 1, 1]), 9), (box_mesh([3, 0, 0], [4, 1, 1]), 9)])
    objs = object_instances(v, lab, f, names={9: "box"}, min_vertices=4)
    pose = {"R": np.eye(3).tolist(), "t": [3.5, 0.5, 0.5], "s": 1.0, "score": 0.9}
    miss = {"R": np.eye(3).tolist(), "t": [10.0, 0, 0], "s": 1.0}
    assert attach_poses(objs, 9, np.zeros(3), [pose, miss]) == 1
    holder = next(o for o in objs if o.pose is not None)
    assert holder.bbox_min[0] == 3.0
    write_objects_json(tmp_path / "objects.json", objs)
    data = json.loads((tmp_path / "objects.json").read_text())
    assert len(data["objects"]) == 2
    rec = next(o for o in data["objects"] if o["pose"] is not None)
    assert rec["pose"]["t"] == [3.5, 0.5, 0.5] and rec["name"] == "box"
    assert rec["bbox_min"] == [3.0, 0.0, 0.0] and rec["bbox_max"] == [4.0, 1.0, 1.0]


def test_map_objects_names_classes_and_leaves_out_structure():
    wall = box_mesh([-1, -1, 0], [1, -0.9, 2])
    v, f, lab = assemble(
        [(wall, 3), (box_mesh([0, 0, 0], [1, 1, 1]), 9), (box_mesh([2, 2, 0], [3, 3, 1]), 5)]
    )
    table = LabelTable(
        np.array([0, 3, 5, 9]), ["void", "wall", "chair", "box"], np.zeros((4, 3), np.uint8)
    )
    objs = map_objects(v, f, lab, table, min_vertices=4)
    assert sorted(o.name for o in objs) == ["box", "chair"]
