"""TSDF integration and meshing against analytic surfaces rendered from exact depth."""

from __future__ import annotations

import numpy as np
import pytest

from chimera.semantics import MappingConfig, TsdfIntegrator, extract_mesh, pinhole_rays
from chimera.semantics.voxel_grid import VoxelGrid
from semantics_scenes import (
    box_distance,
    camera_rays,
    look_at,
    render_box_inside,
    render_plane,
    render_sphere,
)

RAYS = camera_rays().astype(np.float32)
CENTER = np.array([0.0, 0.0, 1.0])
RADIUS = 0.6


def orbit(n: int, radius: float, center: np.ndarray, height: float = 0.3) -> list[np.ndarray]:
    return [
        look_at(center + np.array([radius * np.cos(a), radius * np.sin(a), height]), center)
        for a in np.linspace(0, 2 * np.pi, n, endpoint=False)
    ]


@pytest.fixture(scope="module")
def sphere_map() -> TsdfIntegrator:
    integ = TsdfIntegrator(MappingConfig(voxel_size=0.05))
    for T in orbit(8, 2.0, CENTER, 1.5) + orbit(8, 2.0, CENTER, -1.5) + orbit(6, 2.0, CENTER):
        integ.integrate(render_sphere(T, CENTER, RADIUS, RAYS), T, rays=RAYS)
    return integ


def test_pinhole_rays_match_independent_table() -> None:
    from semantics_scenes import K

    np.testing.assert_allclose(pinhole_rays(K, 160, 120), RAYS, atol=1e-6)


def test_sphere_mesh_lies_on_the_sphere(sphere_map: TsdfIntegrator) -> None:
    mesh = extract_mesh(sphere_map.grid, sphere_map.class_ids)
    err = np.linalg.norm(mesh.vertices - CENTER, axis=1) - RADIUS
    assert len(mesh.vertices) > 1000
    assert np.sqrt(np.mean(err**2)) < 0.01
    assert np.median(np.abs(err)) < 0.005
    # closed surface seen from all around: area close to 4 pi r^2, normals point outwards
    assert mesh.area() == pytest.approx(4 * np.pi * RADIUS**2, rel=0.05)
    a, b, c = (mesh.vertices[mesh.faces[:, i]] for i in range(3))
    outward = np.einsum("ij,ij->i", np.cross(b - a, c - a), (a + b + c) / 3 - CENTER)
    assert np.mean(outward > 0) > 0.99


def test_blocks_are_welded_into_one_watertight_surface(sphere_map: TsdfIntegrator) -> None:
    mesh = extract_mesh(sphere_map.grid, sphere_map.class_ids)
    # no duplicated vertex positions across block seams
    q = np.round(mesh.vertices / 1e-6).astype(np.int64)
    assert len(np.unique(q, axis=0)) == len(q)
    # almost every edge is shared by exactly two triangles (the sphere is closed)
    e = np.sort(mesh.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert np.mean(counts == 2) > 0.99


def test_plane_mesh_within_a_centimetre() -> None:
    normal = np.array([0.0, 0.3, 1.0]) / np.linalg.norm([0.0, 0.3, 1.0])
    point = np.array([0.0, 0.0, 0.0])
    integ = TsdfIntegrator(MappingConfig(voxel_size=0.05))
    for dx in (-0.2, 0.0, 0.2):
        T = look_at(np.array([dx, -0.5, 2.0]), np.array([0.0, 0.0, 0.0]), up=np.array([0, 1.0, 0]))
        gray = np.full(RAYS.shape[:2], 77.0, np.float32)
        integ.integrate(render_plane(T, point, normal, RAYS), T, rays=RAYS, intensity=gray)
    mesh = extract_mesh(integ.grid, integ.class_ids)
    np.testing.assert_allclose(mesh.intensity, 77.0, atol=1e-3)  # carving adds no intensity
    dist = np.abs((mesh.vertices - point) @ normal)
    assert len(mesh.vertices) > 500
    assert np.median(dist) < 0.003 and np.percentile(dist, 90) < 0.01
    # away from the frustum's edges (grazing rays, half-observed bands) every vertex is within 1 cm
    inner = np.linalg.norm(mesh.vertices[:, :2], axis=1) < 0.9
    assert inner.sum() > 200 and dist[inner].max() < 0.01


def test_box_room_from_inside_and_memory_follows_surface() -> None:
    lo, hi = np.array([-2.0, -1.5, 0.0]), np.array([2.0, 1.5, 2.5])
    cfg = MappingConfig(voxel_size=0.05, block_size=8)
    integ = TsdfIntegrator(cfg)
    center = np.array([0.0, 0.0, 1.2])
    for a in np.linspace(0, 2 * np.pi, 10, endpoint=False):
        T = look_at(center, center + np.array([np.cos(a), np.sin(a), -0.2]))
        depth, _ = render_box_inside(T, lo, hi, RAYS)
        integ.integrate(depth, T, rays=RAYS)
    mesh = extract_mesh(integ.grid, integ.class_ids)
    d = box_distance(mesh.vertices, lo, hi)
    assert np.sqrt(np.mean(d**2)) < 0.01
    # every allocated block touches the truncation band around a wall
    g = integ.grid
    side = g.block_size * g.voxel_size
    block_centres = (g.block_coords[: g.num_blocks] + 0.5) * side
    reach = cfg.truncation + np.sqrt(3) / 2 * side
    inside = np.all((block_centres > lo - reach) & (block_centres < hi + reach), axis=1)
    assert inside.all()
    assert box_distance(block_centres, lo - reach, hi + reach).min() >= -1e-9
    near = np.abs(box_distance(block_centres, lo, hi)) <= reach + 1e-9
    assert near.all()
    # a dense grid would also hold the room's interior: here it is never allocated
    axes = [np.arange(np.floor(a / side), np.ceil(b / side)) for a, b in zip(lo, hi, strict=True)]
    dense = (np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3) + 0.5) * side
    interior = box_distance(dense, lo, hi) > reach
    assert interior.sum() > 50
    allocated = {tuple(c) for c in np.round(block_centres / side - 0.5).astype(int)}
    assert not allocated & {tuple(c) for c in np.round(dense[interior] / side - 0.5).astype(int)}


