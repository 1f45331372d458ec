"""Block-wise mesh extraction against one marching-cubes pass over the whole dense grid."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from skimage.measure import marching_cubes

from chimera.semantics import MeshExtractor, extract_mesh
from chimera.semantics import marching_cubes as mc
from chimera.semantics.voxel_grid import VoxelGrid, pack_key

B = 8
VS = 0.05
TRUNC = 3 * VS
CENTER = np.array([0.013, -0.021, 0.007])  # off the voxel lattice: no vertex on a corner
RADIUS = 0.42
CLASS_IDS = np.array([3, 7, 9])


def sphere_grid() -> VoxelGrid:
    """A labelled sphere TSDF over 5^3 blocks (negative and positive block coordinates),
    with an unobserved slab that the mesh must leave open."""
    g = VoxelGrid(VS, B, len(CLASS_IDS), TRUNC)
    rng = np.random.default_rng(5)
    coords = np.indices((5, 5, 5)).reshape(3, -1).T - 2
    g.ensure_blocks(np.array([pack_key(*c) for c in coords], np.int64))
    for slot in range(g.num_blocks):
        p = g.voxel_centers(slot)
        sdf = np.linalg.norm(p - CENTER, axis=1) - RADIUS
        g.tsdf[slot] = np.clip(sdf, -TRUNC, TRUNC)
        seen = p[:, 0] < 0.2  # x >= 0.2 never observed
        g.weight[slot] = np.where(seen, rng.uniform(0.5, 3.0, len(p)), 0.0)
        band = seen & (np.abs(sdf) < TRUNC)
        g.intensity[slot] = np.where(band, rng.uniform(0, 255, len(p)), 0.0)
        g.intensity_weight[slot] = band
        labelled = band & (p[:, 1] > -0.3)  # a labelled cap and an unlabelled one
        g.label_count[slot] = labelled
        prob = rng.dirichlet(np.ones(3), len(p))
        g.label_prob[slot] = np.where(labelled[:, None], prob, 1.0 / 3)
    return g


def dense_reference(g: VoxelGrid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertices [m], intensity and label from marching cubes on the dense grid (one volume,
    so no seams to weld), with voxblox's rule applied per vertex edge."""
    lo = g.block_coords[: g.num_blocks].min(axis=0) * B
    size = (g.block_coords[: g.num_blocks].max(axis=0) + 1) * B - lo + 1  # + the absent layer
    fields = {
        name: np.zeros((*size, *getattr(g, name).shape[2:]), np.float64)
        for name in ("tsdf", "weight", "intensity", "intensity_weight", "label_count", "label_prob")
    }
    for slot in range(g.num_blocks):
        ix = np.indices((B, B, B)).reshape(3, -1).T + g.block_coords[slot] * B - lo
        for name, arr in fields.items():
            arr[ix[:, 0], ix[:, 1], ix[:, 2]] = getattr(g, name)[slot]
    verts, faces, _, _ = marching_cubes(
        fields["tsdf"].astype(np.float32), level=0.0, allow_degenerate=False
    )
    v = verts.astype(np.float64)
    a, b = np.floor(v).astype(int), np.ceil(v).astype(int)
    t = (v - a).max(axis=1)

    def at(name: str, e: np.ndarray) -> np.ndarray:
        return fields[name][e[:, 0], e[:, 1], e[:, 2]]

    known = (at("weight", a) > 1e-4) & (at("weight", b) > 1e-4)
    faces = faces[known[faces].all(axis=1)]
    used = np.unique(faces)
    wa, wb = 1.0 - t, t
    ia, ib = wa * (at("intensity_weight", a) > 0), wb * (at("intensity_weight", b) > 0)
    inten = (ia * at("intensity", a) + ib * at("intensity", b)) / np.maximum(ia + ib, 1e-300)
    la, lb = wa * (at("label_count", a) > 0), wb * (at("label_count", b) > 0)
    prob = la[:, None] * at("label_prob", a) + lb[:, None] * at("label_prob", b)
    label = np.where(la + lb > 0, CLASS_IDS[prob.argmax(axis=1)], 0)
    return (v[used] + lo + 0.5) * VS, inten[used], label[used]


@pytest.fixture(scope="module")
def grid() -> VoxelGrid:
    return sphere_grid()


