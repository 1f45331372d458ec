"""Mesh extraction from the sparse TSDF: marching cubes per block, stitched and welded.

Each block is meshed with a one-voxel padding taken from its +x/+y/+z neighbours, so the cubes
between two blocks belong to exactly one of them and the surfaces stitch; vertices that two
blocks both produce on their shared plane are welded by position. A vertex whose edge touches
an unobserved voxel is dropped with its triangles (voxblox's rule: every corner must be known),
so unobserved space never produces a spurious surface. Per-vertex intensity and label
distribution are interpolated along the vertex's edge from the voxels that hold them.
Triangle normals point towards free space (positive TSDF), i.e. towards the observer.

Cost of an extraction: skimage's (Lewiner) marching cubes on each re-meshed block, then one
numba pass over its vertices (known-face filter, attributes, weld candidates); the blocks that
did not change come from a cache, and the weld hashes only the cached candidates.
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
def _padded_block(hkeys, hslots, tsdf, weight, bc, block_size, min_weight):
    """(B+1)^3 TSDF of a block plus the first layer of its +x/+y/+z neighbours, and whether
    its known voxels (weight above ``min_weight``) hold both signs (else no surface)."""
    b = block_size
    p = b + 1
    vol = np.zeros((p, p, p), np.float32)
    neg = False
    pos = False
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
                            d = tsdf[slot, lv]
                            vol[x + ox * b, y + oy * b, z + oz * b] = d
                            if weight[slot, lv] > min_weight:
                                neg |= d < 0.0
                                pos |= d > 0.0
    return vol, neg and pos


@njit(cache=True, nogil=True)
def _neighbour_slots(hkeys, hslots, bc):
    """Slots (2, 2, 2) of a block and its +x/+y/+z neighbours (-1 where absent)."""
    out = np.empty((2, 2, 2), np.int64)
    for ox in range(2):
        for oy in range(2):
            for oz in range(2):
                out[ox, oy, oz] = hash_find(
                    hkeys, hslots, pack_key(bc[0] + ox, bc[1] + oy, bc[2] + oz)
                )
    return out


@njit(cache=True, nogil=True)
def _block_attributes(
    verts, faces, bc, nb, weight, intensity, intensity_weight, label_count, label_prob,
    class_ids, min_weight, block_size,
):  # fmt: skip
    """Known faces and per-vertex intensity / label of one block's marching-cubes output.

    ``verts`` are in padded-block voxel units; each vertex lies on one voxel edge and is
    interpolated from the edge's two voxels (found among the block and its +x/+y/+z
    neighbours ``nb``). A vertex is known when both voxels are observed; a face when its
    three vertices are. Also returns the global position (1/1024 voxel) of every weld
    candidate: marching cubes shares vertices inside a block, so only vertices on a block's
    face plane (shared with a neighbour) or at a voxel corner (where edges meet) can
    coincide."""
    b = block_size
    n = verts.shape[0]
    nc = label_prob.shape[2]
    known = np.zeros(n, np.bool_)
    inten = np.zeros(n, np.float32)
    labels = np.zeros(n, np.uint8)
    lprob = np.zeros(n, np.float32)
    prob = np.zeros(nc)
    cand = np.zeros(n, np.bool_)
    q = np.empty((n, 3), np.int64)
    for i in range(n):
        on_face = False
        on_corner = True
        for a in range(3):
            qa = np.int64(np.rint((np.float64(verts[i, a]) + bc[a] * b) * 1024.0))
            q[i, a] = qa
            on_face |= qa % (1024 * b) == 0
            on_corner &= qa % 1024 == 0
        cand[i] = on_face or on_corner
        t = 0.0
        lo = np.empty(3, np.int64)
        hi = np.empty(3, np.int64)
        for a in range(3):
            x = np.float64(verts[i, a])
            lo[a] = np.int64(np.floor(x))
            hi[a] = np.int64(np.ceil(x))
            t = max(t, x - lo[a])
        s0, l0 = _slot_local(nb, lo, b)
        s1, l1 = _slot_local(nb, hi, b)
        p0 = s0 >= 0 and weight[s0, l0] > min_weight
        p1 = s1 >= 0 and weight[s1, l1] > min_weight
        known[i] = p0 and p1
        w0 = (1.0 - t) if p0 else 0.0
        w1 = t if p1 else 0.0
        # intensity is fused only in the truncation band; carved-only voxels hold none
        wi0 = w0 if p0 and intensity_weight[s0, l0] > 0 else 0.0
        wi1 = w1 if p1 and intensity_weight[s1, l1] > 0 else 0.0
        val = 0.0
        if p0:
            val += wi0 * intensity[s0, l0]
        if p1:
            val += wi1 * intensity[s1, l1]
        isum = wi0 + wi1
        inten[i] = val / (isum if isum > 0 else 1.0)
        if nc == 0:
            continue
        wl0 = w0 if p0 and label_count[s0, l0] > 0 else 0.0
        wl1 = w1 if p1 and label_count[s1, l1] > 0 else 0.0
        psum = wl0 + wl1
        if psum <= 0:
            continue
        for c in range(nc):
            v = 0.0
            if p0:
                v += wl0 * label_prob[s0, l0, c]
            if p1:
                v += wl1 * label_prob[s1, l1, c]
            prob[c] = v / psum
        best = 0
        for c in range(1, nc):
            if prob[c] > prob[best]:
                best = c
        labels[i] = class_ids[best]
        lprob[i] = prob[best]
    keep = np.empty(faces.shape[0], np.bool_)
    for f in range(faces.shape[0]):
        keep[f] = known[faces[f, 0]] and known[faces[f, 1]] and known[faces[f, 2]]
    ci = np.flatnonzero(cand)
    return keep, inten, labels, lprob, ci, q[ci]


@njit(cache=True, inline="always")
def _slot_local(nb, idx, b):
    """Slot and local voxel index of a padded-block voxel index."""
    ox = 1 if idx[0] >= b else 0
    oy = 1 if idx[1] >= b else 0
    oz = 1 if idx[2] >= b else 0
    slot = nb[ox, oy, oz]
    lv = ((idx[0] - ox * b) * b + (idx[1] - oy * b)) * b + (idx[2] - oz * b)
    return slot, lv


@njit(cache=True, nogil=True)
def _with_padding_readers(hkeys, hslots, block_coords, changed):
    """Changed blocks plus the blocks whose padding reads them (-x/-y/-z neighbours)."""
    out = changed.copy()
    for slot in np.flatnonzero(changed):
        bc = block_coords[slot]
        for ox in range(2):
            for oy in range(2):
                for oz in range(2):
                    if ox or oy or oz:
                        other = hash_find(
                            hkeys, hslots, pack_key(bc[0] - ox, bc[1] - oy, bc[2] - oz)
                        )
                        if other >= 0:
                            out[other] = True
    return np.flatnonzero(out)


@njit(cache=True, nogil=True)
def _fingerprints(n, weight, tsdf, intensity_weight, label_count):
    """One number per block that changes whenever a fusion touches one of its voxels."""
    fp = np.empty(n)
    for s in range(n):
        a = 0.0
        for lv in range(weight.shape[1]):
            a += weight[s, lv]
        for field in (tsdf, intensity_weight, label_count):
            c = 0.0
            for lv in range(weight.shape[1]):
                c += field[s, lv]
            a = a * 1.000001 + c
        fp[s] = a
    return fp


def _mesh_block(
    grid: VoxelGrid, slot: int, class_ids: np.ndarray, min_weight: float
) -> tuple[np.ndarray, ...] | None:
    """Vertices (global voxel units), faces and vertex attributes of one block, or None."""
    bc = grid.block_coords[slot]
    vol, surface = _padded_block(
        grid.hash_keys, grid.hash_slots, grid.tsdf, grid.weight, bc, grid.block_size, min_weight
    )
    if not surface:
        return None
    # degenerate faces (two vertices at one voxel corner) are removed by the weld, which
    # merges every vertex at a voxel corner anyway
    verts, faces, _, _ = _skimage_marching_cubes(vol, level=0.0, allow_degenerate=True)
    verts = np.ascontiguousarray(verts)
    nb = _neighbour_slots(grid.hash_keys, grid.hash_slots, bc)
    keep, intensity, labels, label_prob, cand, q = _block_attributes(
        verts, faces, bc, nb, grid.weight, grid.intensity, grid.intensity_weight,
        grid.label_count, grid.label_prob, class_ids, min_weight, grid.block_size,
    )  # fmt: skip
    faces = faces[keep]
    if len(faces) == 0:
        return None
    return verts + bc * grid.block_size, faces, intensity, labels, label_prob, cand, q


def _weld(
    n: int, faces: np.ndarray, ci: np.ndarray, qc: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Merge the candidate vertices ``ci`` (of ``n``) at the same position ``qc`` (1/1024
    voxel), drop degenerate and unused vertices.

    Returns the index of each kept vertex and the re-indexed faces."""
    inverse = np.arange(n)
    if len(ci):
        lo = qc.min(axis=0)
        span = qc.max(axis=0) - lo
        if np.all(span < 1 << 21):  # one int64 key per vertex: hashed in one pass
            r = qc - lo
            _first_copies(inverse, ci, (r[:, 0] << 42) | (r[:, 1] << 21) | r[:, 2])
        else:
            _, first, inv = np.unique(qc, axis=0, return_index=True, return_inverse=True)
            inverse[ci] = ci[first][inv.reshape(-1)]  # every candidate -> its first copy
    return _reindex(inverse, faces)


