"""Projective integration against exact geometry: pixel lookup, SDF values, the ray caster, the
block budget and determinism."""

from __future__ import annotations

import numpy as np
import pytest

from chimera.semantics import MappingConfig, TsdfIntegrator, extract_mesh
from chimera.semantics.projective import pixel_lookup
from semantics_scenes import camera_rays, look_at, render_box_inside, render_plane, render_sphere

RAYS = camera_rays().astype(np.float32)


def _barrel_rays(k1: float = 0.15) -> np.ndarray:
    """z = 1 rays of a barrel-distorted camera: pixel q_d = q (1 + k1 |q|^2), inverted by
    fixed-point iteration (as an undistortion would)."""
    qd = RAYS[..., :2].astype(np.float64)
    q = qd.copy()
    for _ in range(50):
        q = qd / (1.0 + k1 * np.sum(q**2, axis=2, keepdims=True))
    rays = np.ones(RAYS.shape, np.float32)
    rays[..., :2] = q
    return rays


def test_pixel_lookup_returns_the_nearest_pixel_of_a_distorted_camera() -> None:
    rays = _barrel_rays()
    lk = pixel_lookup(rays)
    h, w = rays.shape[:2]
    q = rays[..., :2].reshape(-1, 2).astype(np.float64)
    rng = np.random.default_rng(0)
    # random directions inside the image (not within a pixel of its border)
    pick = rng.integers(0, h * w, 400)
    pick = pick[(pick // w > 1) & (pick // w < h - 2) & (pick % w > 1) & (pick % w < w - 2)]
    pts = q[pick] + rng.uniform(-0.5, 0.5, (len(pick), 2)) * lk.spacing
    cell = ((pts - [lk.x0, lk.y0]) * lk.inv_cell).astype(int)
    found = lk.table[cell[:, 1], cell[:, 0]]
    d_found = np.linalg.norm(q[found] - pts, axis=1)
    d_best = np.min(np.linalg.norm(q[None, :, :] - pts[:, None, :], axis=2), axis=1)
    # nearest to within the table's cell (half a pixel): the lookup is off by at most that much
    assert np.all(d_found - d_best <= lk.spacing * 0.75)
    assert np.mean(d_found - d_best < 1e-9) > 0.6
    # a cell that names a pixel lies within its reach (the pixel's Voronoi cell, ~0.7 pixel)
    cells = np.argwhere(lk.table >= 0)[rng.integers(0, int((lk.table >= 0).sum()), 500)]
    centre = (cells[:, ::-1] + 0.5) / lk.inv_cell + [lk.x0, lk.y0]
    owner = lk.table[cells[:, 0], cells[:, 1]]
    assert np.linalg.norm(q[owner] - centre, axis=1).max() < 2 * lk.spacing


def test_plane_sdf_is_the_distance_along_the_ray() -> None:
    """A plane 2 m away: band voxels hold the range difference to the plane
    along their ray (to the pixel quantization), voxels farther in front are carved."""
    cfg = MappingConfig(voxel_size=0.05, constant_weight=True)
    integ = TsdfIntegrator(cfg)
    T = look_at(np.array([0.013, -0.021, 2.0]), np.zeros(3), up=np.array([0, 1.0, 0]))
    integ.integrate(render_plane(T, np.zeros(3), np.array([0, 0, 1.0]), RAYS), T, rays=RAYS)
    g = integ.grid
    n = g.num_blocks
    centres = np.concatenate([g.voxel_centers(s) for s in range(n)])
    tsdf, weight = g.tsdf[:n].ravel(), g.weight[:n].ravel()
    ray = centres - T[:3, 3]
    r = np.linalg.norm(ray, axis=1)
    truth = T[2, 3] / -ray[:, 2] * r - r  # range to the plane z = 0 along the voxel's ray, - r
    trunc = cfg.truncation
    band = (weight > 0) & (np.abs(truth) < trunc - 0.01)
    assert band.sum() > 3000
    # the voxel's pixel ray differs by < half a pixel (1/240 rad): on a plane 2 m away, seen up
    # to 40 deg off-axis, the range changes by d sin / cos^2 = 2.1 m a radian, < 9 mm
    err = tsdf[band] - truth[band]
    assert np.abs(err).max() < 0.009 and np.sqrt(np.mean(err**2)) < 0.003
    assert abs(err.mean()) < 5e-4
    free = (weight > 0) & (truth > trunc + 0.01)
    assert free.sum() > 1000 and np.all(tsdf[free] == np.float32(trunc))
    assert not np.any((weight > 0) & (truth < -trunc - 0.01))  # nothing behind the band
    mesh = extract_mesh(g, integ.class_ids)
    assert len(mesh.vertices) > 500 and np.abs(mesh.vertices[:, 2]).max() < 0.006


def test_projective_mesh_lies_on_the_sphere_as_the_ray_casters_does() -> None:
    center, radius = np.array([0.0, 0.0, 1.0]), 0.6
    errors = {}
    for integration in ("projective", "raycast"):
        integ = TsdfIntegrator(MappingConfig(voxel_size=0.05, integration=integration))
        for a in np.linspace(0, 2 * np.pi, 6, endpoint=False):
            T = look_at(center + 2.0 * np.array([np.cos(a), np.sin(a), 0.3]), center)
            integ.integrate(render_sphere(T, center, radius, RAYS), T, rays=RAYS)
        mesh = extract_mesh(integ.grid, integ.class_ids)
        assert len(mesh.vertices) > 1000
        errors[integration] = np.abs(np.linalg.norm(mesh.vertices - center, axis=1) - radius)
    e = errors["projective"]
    assert np.median(e) < 0.004 and np.percentile(e, 90) < 0.012
    assert np.median(e) <= 1.2 * np.median(errors["raycast"])


def test_blocks_per_frame_stay_within_the_budget_band_first() -> None:
    lo, hi = np.array([-2.0, -1.5, 0.0]), np.array([2.0, 1.5, 2.5])
    center = np.array([0.0, 0.0, 1.2])
    T = look_at(center, center + np.array([1.0, 0.2, -0.2]))
    depth = render_box_inside(T, lo, hi, RAYS)[0]
    free = TsdfIntegrator(MappingConfig(voxel_size=0.05, block_size=8)).integrate(
        depth, T, rays=RAYS
    )
    assert free.blocks_thinned == 0 and free.blocks_updated > 60
    budget = free.blocks_updated // 3
    st = TsdfIntegrator(
        MappingConfig(voxel_size=0.05, block_size=8, max_blocks_per_frame=budget)
    ).integrate(depth, T, rays=RAYS)
    assert st.blocks_updated == budget
    assert st.blocks_thinned == free.blocks_updated - budget
    assert st.voxels_updated <= budget * 8**3 < free.voxels_updated


@pytest.mark.parametrize("integration", ["projective", "raycast"])
def test_integration_is_deterministic(integration: str) -> None:
    lo, hi = np.array([-2.0, -1.5, 0.0]), np.array([2.0, 1.5, 2.5])
    center = np.array([0.0, 0.0, 1.2])
    labels_ids = np.array([0, 1, 2])
    grids = []
    for _ in range(2):
        integ = TsdfIntegrator(MappingConfig(integration=integration), labels_ids)
        for a in np.linspace(0, 2 * np.pi, 5, endpoint=False):
            T = look_at(center, center + np.array([np.cos(a), np.sin(a), -0.2]))
            depth, face = render_box_inside(T, lo, hi, RAYS)
            integ.integrate(depth, T, rays=RAYS, labels=(face % 2 + 1).astype(np.uint8))
        grids.append(integ.grid)
    a, b = grids
    assert a.num_blocks == b.num_blocks
    for f in ("tsdf", "weight", "label_prob", "label_count", "block_coords"):
        assert getattr(a, f)[: a.num_blocks].tobytes() == getattr(b, f)[: b.num_blocks].tobytes()


def test_auto_integration_ray_casts_dense_stereo_and_projects_measured_depth() -> None:
    """``integration: auto`` picks the ray caster for dense stereo's gappy depth and the faster
    projective path for measured depth; the default is projective for both."""
    from chimera.semantics.config import MappingConfig

    assert MappingConfig(depth_source="stereo").integration_mode == "projective"
    assert MappingConfig(integration="auto").integration_mode == "projective"
    assert MappingConfig(integration="auto", depth_source="stereo").integration_mode == "raycast"


def test_edge_label_weights_are_label_fusions_label_weights() -> None:
    """The compiled label weights give label_fusion.label_weights' numbers (label edges of the
    median labels, depth jumps, holes, NaN) for several radii."""
    from chimera.semantics.label_fusion import label_weights
    from chimera.semantics.projective import edge_label_weights

    rng = np.random.default_rng(3)
    for _ in range(4):
        coarse = rng.integers(0, 5, (6, 8)).astype(np.uint8)
        lab = np.kron(coarse, np.ones((14, 14), np.uint8))[:77, :101].copy()
        lab[rng.random(lab.shape) < 0.03] = 7  # salt noise: the median removes it
        depth = np.kron(rng.uniform(1.0, 3.0, (3, 4)), np.ones((30, 30)))[:77, :101]
        depth = depth.astype(np.float32)
        depth[rng.random(depth.shape) < 0.05] = 0.0
        depth[rng.random(depth.shape) < 0.01] = np.nan
        for radius, weight in ((3.0, 0.1), (6.5, 0.3), (1.0, 0.0)):
            ref = label_weights(lab, depth, radius, weight)
            ours = edge_label_weights(lab, depth, radius, weight)
            assert ours.dtype == np.float32 and ours.shape == ref.shape
            np.testing.assert_allclose(ours, ref, rtol=0, atol=2e-7)
            if radius == 3.0:  # edges and interiors both present
                assert 0.1 < np.mean(ref < 1.0) < 0.9


def test_skipping_hidden_sub_blocks_changes_no_voxel() -> None:
    """Sub-blocks wholly behind the surface are skipped without projecting their voxels: the
    grid is the same as with the skipping test disabled (a range bound no voxel is behind)."""
    from chimera.semantics import projective

    lo, hi = np.array([-2.0, -1.5, 0.0]), np.array([2.0, 1.5, 2.5])
    center = np.array([0.3, -0.2, 1.2])
    cfg = MappingConfig(voxel_size=0.05, block_size=16)
    grids, skipped = [], []
    real = projective.range_pyramid
    for disable in (False, True):
        if disable:
            projective.range_pyramid = lambda *a: np.full_like(real(*a), 1e6)
        try:
            integ = TsdfIntegrator(cfg, np.array([0, 1, 2]))
            for a in np.linspace(0, 2 * np.pi, 4, endpoint=False):
                T = look_at(center, center + np.array([np.cos(a), np.sin(a), -0.3]))
                depth, face = render_box_inside(T, lo, hi, RAYS)
                st = integ.integrate(depth, T, rays=RAYS, labels=(face % 2 + 1).astype(np.uint8))
                skipped.append(st.subblocks_skipped)
        finally:
            projective.range_pyramid = real
        grids.append(integ.grid)
    # a good part of the band blocks' sub-blocks lie behind the walls (64 sub-blocks a block)
    assert sum(skipped[:4]) > 0.2 * 64 * grids[0].num_blocks
    assert sum(skipped[:4]) > sum(skipped[4:])  # disabled: only those outside the image
    a, b = grids
    assert a.num_blocks == b.num_blocks
    for f in ("tsdf", "weight", "label_prob", "label_count"):
        assert getattr(a, f)[: a.num_blocks].tobytes() == getattr(b, f)[: b.num_blocks].tobytes()


def test_range_pyramid_bounds_every_tile_rectangle() -> None:
    """_max_range over any tile rectangle is the maximum of the tiles' ranges (sparse table)."""
    from chimera.semantics import projective

    rng = np.random.default_rng(5)
    lk = pixel_lookup(RAYS)
    ranges = rng.uniform(0.5, 4.0, RAYS.shape[0] * RAYS.shape[1]).astype(np.float32)
    ranges[rng.random(ranges.size) < 0.1] = -1.0  # beyond max range: counts as max range
    lev = projective.range_pyramid(ranges, RAYS.shape[1], lk.tile_pixels, 5.0)
    th, tw = lev.shape[1:]
    for _ in range(200):
        x0, x1 = np.sort(rng.integers(0, tw, 2))
        y0, y1 = np.sort(rng.integers(0, th, 2))
        assert projective._max_range(lev, x0, x1, y0, y1) == lev[0, y0 : y1 + 1, x0 : x1 + 1].max()
    # level 0 bounds every pixel a tile's cells name
    tab = lk.table
    r = np.where(ranges < 0, 5.0, ranges)
    for ty, tx in zip(rng.integers(0, th, 30), rng.integers(0, tw, 30), strict=True):
        cells = tab[ty * 16 : (ty + 1) * 16, tx * 16 : (tx + 1) * 16]
        named = cells[cells >= 0]
        if named.size:
            assert r[named].max() <= lev[0, ty, tx]


def test_label_groups_bundle_the_pixels_of_one_voxel() -> None:
    """Every labelled pixel's group holds exactly the pixels whose points end in its voxel
    (numpy reference), pure groups carry their label and mean weight, mixed ones the mean
    per-pixel log-likelihood of their weighted histogram."""
    from chimera.semantics import projective
    from chimera.semantics.label_fusion import bundle_evidence, class_index_table

    lo, hi = np.array([-2.013, -1.527, 0.011]), np.array([1.987, 1.474, 2.487])  # off the grid
    center = np.array([0.2, 0.1, 1.1])
    T = look_at(center, center + np.array([1.0, 0.3, -0.4]))
    depth, face = render_box_inside(T, lo, hi, RAYS)
    rng = np.random.default_rng(2)
    labels = (face % 3 + 1).astype(np.uint8)
    labels[rng.random(labels.shape) < 0.1] = 2  # mixed bundles
    labels[rng.random(labels.shape) < 0.05] = 0  # void: no group
    weight = rng.uniform(0.1, 1.0, labels.shape).astype(np.float32)
    coi = class_index_table(np.array([0, 1, 2, 3]))
    log_lik = np.log(np.full((3, 3), 0.05) + np.eye(3) * 0.85)
    R, t = np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3])
    depth = depth.astype(np.float32)
    group, pure, scale, evidence = projective.label_groups(
        depth, RAYS, R, t, labels, weight, coi, log_lik, 0.05, 0.1, 5.0, 1,
        *projective.group_hash(depth.size),
    )  # fmt: skip
    # the camera point in float32 (as the depth), then the world point in float64
    cam = [(RAYS[..., a] * depth).ravel() for a in range(3)]
    r = np.sqrt(cam[0] * cam[0] + cam[1] * cam[1] + cam[2] * cam[2])
    ok = (depth.ravel() > 0) & (coi[labels.ravel()] >= 0) & (r >= 0.1) & (r <= 5.0)
    pts = np.stack(
        [R[a, 0] * cam[0] + R[a, 1] * cam[1] + R[a, 2] * cam[2] + t[a] for a in range(3)], axis=1
    )
    keys = np.floor(pts * (1.0 / 0.05)).astype(np.int64)
    assert np.all(group[~ok] == -1) and np.all(group[ok] >= 0)
    _, voxel = np.unique(keys[ok], axis=0, return_inverse=True)
    # the same partition: one group per voxel and one voxel per group
    pairs = np.unique(np.stack([voxel.ravel(), group[ok]]), axis=1)
    assert pairs.shape[1] == voxel.max() + 1 == len(pure)
    cls, w = coi[labels.ravel()][ok], weight.ravel()[ok]
    n_mixed = 0
    for g in rng.choice(len(pure), 300, replace=False):
        members = group[ok] == g
        hist = np.bincount(cls[members], w[members], 3).astype(np.float32)
        if len(np.unique(cls[members])) == 1:
            assert pure[g] == cls[members][0]
            assert scale[g] == pytest.approx(w[members].mean(), rel=1e-5)
        else:
            n_mixed += 1
            ref = bundle_evidence(hist, float(members.sum()), log_lik)
            np.testing.assert_allclose(evidence[-1 - pure[g]], ref, rtol=1e-5, atol=1e-6)
    assert n_mixed > 10
