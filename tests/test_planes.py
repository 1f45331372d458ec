"""Plane detection, tracking and merging on synthetic meshes with known planes."""

from __future__ import annotations

import numpy as np
from scipy.spatial import Delaunay

from chimera.mesher.mesher import Mesh3D
from chimera.mesher.planes import PlaneTracker, detect_planes


def _patch(origin, u, v, n_u: int, n_v: int, step: float, rng, noise: float):
    """A jittered grid on the plane spanned by u, v at origin, triangulated in (u, v)."""
    a, b = np.meshgrid(np.arange(n_u) * step, np.arange(n_v) * step, indexing="ij")
    uv = np.c_[a.ravel(), b.ravel()] + rng.uniform(-0.2, 0.2, (a.size, 2)) * step
    pts = origin + uv[:, :1] * u + uv[:, 1:] * v
    n = np.cross(u, v)
    pts = pts + rng.normal(0.0, noise, (len(pts), 1)) * n
    return pts, Delaunay(uv).simplices


def _mesh(patches) -> Mesh3D:
    verts, faces, off = [], [], 0
    for pts, tri in patches:
        verts.append(pts)
        faces.append(tri + off)
        off += len(pts)
    V = np.concatenate(verts)
    return Mesh3D(np.arange(len(V), dtype=np.int64) + 1000, V, np.concatenate(faces))


def _angle_deg(a, b) -> float:
    return float(np.degrees(np.arccos(min(1.0, abs(a @ b)))))


def test_detects_floor_walls_and_merges_a_split_floor() -> None:
    rng = np.random.default_rng(7)
    ex, ey, ez = np.eye(3)
    tilt = np.array([0.0, np.sin(np.radians(30)), np.cos(np.radians(30))])  # a slanted plane
    side = np.cross(ex, tilt)
    patches = [
        _patch(np.array([0.0, 0.0, 0.0]), ex, ey, 10, 8, 0.25, rng, 0.003),  # floor z=0 ...
        _patch(np.array([3.5, 0.0, 0.0]), ex, ey, 6, 8, 0.25, rng, 0.003),  # ... split by a gap
        _patch(np.array([0.0, 3.0, 0.0]), ex, ez, 10, 8, 0.25, rng, 0.003),  # wall y=3
        _patch(np.array([6.0, 0.0, 0.5]), ey, ez, 10, 6, 0.25, rng, 0.003),  # wall x=6
        _patch(np.array([1.0, 0.5, 2.0]), ex, side, 6, 6, 0.2, rng, 0.003),  # slanted
    ]
    truth = [  # (normal, d) with n·x = d
        (ez, 0.0),
        (ey, 3.0),
        (ex, 6.0),
        (tilt, float(tilt @ np.array([1.0, 0.5, 2.0]))),
    ]
    mesh = _mesh(patches)
    fits = detect_planes(mesh)
    assert len(fits) == len(truth)
    sizes = [len(p[0]) for p in patches]
    for n, d in truth:
        f = min(fits, key=lambda f: _angle_deg(f.normal, n) + abs(abs(f.d) - abs(d)))
        assert _angle_deg(f.normal, n) < 1.0
        assert abs(f.d * np.sign(f.normal @ n) - d) < 0.01
        assert f.rms < 0.006
    floor = min(fits, key=lambda f: _angle_deg(f.normal, ez))
    assert len(floor.landmark_ids) >= 0.95 * (sizes[0] + sizes[1])  # both halves, one plane


def test_a_curved_surface_is_not_a_plane() -> None:
    rng = np.random.default_rng(3)
    a, b = np.meshgrid(np.linspace(0, 2, 12), np.linspace(0, 2, 12), indexing="ij")
    uv = np.c_[a.ravel(), b.ravel()] + rng.uniform(-0.03, 0.03, (a.size, 2))
    r = 1.0  # a cylinder of radius 1 m, 2 m of arc: curvature the RANSAC check must refuse
    pts = np.c_[r * np.sin(uv[:, 0]), uv[:, 1], r * np.cos(uv[:, 0])]
    mesh = Mesh3D(np.arange(len(pts), dtype=np.int64), pts, Delaunay(uv).simplices)
    fits = detect_planes(mesh)
    # whatever survives covers only a nearly flat strip, never the whole patch
    assert all(len(f.landmark_ids) < 0.5 * len(pts) for f in fits)


def test_tracker_associates_merges_and_retires() -> None:
    rng = np.random.default_rng(11)
    ex, ey, ez = np.eye(3)
    cam = np.array([1.0, 1.0, 1.5])
    a = _mesh([_patch(np.zeros(3), ex, ey, 8, 8, 0.25, rng, 0.003)])
    tracker = PlaneTracker(lag_keyframes=3)
    tracker.update(0, detect_planes(a), cam)
    assert len(tracker.planes) == 1
    (p0,) = tracker.planes.values()
    assert p0.normal @ ez > 0.999  # oriented toward the camera above the floor
    # the same floor seen again, shifted 2 cm: the same plane continues
    b = Mesh3D(a.vertex_ids + 500, a.vertices + np.array([0, 0, 0.02]), a.faces)
    tracker.update(1, detect_planes(b), cam)
    assert list(tracker.planes) == [p0.plane_id] and abs(p0.d - 0.02) < 0.005
    assert tracker.counters.detected == 1
    # a plane 0.3 m above is new; then its estimate drops onto the floor and they merge
    c = Mesh3D(a.vertex_ids + 900, a.vertices + np.array([0, 0, 0.3]), a.faces)
    tracker.update(2, detect_planes(c), cam)
    assert len(tracker.planes) == 2 and tracker.counters.detected == 2
    other = max(tracker.planes)
    tracker.set_estimate(other, ez, 0.03)
    tracker.update(3, [], cam)
    assert list(tracker.planes) == [p0.plane_id] and tracker.counters.merged == 1
    assert tracker.last_merges == [(p0.plane_id, other)]
    # unseen for the horizon: retired
    tracker.update(7, [], cam)
    assert not tracker.planes and tracker.counters.retired == 1
