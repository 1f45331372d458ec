"""Sparse, block-hashed voxel storage: memory follows the observed surface, not the bounding box.

Blocks of ``B^3`` voxels are allocated only where a truncation band was observed; an
open-addressing hash (packed block coordinates -> slot) finds them from numba kernels.
Per voxel: TSDF value, weight, intensity and its weight, the posterior probability of every
non-void class and the number of label observations it fused.
"""

from __future__ import annotations

import numpy as np
from numba import njit

EMPTY = np.int64(-1)
_COORD_BIAS = 1 << 20  # block coordinates in [-2^20, 2^20) pack into 21 bits each
_COORD_MASK = (1 << 21) - 1


@njit(cache=True, inline="always")
def pack_key(bx: int, by: int, bz: int) -> int:
    """One int64 per block coordinate triple."""
    return int(
        ((np.int64(bx) + _COORD_BIAS) << 42)
        | ((np.int64(by) + _COORD_BIAS) << 21)
        | (np.int64(bz) + _COORD_BIAS)
    )


@njit(cache=True, inline="always")
def _hash(key: int, mask: int) -> int:
    h = np.uint64(key) * np.uint64(0x9E3779B97F4A7C15)
    return int(np.int64(h >> np.uint64(20)) & mask)


@njit(cache=True, inline="always")
def probe(keys: np.ndarray, key: int, mask: int) -> int:
    """Slot holding ``key`` in an open-addressing table, or the empty slot where it goes."""
    i = _hash(key, mask)
    while keys[i] != EMPTY and keys[i] != key:
        i = (i + 1) & mask
    return i


@njit(cache=True, inline="always")
def table_size(n: int) -> int:
    """Power-of-two table size (at least 1024) that keeps ``n`` keys at most half full."""
    size = 1024
    while size < 2 * n:
        size *= 2
    return size


@njit(cache=True, nogil=True)
def hash_find(keys: np.ndarray, slots: np.ndarray, key: int) -> int:
    """Slot of ``key``, or -1 when the block does not exist."""
    mask = keys.shape[0] - 1
    i = _hash(key, mask)
    while True:
        k = keys[i]
        if k == key:
            return slots[i]
        if k == EMPTY:
            return -1
        i = (i + 1) & mask


@njit(cache=True, nogil=True)
def _hash_insert_new(
    keys: np.ndarray, slots: np.ndarray, new_keys: np.ndarray, first_slot: int
) -> int:
    """Insert the keys not yet present (slots from ``first_slot`` on); returns how many."""
    mask = keys.shape[0] - 1
    n = 0
    for j in range(new_keys.shape[0]):
        key = new_keys[j]
        i = _hash(key, mask)
        while True:
            k = keys[i]
            if k == key:
                break
            if k == EMPTY:
                keys[i] = key
                slots[i] = first_slot + n
                n += 1
                break
            i = (i + 1) & mask
    return n


@njit(cache=True, nogil=True)
def _unpack_keys(keys: np.ndarray) -> np.ndarray:
    out = np.empty((keys.shape[0], 3), np.int32)
    for j in range(keys.shape[0]):
        k = keys[j]
        out[j, 0] = ((k >> 42) & _COORD_MASK) - _COORD_BIAS
        out[j, 1] = ((k >> 21) & _COORD_MASK) - _COORD_BIAS
        out[j, 2] = (k & _COORD_MASK) - _COORD_BIAS
    return out


