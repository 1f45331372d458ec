"""The projective integrator's label kernels against plain-Python references: the same groups,
numbering and float32 sums as a dictionary over the samples in image order, the same region
agreement as looking every sample's voxel up in the grid."""

from __future__ import annotations

import numpy as np
import pytest

from chimera.semantics import projective
from chimera.semantics.label_fusion import class_index_table, component_agreement
from chimera.semantics.voxel_grid import VoxelGrid, pack_key
from semantics_scenes import camera_rays, look_at, render_box_inside

RAYS = camera_rays().astype(np.float32)
COI = class_index_table(np.array([0, 1, 2, 3]))
LOG_LIK = np.log(np.full((3, 3), 0.05) + np.eye(3) * 0.85)


def _noisy_room(seed: int):
    """A box room seen from inside with 1 cm depth noise: neighbouring pixels alternate
    between voxels, as real depth does, so runs of one voxel are short and keys come back."""
    lo, hi = np.array([-2.013, -1.527, 0.011]), np.array([1.987, 1.474, 2.487])
    center = np.array([0.2, 0.1, 1.1])
    T = look_at(center, center + np.array([1.0, 0.3, -0.4]))
    depth, face = render_box_inside(T, lo, hi, RAYS)
    rng = np.random.default_rng(seed)
    depth = (depth + rng.normal(0.0, 0.01, depth.shape)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.03] = 0.0  # holes
    labels = (face % 3 + 1).astype(np.uint8)
    labels[rng.random(labels.shape) < 0.1] = 2
    labels[rng.random(labels.shape) < 0.05] = 0
    weight = rng.uniform(0.1, 1.0, labels.shape).astype(np.float32)
    return depth, labels, weight, T


def _sample_voxels(depth, T, stride, voxel):
    """Per sample in image order: (v, u, voxel key or None), the voxel as the kernels compute
    it (the camera point in float32, as the depth, the world point in float64)."""
    R, t = T[:3, :3], T[:3, 3]
    out = []
    for v in range(0, depth.shape[0], stride):
        for u in range(0, depth.shape[1], stride):
            z = depth[v, u]
            p = RAYS[v, u] * z  # float32
            r = np.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2])
            if not z > 0 or r < 0.1 or r > 5.0:
                out.append((v, u, None))
                continue
            pw = R @ p.astype(np.float64) + t
            out.append((v, u, tuple(int(np.floor(x / voxel)) for x in pw)))
    return out


@pytest.mark.parametrize("stride", [1, 2])
def test_label_groups_match_a_dictionary_over_the_samples_in_image_order(stride: int) -> None:
    depth, labels, weight, T = _noisy_room(5)
    R, t = np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3])
    group, pure, scale, evidence = projective.label_groups(
        depth, RAYS, R, t, labels, weight, COI, LOG_LIK, 0.05, 0.1, 5.0, stride,
        *projective.group_hash(depth.size),
    )  # fmt: skip
    ids: dict[tuple, int] = {}
    wsum: list[np.float32] = []
    members: list[list[int]] = []
    ref_group = np.full(depth.shape, -1, np.int32)
    for v, u, key in _sample_voxels(depth, T, stride, 0.05):
        c = COI[labels[v, u]]
        if key is None or c < 0:
            continue
        g = ids.setdefault(key, len(ids))  # numbered by first sample
        if g == len(wsum):
            wsum.append(np.float32(0.0))
            members.append([])
        wsum[g] = np.float32(wsum[g] + weight[v, u])  # float32, in image order
        members[g].append(c)
        ref_group[v : v + stride, u : u + stride] = g
    assert len(ids) > 500 and len(pure) == len(ids)
    np.testing.assert_array_equal(group.reshape(depth.shape), ref_group)
    n_mixed = 0
    for g, cls in enumerate(members):
        if len(set(cls)) == 1:
            assert pure[g] == cls[0]
            assert scale[g] == float(wsum[g]) / len(cls)  # exactly: the same sum, same order
        else:
            assert pure[g] == -1 - n_mixed  # mixed rows numbered in group order
            n_mixed += 1
    assert n_mixed == len(evidence) > 10


@pytest.mark.parametrize("block_size", [16, 10])
def test_component_agreement_matches_looking_every_sample_up_in_the_grid(block_size: int) -> None:
    depth, labels, _, T = _noisy_room(6)
    voxel, stride = 0.05, 2
    grid = VoxelGrid(voxel, block_size, 3, 0.15)
    samples = _sample_voxels(depth, T, stride, voxel)
    blocks = {tuple(int(np.floor(x / block_size)) for x in key) for _, _, key in samples if key}
    keys = np.array(sorted(blocks))
    kept = keys[::2]  # half the blocks exist: the other samples find none
    grid.ensure_blocks(np.array([pack_key(*k) for k in kept], np.int64))
    rng = np.random.default_rng(1)
    n = grid.num_blocks
    p = rng.dirichlet([0.3, 0.3, 0.3], (n, block_size**3)).astype(np.float32)
    grid.label_prob[:n] = p
    grid.label_count[:n] = rng.integers(0, 4, (n, block_size**3))
    comp = np.ascontiguousarray(COI[labels[::stride, ::stride]].ravel(), np.int32)  # a class each
    size, known, agree = component_agreement(
        comp, 3, depth, RAYS, np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]),
        labels, COI, stride, grid.hash_keys, grid.hash_slots, grid.label_prob, grid.label_count,
        voxel, block_size, 0.1, 5.0, 2.0, 0.5,
    )  # fmt: skip
    ref = np.zeros((3, 3))
    for i, (v, u, key) in enumerate(samples):
        g = comp[i]
        if g < 0:
            continue
        ref[0, g] += 1
        if key is None:
            continue
        b = [k // block_size for k in key]
        slot = grid.find_block(*b)
        if slot < 0:
            continue
        lx, ly, lz = (k - bb * block_size for k, bb in zip(key, b, strict=True))
        lv = (lx * block_size + ly) * block_size + lz
        prob = grid.label_prob[slot, lv]
        if grid.label_count[slot, lv] < 2.0 or prob.max() < 0.5:
            continue
        ref[1, g] += 1
        ref[2, g] += int(np.argmax(prob)) == COI[labels[v, u]]
    assert ref[1].sum() > 100 and ref[1].sum() < ref[0].sum()
    np.testing.assert_array_equal(np.stack([size, known, agree]), ref)


def test_band_index_names_the_label_sample_of_every_pixel() -> None:
    h, w, s = 7, 10, 3
    idx = projective.band_index(h, w, s).reshape(h, w)
    ws = -(-w // s)
    for v in range(h):
        for u in range(w):
            assert idx[v, u] == (v // s) * ws + u // s
