"""Mesh extraction from the sparse TSDF: marching cubes per block, stitched and welded.

Each block is meshed with a one-voxel padding taken from its +x/+y/+z neighbours, so the cubes
between two blocks belong to exactly one of them and the surfaces stitch; vertices that two
blocks both produce on their shared plane are welded by position. A vertex whose edge touches
an unobserved voxel is dropped with its triangles (voxblox's rule: every corner must be known),
so unobserved space never produces a spurious surface. Per-vertex intensity and label
distribution are interpolated along the vertex's edge from the voxels that hold them.
Triangle normals point towards free space (positive TSDF), i.e. towards the observer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from skimage.measure import marching_cubes as _skimage_marching_cubes

from chimera.semantics.voxel_grid import VoxelGrid, hash_find, pack_key


@dataclass(frozen=True)
class Mesh:
    """Triangle mesh with per-vertex intensity [0, 255], label id (0 = none) and its probability."""

    vertices: np.ndarray  # (V, 3) float64, world frame
    faces: np.ndarray  # (F, 3) int64
    intensity: np.ndarray  # (V,) float32
    labels: np.ndarray  # (V,) uint8
    label_prob: np.ndarray  # (V,) float32

    def area(self) -> float:
        """Surface area [m^2]."""
        if len(self.faces) == 0:
            return 0.0
        a, b, c = (self.vertices[self.faces[:, i]] for i in range(3))
        return float(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())


@njit(cache=True, nogil=True)
def _padded_block(hkeys, hslots, tsdf, weight, bc, block_size):
    """(B+1)^3 TSDF and weight of a block plus the first layer of its +x/+y/+z neighbours."""
    b = block_size
    p = b + 1
    vol = np.zeros((p, p, p), np.float32)
    wvol = np.zeros((p, p, p), np.float32)
    for ox in range(2):
        for oy in range(2):
            for oz in range(2):
                slot = hash_find(hkeys, hslots, pack_key(bc[0] + ox, bc[1] + oy, bc[2] + oz))
                if slot < 0:
                    continue
                for x in range(b if ox == 0 else 1):
                    for y in range(b if oy == 0 else 1):
                        for z in range(b if oz == 0 else 1):
                            lv = (x * b + y) * b + z
                            vol[x + ox * b, y + oy * b, z + oz * b] = tsdf[slot, lv]
                            wvol[x + ox * b, y + oy * b, z + oz * b] = weight[slot, lv]
    return vol, wvol


@njit(cache=True, nogil=True)
def _locate(hkeys, hslots, idx, block_size):
    """Slot and local index of global voxel indices (N, 3); slot -1 when the block is absent."""
    n = idx.shape[0]
    slots = np.empty(n, np.int64)
    local = np.empty(n, np.int64)
    b = block_size
    for i in range(n):
        bx = idx[i, 0] // b
        by = idx[i, 1] // b
        bz = idx[i, 2] // b
        slots[i] = hash_find(hkeys, hslots, pack_key(bx, by, bz))
        local[i] = ((idx[i, 0] - bx * b) * b + (idx[i, 1] - by * b)) * b + (idx[i, 2] - bz * b)
    return slots, local


def _mesh_block(
    grid: VoxelGrid, slot: int, min_weight: float
) -> tuple[np.ndarray, np.ndarray] | None:
    """Vertices (global voxel units, float) and faces of one block, or None when empty."""
    bc = grid.block_coords[slot]
    vol, wvol = _padded_block(
        grid.hash_keys, grid.hash_slots, grid.tsdf, grid.weight, bc, grid.block_size
    )
    known = wvol > min_weight
    if not known.any():
        return None
    known_vals = vol[known]
    if known_vals.min() >= 0.0 or known_vals.max() <= 0.0:
        return None
    verts, faces, _, _ = _skimage_marching_cubes(vol, level=0.0, allow_degenerate=False)
    if len(faces) == 0:
        return None
    lo = np.floor(verts).astype(np.int64)
    hi = np.ceil(verts).astype(np.int64)
    ok = known[lo[:, 0], lo[:, 1], lo[:, 2]] & known[hi[:, 0], hi[:, 1], hi[:, 2]]
    faces = faces[ok[faces].all(axis=1)]
    if len(faces) == 0:
        return None
    return verts + bc * grid.block_size, faces


def _weld(verts: np.ndarray, faces: np.ndarray, block_size: int) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices at the same position (to 1/1024 voxel), drop degenerate and unused ones.

    Marching cubes already shares vertices inside a block, so only vertices on a block's face
    plane (or at a voxel corner, where edges meet) can coincide: just those are sorted.
    Returns the index of each kept vertex in ``verts`` and the re-indexed faces.
    """
    q = np.round(verts * 1024.0).astype(np.int64)
    cand = ((q % (1024 * block_size)) == 0).any(axis=1) | ((q % 1024) == 0).all(axis=1)
    ci = np.flatnonzero(cand)
    qc = q[ci]
    inverse = np.arange(len(verts))
    if len(ci):
        lo = qc.min(axis=0)
        span = qc.max(axis=0) - lo
        if np.all(span < 1 << 21):  # one int64 key per vertex: a 1-D unique is ~10x faster
            r = qc - lo
            key = (r[:, 0] << 42) | (r[:, 1] << 21) | r[:, 2]
            _, first, inv = np.unique(key, return_index=True, return_inverse=True)
        else:
            _, first, inv = np.unique(qc, axis=0, return_index=True, return_inverse=True)
        inverse[ci] = ci[first][inv.reshape(-1)]  # every candidate -> its first copy
    faces = inverse[faces]
    keep = (
        (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    )
    faces = faces[keep]
    used = np.zeros(len(verts), bool)
    used[faces.ravel()] = True
    remap = np.cumsum(used) - 1
    return np.flatnonzero(used), remap[faces]


def _vertex_attributes(
    grid: VoxelGrid, verts: np.ndarray, class_ids: np.ndarray, min_weight: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Intensity, label id and label probability, interpolated along each vertex's edge."""
    lo = np.floor(verts).astype(np.int64)
    hi = np.ceil(verts).astype(np.int64)
    t = (verts - lo).max(axis=1)  # only the edge's axis is fractional
    w_ends = []
    data = []
    for end, w in ((lo, 1.0 - t), (hi, t)):
        slots, local = _locate(grid.hash_keys, grid.hash_slots, end, grid.block_size)
        s = np.where(slots >= 0, slots, 0)
        present = (slots >= 0) & (grid.weight[s, local] > min_weight)
        w_ends.append(np.where(present, w, 0.0))
        data.append((s, local))
    # intensity is fused only in the truncation band; carved-only voxels hold none
    w_int = [
        w * (grid.intensity_weight[s, lv] > 0) for w, (s, lv) in zip(w_ends, data, strict=True)
    ]
    isum = w_int[0] + w_int[1]
    intensity = sum(w * grid.intensity[s, lv] for w, (s, lv) in zip(w_int, data, strict=True))
    intensity = intensity / np.where(isum > 0, isum, 1.0)
    n = len(verts)
    if grid.num_classes == 0:
        return intensity.astype(np.float32), np.zeros(n, np.uint8), np.zeros(n, np.float32)
    prob = np.zeros((n, grid.num_classes))
    psum = np.zeros(n)
    for w, (s, lv) in zip(w_ends, data, strict=True):
        wl = w * (grid.label_count[s, lv] > 0)
        prob += wl[:, None] * grid.label_prob[s, lv]
        psum += wl
    labelled = psum > 0
    prob[labelled] /= psum[labelled, None]
    best = prob.argmax(axis=1)
    labels = np.where(labelled, class_ids[best], 0).astype(np.uint8)
    label_prob = np.where(labelled, prob[np.arange(n), best], 0.0).astype(np.float32)
    return intensity.astype(np.float32), labels, label_prob


def extract_mesh(grid: VoxelGrid, class_ids: np.ndarray, min_weight: float = 1e-4) -> Mesh:
    """Marching-cubes mesh of the whole grid with per-vertex intensity and labels."""
    return MeshExtractor(min_weight).extract(grid, class_ids)


class MeshExtractor:
    """Incremental extraction: only blocks whose voxels (or whose +x/+y/+z neighbours, which
    pad them) changed since the previous call are meshed again; the rest come from a cache.

    A block counts as changed when a fingerprint of its fields (sums of TSDF, weights, intensity
    weights and label counts) differs: every fused observation adds weight, and a TSDF change
    at capped weight moves the TSDF sum.

    ``max_blocks`` bounds one call's work: beyond it, the changed blocks that waited longest
    (then by slot) are meshed and the others wait for the next call, which meshes them first;
    ``extract(..., complete=True)`` meshes every waiting block (the final mesh).
    """

    def __init__(self, min_weight: float = 1e-4, max_blocks: int = 0):
        self.min_weight = float(min_weight)
        self.max_blocks = int(max_blocks)
        self._fingerprint = np.zeros(0)
        self._blocks: dict[int, tuple[np.ndarray, ...]] = {}
        self._waiting: dict[int, int] = {}  # changed block slot -> call it was first deferred at
        self._calls = 0
        self._mesh: Mesh | None = None  # the last result, returned again while nothing changed
        self.remeshed = 0  # blocks meshed by the last call
        self.deferred = 0  # changed blocks the last call left for the next

    def _fingerprints(self, grid: VoxelGrid) -> np.ndarray:
        n = grid.num_blocks
        fp = grid.weight[:n].sum(axis=1, dtype=np.float64)
        for field in (grid.tsdf, grid.intensity_weight, grid.label_count):
            fp = fp * 1.000001 + field[:n].sum(axis=1, dtype=np.float64)
        return fp

    def _dirty_slots(self, grid: VoxelGrid, fp: np.ndarray) -> np.ndarray:
        old = len(self._fingerprint)
        changed = np.ones(len(fp), bool)
        changed[:old] = fp[:old] != self._fingerprint
        slots = set(np.flatnonzero(changed).tolist())
        for slot in np.flatnonzero(changed):  # blocks whose padding reads this one
            bx, by, bz = (int(c) for c in grid.block_coords[slot])
            for ox in (0, 1):
                for oy in (0, 1):
                    for oz in (0, 1):
                        if ox or oy or oz:
                            other = grid.find_block(bx - ox, by - oy, bz - oz)
                            if other >= 0:
                                slots.add(other)
        return np.array(sorted(slots), dtype=np.int64)

    def extract(self, grid: VoxelGrid, class_ids: np.ndarray, complete: bool = False) -> Mesh:
        class_ids = np.asarray(class_ids, np.int64)
        fp = self._fingerprints(grid)
        dirty = self._dirty_slots(grid, fp)
        self._calls += 1
        if self._waiting:
            dirty = np.union1d(dirty, np.fromiter(self._waiting, np.int64, len(self._waiting)))
        if self.max_blocks and not complete and len(dirty) > self.max_blocks:
            since = np.array([self._waiting.get(int(b), self._calls) for b in dirty])
            order = np.lexsort((dirty, since))  # longest waiting first, then by slot
            later = dirty[order[self.max_blocks :]]
            dirty = np.sort(dirty[order[: self.max_blocks]])
            self._waiting = {int(b): self._waiting.get(int(b), self._calls) for b in later}
        else:
            self._waiting = {}
        self.deferred = len(self._waiting)
        meshed: list[tuple[int, np.ndarray, np.ndarray]] = []
        for slot in dirty.tolist():
            out = _mesh_block(grid, slot, self.min_weight)
            if out is None:
                self._blocks.pop(slot, None)
            else:
                meshed.append((slot, *out))
        if meshed:  # attributes of all re-meshed blocks in one vectorized pass
            attrs = _vertex_attributes(
                grid, np.concatenate([m[1] for m in meshed]), class_ids, self.min_weight
            )
            ends = np.cumsum([len(m[1]) for m in meshed])
            starts = ends - np.array([len(m[1]) for m in meshed])
            for (slot, v, f), lo, hi in zip(meshed, starts, ends, strict=True):
                self._blocks[slot] = (v, f, *(a[lo:hi] for a in attrs))
        self._fingerprint = fp
        self.remeshed = len(dirty)
        if self._mesh is not None and len(dirty) == 0:
            return self._mesh
        if not self._blocks:
            empty = np.zeros(0, np.float32)
            return Mesh(
                np.zeros((0, 3)), np.zeros((0, 3), np.int64), empty, np.zeros(0, np.uint8), empty
            )
        parts = [self._blocks[k] for k in sorted(self._blocks)]
        sizes = np.cumsum([0] + [len(p[0]) for p in parts])
        verts = np.concatenate([p[0] for p in parts])
        faces = np.concatenate([p[1] + o for p, o in zip(parts, sizes[:-1], strict=True)])
        idx, faces = _weld(verts, faces.astype(np.int64), grid.block_size)
        intensity, labels, label_prob = (
            np.concatenate([p[i] for p in parts])[idx] for i in (2, 3, 4)
        )
        self._mesh = Mesh(
            (verts[idx] + 0.5) * grid.voxel_size, faces, intensity, labels, label_prob
        )
        return self._mesh