def test_blockwise_mesh_equals_one_dense_marching_cubes(grid: VoxelGrid) -> None:
    ref_v, ref_i, ref_l = dense_reference(grid)
    mesh = extract_mesh(grid, CLASS_IDS)
    assert len(ref_v) > 800
    # same vertices one to one: seams welded, the unobserved slab left open
    assert len(mesh.vertices) == len(ref_v)
    dist, match = cKDTree(mesh.vertices).query(ref_v)
    assert dist.max() < 1e-6 and len(np.unique(match)) == len(ref_v)
    np.testing.assert_allclose(mesh.intensity[match], ref_i, rtol=1e-5, atol=1e-3)
    assert np.array_equal(mesh.labels[match], ref_l)
    assert set(np.unique(ref_l)) == {0, 3, 7, 9}
    # a closed sphere minus the unobserved cap x >= 0.2: every vertex on the sphere
    r = np.linalg.norm(mesh.vertices - CENTER, axis=1)
    assert np.abs(r - RADIUS).max() < 0.1 * VS
    assert mesh.vertices[:, 0].max() < 0.2


def test_unchanged_grid_meshes_no_block_and_one_voxel_remeshes_its_readers(
    grid: VoxelGrid, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls: list[int] = []
    real = mc._skimage_marching_cubes

    def counted(*args: object, **kwargs: object) -> object:
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(mc, "_skimage_marching_cubes", counted)
    g = sphere_grid()
    extractor = MeshExtractor()
    first = extractor.extract(g, CLASS_IDS)
    assert extractor.remeshed == g.num_blocks and len(calls) > 0
    calls.clear()
    again = extractor.extract(g, CLASS_IDS)
    assert extractor.remeshed == 0 and calls == []
    assert again is first
    # one voxel of block (0, 0, 0) changes: it and its 7 -x/-y/-z neighbours (whose padding
    # reads it) are meshed again, nothing else
    slot = g.find_block(0, 0, 0)
    g.tsdf[slot, 0] -= 0.01
    extractor.extract(g, CLASS_IDS)
    assert extractor.remeshed == 8
    assert len(calls) <= 8


def test_extraction_is_deterministic_and_incremental_equals_full(grid: VoxelGrid) -> None:
    a, b = extract_mesh(grid, CLASS_IDS), extract_mesh(grid, CLASS_IDS)
    for field in ("vertices", "faces", "intensity", "labels", "label_prob"):
        assert getattr(a, field).tobytes() == getattr(b, field).tobytes()
    # a budgeted extractor catches up over several calls to the same mesh
    ext = MeshExtractor(max_blocks=20)
    for _ in range(10):
        inc = ext.extract(grid, CLASS_IDS)
    assert ext.deferred == 0
    for field in ("vertices", "faces", "intensity", "labels", "label_prob"):
        assert getattr(inc, field).tobytes() == getattr(a, field).tobytes()


@pytest.mark.parametrize("integration", ["projective", "raycast"])
def test_integrated_map_remeshes_only_the_fused_blocks(integration: str) -> None:
    from chimera.semantics import MappingConfig, TsdfIntegrator
    from semantics_scenes import camera_rays, look_at, render_box_inside

    rays = camera_rays().astype(np.float32)
    lo, hi = np.array([-2.0, -1.5, 0.0]), np.array([2.0, 1.5, 2.5])
    integ = TsdfIntegrator(MappingConfig(voxel_size=0.05, block_size=8, integration=integration))
    g = integ.grid
    assert g.tracks_updates == (integration == "projective")
    center = np.array([0.0, 0.0, 1.2])
    poses = [
        look_at(center, center + np.array([np.cos(a), np.sin(a), -0.2]))
        for a in np.linspace(0, 2 * np.pi, 6, endpoint=False)
    ]
    extractor = MeshExtractor()
    for T in poses[:5]:
        integ.integrate(render_box_inside(T, lo, hi, rays)[0], T, rays=rays)
        extractor.extract(g, integ.class_ids)
    extractor.extract(g, integ.class_ids)
    assert extractor.remeshed == 0
    before = g.updates[: g.num_blocks].copy()
    tsdf_before = g.tsdf[: g.num_blocks].copy()
    integ.integrate(render_box_inside(poses[5], lo, hi, rays)[0], poses[5], rays=rays)
    inc = extractor.extract(g, integ.class_ids)
    n_old = len(before)
    if integration == "projective":
        fused = np.flatnonzero(g.updates[:n_old] != before)
        # every block whose TSDF moved was counted as fused
        moved = np.flatnonzero((g.tsdf[:n_old] != tsdf_before).any(axis=1))
        assert set(moved) <= set(fused)
        assert 0 < extractor.remeshed <= 8 * (len(fused) + g.num_blocks - n_old)
    assert 0 < extractor.remeshed < g.num_blocks
    full = extract_mesh(g, integ.class_ids)
    for field in ("vertices", "faces", "intensity", "labels", "label_prob"):
        assert getattr(inc, field).tobytes() == getattr(full, field).tobytes()