def test_bundled_raycasting_matches_per_point_raycasting() -> None:
    poses = orbit(4, 2.0, CENTER)
    grids, rays = [], []
    for bundle in (True, False):
        cfg = MappingConfig(voxel_size=0.05, bundle_rays=bundle, integration="raycast")
        integ = TsdfIntegrator(cfg)
        for T in poses:
            st = integ.integrate(render_sphere(T, CENTER, RADIUS, RAYS), T, rays=RAYS)
        grids.append(integ.grid)
        rays.append(st.rays)
    a, b = grids
    diffs = []
    for slot in range(a.num_blocks):
        other = b.find_block(*a.block_coords[slot])
        assert other >= 0
        both = (a.weight[slot] > 0) & (b.weight[other] > 0)
        near = both & (np.abs(b.tsdf[other]) < 2 * a.voxel_size)
        diffs.append(a.tsdf[slot][near] - b.tsdf[other][near])
    d = np.concatenate(diffs)
    assert d.size > 1000
    assert np.sqrt(np.mean(d**2)) < 0.01  # a fifth of a voxel
    assert abs(np.mean(d)) < 0.002  # and no bias
    # the same blocks, from several times fewer rays
    assert a.num_blocks == b.num_blocks
    assert rays[0] * 4 < rays[1]


def test_free_space_carving_erases_a_removed_object() -> None:
    lo, hi = np.array([-2.0, -2.0, -1.0]), np.array([2.0, 2.0, 3.0])
    integ = TsdfIntegrator(MappingConfig(voxel_size=0.05))
    T = look_at(np.array([0.0, -1.5, 1.0]), np.array([0.0, 1.0, 1.0]))
    room, _ = render_box_inside(T, lo, hi, RAYS)
    sphere = render_sphere(T, CENTER, 0.3, RAYS)
    with_sphere = np.where((sphere > 0) & (sphere < room), sphere, room)
    integ.integrate(with_sphere, T, rays=RAYS)
    before = extract_mesh(integ.grid, integ.class_ids)
    near_sphere = lambda m: np.sum(np.abs(np.linalg.norm(m.vertices - CENTER, axis=1) - 0.3) < 0.05)  # noqa: E731
    assert near_sphere(before) > 100
    for _ in range(5):
        integ.integrate(room, T, rays=RAYS)
    after = extract_mesh(integ.grid, integ.class_ids)
    assert near_sphere(after) < 0.05 * near_sphere(before)


@pytest.mark.parametrize("integration", ["projective", "raycast"])
def test_rays_beyond_max_length_carve_but_allocate_nothing(integration: str) -> None:
    cfg = MappingConfig(voxel_size=0.05, max_ray_length=1.5, integration=integration)
    integ = TsdfIntegrator(cfg)
    T = look_at(np.array([0.0, 0.0, 3.0]), np.array([0.0, 0.0, 0.0]), up=np.array([0, 1.0, 0]))
    depth = render_plane(T, np.zeros(3), np.array([0, 0, 1.0]), RAYS)  # 3 m away
    st = integ.integrate(depth, T, rays=RAYS)
    if integration == "raycast":
        assert st.rays == 0 and st.clearing_rays > 0
    assert integ.grid.num_blocks == 0 and st.new_blocks == 0


def test_grid_hash_survives_growth() -> None:
    g = VoxelGrid(0.05, 8, 0, 0.2)
    rng = np.random.default_rng(1)
    coords = np.unique(rng.integers(-500, 500, (5000, 3)), axis=0)
    from chimera.semantics.voxel_grid import pack_key

    keys = np.array([pack_key(*c) for c in coords])
    assert g.ensure_blocks(keys[:100]) == 100
    assert g.ensure_blocks(keys) == len(keys) - 100
    assert g.ensure_blocks(keys) == 0
    slots = np.array([g.find_block(*c) for c in coords])
    assert sorted(slots) == list(range(len(coords)))
    np.testing.assert_array_equal(g.block_coords[slots], coords)
    assert g.find_block(10_000, 0, 0) == -1