@njit(cache=True, nogil=True)
def _first_copies(inverse, ci, key):
    """Point every candidate ``ci[j]`` to the first candidate with the same ``key``."""
    bits = 1
    while (1 << bits) < 2 * len(ci):
        bits += 1
    size = 1 << bits
    table = np.full(size, -1, np.int64)  # open addressing: slot -> candidate position
    shift = np.uint64(64 - bits)
    for j in range(len(ci)):
        # Fibonacci hashing: the product's top bits mix every bit of the packed key
        h = np.int64((np.uint64(key[j]) * np.uint64(0x9E3779B97F4A7C15)) >> shift)
        while table[h] >= 0 and key[table[h]] != key[j]:
            h = (h + 1) & (size - 1)
        if table[h] < 0:
            table[h] = j
        inverse[ci[j]] = ci[table[h]]


@njit(cache=True, nogil=True)
def _reindex(inverse, faces):
    """Faces through ``inverse`` without the degenerate ones; the used vertices, in order."""
    n = inverse.shape[0]
    keep = np.zeros(faces.shape[0], np.bool_)
    used = np.zeros(n, np.bool_)
    for f in range(faces.shape[0]):
        a, b, c = inverse[faces[f, 0]], inverse[faces[f, 1]], inverse[faces[f, 2]]
        if a != b and b != c and a != c:
            keep[f] = True
            used[a] = True
            used[b] = True
            used[c] = True
    remap = np.cumsum(used) - 1
    out = np.empty((np.count_nonzero(keep), 3), np.int64)
    k = 0
    for f in range(faces.shape[0]):
        if keep[f]:
            for i in range(3):
                out[k, i] = remap[inverse[faces[f, i]]]
            k += 1
    return np.flatnonzero(used), out