class VoxelGrid:
    """Block-hashed TSDF + label storage; arrays are indexed ``[slot, local_voxel(, class)]``.

    ``local_voxel = (lx * B + ly) * B + lz`` so ``tsdf[slot].reshape(B, B, B)`` is indexed
    ``[x, y, z]``. Voxel ``(ix, iy, iz)`` has its centre at ``((ix, iy, iz) + 0.5) * voxel_size``.
    """

    # per-block voxel fields, allocated by _alloc (see _fields)
    tsdf: np.ndarray
    weight: np.ndarray
    intensity: np.ndarray
    intensity_weight: np.ndarray
    label_count: np.ndarray
    label_prob: np.ndarray
    block_coords: np.ndarray
    updates: np.ndarray  # per block: fusions that changed it (when tracks_updates)

    def __init__(self, voxel_size: float, block_size: int, num_classes: int, truncation: float):
        self.voxel_size = float(voxel_size)
        self.block_size = int(block_size)
        self.num_classes = int(num_classes)
        self.truncation = float(truncation)
        self.num_blocks = 0
        self.tracks_updates = False  # set by an integrator that bumps ``updates``
        self._keys = np.full(1024, EMPTY, np.int64)
        self._slots = np.full(1024, -1, np.int32)
        self._alloc(64)

    def _fields(self) -> dict[str, tuple[type, tuple[int, ...], float]]:
        """Per-block voxel fields: dtype, shape per block, value of a fresh voxel."""
        b3 = self.block_size**3
        prior = 1.0 / self.num_classes if self.num_classes else 0.0
        return {
            "tsdf": (np.float32, (b3,), self.truncation),
            "weight": (np.float32, (b3,), 0.0),
            "intensity": (np.float32, (b3,), 0.0),
            "intensity_weight": (np.float32, (b3,), 0.0),
            "label_count": (np.float32, (b3,), 0.0),
            "label_prob": (np.float32, (b3, self.num_classes), prior),
        }

    def _alloc(self, capacity: int) -> None:
        """Grow the block arrays. Spare capacity is left unwritten (``np.empty``), so it costs
        address space but no resident memory until :meth:`ensure_blocks` initializes a block:
        the map's memory follows the blocks in use, not the capacity doubling."""
        old = self.num_blocks
        for name, (dtype, shape, _) in self._fields().items():
            arr: np.ndarray = np.empty((capacity, *shape), dtype)
            if old:
                arr[:old] = getattr(self, name)[:old]
            setattr(self, name, arr)
        coords = np.empty((capacity, 3), np.int32)
        if old:
            coords[:old] = self.block_coords[:old]
        self.block_coords = coords
        updates = np.zeros(capacity, np.int64)
        if old:
            updates[:old] = self.updates[:old]
        self.updates = updates

    @property
    def hash_keys(self) -> np.ndarray:
        return self._keys

    @property
    def hash_slots(self) -> np.ndarray:
        return self._slots

    def ensure_blocks(self, keys: np.ndarray) -> int:
        """Allocate every block in ``keys`` (packed, unique) that is missing; returns how many."""
        if keys.size == 0:
            return 0
        worst = self.num_blocks + keys.size
        if 2 * worst > self._keys.size:
            self._rehash(max(2 * self._keys.size, 1 << int(np.ceil(np.log2(4 * worst)))))
        if worst > self.tsdf.shape[0]:
            self._alloc(max(2 * self.tsdf.shape[0], worst))
        added = _hash_insert_new(self._keys, self._slots, keys.astype(np.int64), self.num_blocks)
        if added:
            new = slice(self.num_blocks, self.num_blocks + added)
            for name, (_, _, fill) in self._fields().items():
                getattr(self, name)[new] = fill
            occupied = self._keys != EMPTY
            fresh = self._slots >= self.num_blocks
            sel = occupied & fresh
            self.block_coords[self._slots[sel]] = _unpack_keys(self._keys[sel])
        self.num_blocks += added
        return added

    def _rehash(self, size: int) -> None:
        occupied = self._keys != EMPTY
        old_keys, old_slots = self._keys[occupied], self._slots[occupied]
        self._keys = np.full(size, EMPTY, np.int64)
        self._slots = np.full(size, -1, np.int32)
        order = np.argsort(old_slots)
        _hash_insert_new(self._keys, self._slots, old_keys[order], 0)

    def find_block(self, bx: int, by: int, bz: int) -> int:
        """Slot of a block, -1 when absent."""
        return int(hash_find(self._keys, self._slots, pack_key(bx, by, bz)))

    @property
    def num_voxels(self) -> int:
        return self.num_blocks * self.block_size**3

    def memory_bytes(self) -> int:
        """Bytes held by the allocated blocks (voxel fields + block coordinates) and the hash."""
        n = self.num_blocks
        per_block = sum(
            getattr(self, f)[:1].nbytes
            for f in (
                "tsdf",
                "weight",
                "intensity",
                "intensity_weight",
                "label_count",
                "label_prob",
                "block_coords",
            )
        )
        return n * per_block + self._keys.nbytes + self._slots.nbytes

    def observed_voxels(self, min_weight: float) -> int:
        return int(np.count_nonzero(self.weight[: self.num_blocks] > min_weight))

    def voxel_centers(self, slot: int) -> np.ndarray:
        """World coordinates (B^3, 3) of a block's voxel centres, in ``local_voxel`` order."""
        b = self.block_size
        g = np.indices((b, b, b)).reshape(3, -1).T
        return (self.block_coords[slot] * b + g + 0.5) * self.voxel_size