def test_blocks_start_fresh_and_keep_their_data_across_growth() -> None:
    """Spare capacity is never written (no resident memory); a block is initialized when it is
    allocated, and what earlier blocks hold survives the arrays' doubling."""
    g = VoxelGrid(0.05, 4, 3, 0.15)
    from chimera.semantics.voxel_grid import pack_key

    keys = np.array([pack_key(k, 0, 0) for k in range(300)])
    g.ensure_blocks(keys[:10])
    g.tsdf[:10] = -0.05
    g.label_prob[:10] = [0.8, 0.1, 0.1]
    g.ensure_blocks(keys)  # grows 64 -> 300 slots
    assert g.tsdf.shape[0] >= 300 and g.num_blocks == 300
    np.testing.assert_array_equal(g.tsdf[:10], np.float32(-0.05))
    np.testing.assert_allclose(g.label_prob[:10], np.broadcast_to([0.8, 0.1, 0.1], (10, 64, 3)))
    np.testing.assert_array_equal(g.tsdf[10:300], np.float32(0.15))
    np.testing.assert_array_equal(g.weight[10:300], 0.0)
    np.testing.assert_allclose(g.label_prob[10:300], 1 / 3)


def test_each_ray_updates_exactly_the_voxels_it_crosses() -> None:
    """The two-level (block, voxel) traversal against dense sampling of the ray."""
    from chimera.semantics.voxel_grid import pack_key

    rng = np.random.default_rng(5)
    vs, b = 0.05, 8
    for _ in range(20):
        cfg = MappingConfig(
            voxel_size=vs, block_size=b, constant_weight=True, integration="raycast"
        )
        integ = TsdfIntegrator(cfg)
        origin = rng.uniform(-1, 1, 3)
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        dist = rng.uniform(1.0, 3.0)
        end = dist + integ.config.truncation
        samples = origin + np.outer(np.arange(0, end, 2e-4), d)
        crossed = np.unique(np.floor(samples / vs).astype(int), axis=0)
        sdf = dist - ((crossed + 0.5) * vs - origin) @ d  # projective distance of the centres
        vox = {tuple(v) for v in crossed[sdf > -integ.config.truncation]}
        blocks = {tuple(np.floor(np.array(v) / b).astype(int)) for v in vox}
        integ.grid.ensure_blocks(np.unique([pack_key(*k) for k in blocks]))
        T = np.eye(4)
        T[:3, 3] = origin
        ray = (d / d[2]).reshape(1, 1, 3).astype(np.float32)  # z = 1 ray, camera = world axes
        if d[2] < 0.2:
            continue
        integ.integrate(np.array([[dist * d[2]]], np.float32), T, rays=ray)
        g = integ.grid
        touched = set()
        for slot in range(g.num_blocks):
            for lv in np.flatnonzero(g.weight[slot] > 0):
                lx, ly, lz = lv // (b * b), (lv // b) % b, lv % b
                touched.add(tuple(g.block_coords[slot] * b + np.array([lx, ly, lz])))
        assert vox - touched == set()
        assert len(touched - vox) <= 2  # corners clipped by less than the sampling step


def test_incremental_extraction_equals_full_and_remeshes_only_changed_blocks() -> None:
    from chimera.semantics import MeshExtractor

    lo, hi = np.array([-2.0, -1.5, 0.0]), np.array([2.0, 1.5, 2.5])
    integ = TsdfIntegrator(MappingConfig(voxel_size=0.05, block_size=8))
    extractor = MeshExtractor()
    center = np.array([0.0, 0.0, 1.2])
    poses = [
        look_at(center, center + np.array([np.cos(a), np.sin(a), -0.2]))
        for a in np.linspace(0, 2 * np.pi, 8, endpoint=False)
    ]
    for T in poses:
        integ.integrate(render_box_inside(T, lo, hi, RAYS)[0], T, rays=RAYS)
        incremental = extractor.extract(integ.grid, integ.class_ids)
    full = extract_mesh(integ.grid, integ.class_ids)
    assert len(full.faces) > 1000
    assert len(incremental.faces) == len(full.faces)
    order_i = np.lexsort(incremental.vertices.T)
    order_f = np.lexsort(full.vertices.T)
    np.testing.assert_allclose(incremental.vertices[order_i], full.vertices[order_f], atol=1e-9)
    np.testing.assert_allclose(incremental.intensity[order_i], full.intensity[order_f])
    # Nothing changed since the last call: no block is meshed again.
    again = extractor.extract(integ.grid, integ.class_ids)
    assert extractor.remeshed == 0 and len(again.faces) == len(full.faces)
    # One more view of one wall re-meshes only the blocks it touched and their neighbours.
    integ.integrate(render_box_inside(poses[0], lo, hi, RAYS)[0], poses[0], rays=RAYS)
    extractor.extract(integ.grid, integ.class_ids)
    assert 0 < extractor.remeshed < 0.6 * integ.grid.num_blocks