def extract_mesh(grid: VoxelGrid, class_ids: np.ndarray, min_weight: float = 1e-4) -> Mesh:
    """Marching-cubes mesh of the whole grid with per-vertex intensity and labels."""
    return MeshExtractor(min_weight).extract(grid, class_ids)


class MeshExtractor:
    """Incremental extraction: only blocks whose voxels (or whose +x/+y/+z neighbours, which
    pad them) changed since the previous call are meshed again; the rest come from a cache.

    A block counts as changed when its update counter moved (``grid.tracks_updates``: the
    projective integrator bumps the blocks it fuses, O(blocks) integers to compare) or else
    when a fingerprint of its fields (sums of TSDF, weights, intensity weights and label
    counts) differs: every fused observation adds weight, and a TSDF change at capped weight
    moves the TSDF sum.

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

    def _dirty_slots(self, grid: VoxelGrid, fp: np.ndarray) -> np.ndarray:
        old = len(self._fingerprint)
        changed = np.ones(len(fp), bool)
        changed[:old] = fp[:old] != self._fingerprint
        return _with_padding_readers(grid.hash_keys, grid.hash_slots, grid.block_coords, changed)

    def extract(self, grid: VoxelGrid, class_ids: np.ndarray, complete: bool = False) -> Mesh:
        class_ids = np.asarray(class_ids, np.int64)
        n = grid.num_blocks
        if grid.tracks_updates:  # the integrator counts the fusions of every block
            fp = grid.updates[:n].astype(np.float64)
        else:
            fp = _fingerprints(n, grid.weight, grid.tsdf, grid.intensity_weight, grid.label_count)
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
        for slot in dirty.tolist():
            out = _mesh_block(grid, slot, class_ids, self.min_weight)
            if out is None:
                self._blocks.pop(slot, None)
            else:
                self._blocks[slot] = out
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
        offsets = np.cumsum([0] + [len(p[0]) for p in parts])[:-1]
        verts = np.concatenate([p[0] for p in parts])
        # block-local vertex indices -> indices into the concatenation, one repeat per array
        faces = np.concatenate([p[1] for p in parts]).astype(np.int64)
        faces += np.repeat(offsets, [len(p[1]) for p in parts])[:, None]
        ci = np.concatenate([p[5] for p in parts])
        ci += np.repeat(offsets, [len(p[5]) for p in parts])
        qc = np.concatenate([p[6] for p in parts])
        idx, faces = _weld(len(verts), faces, ci, qc)
        intensity, labels, label_prob = (
            np.concatenate([p[i] for p in parts])[idx] for i in (2, 3, 4)
        )
        self._mesh = Mesh(
            (verts[idx] + 0.5) * grid.voxel_size, faces, intensity, labels, label_prob
        )
        return self._mesh
