"""Bag-of-binary-words vocabulary (DBoW2-style) for ORB descriptors.

A hierarchical k-majority tree over 256-bit descriptors: each level clusters by Hamming
distance and the leaves are the words. Words carry an IDF weight learnt from the training
images, so features common to every image (sensor noise patterns, uniform edges) weigh little.
Images become L1-normalized TF-IDF vectors; two vectors score ``sum(min(a, b))`` in [0, 1], which
is DBoW2's L1 score ``1 - |a - b|_1 / 2`` for normalized vectors.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np
import scipy.sparse as sp

from chimera.errors import DataError

_POPCOUNT = np.array([bin(i).count("1") for i in range(256)], dtype=np.uint16)


def hamming(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamming distances between (n, 32) and (k, 32) uint8 descriptors → (n, k)."""
    return _POPCOUNT[np.bitwise_xor(a[:, None, :], b[None, :, :])].sum(axis=2, dtype=np.int32)


def _majority(desc: np.ndarray) -> np.ndarray:
    """Bitwise majority vote: the Hamming-space centroid of a cluster."""
    bits = np.unpackbits(desc, axis=1)
    return np.packbits(bits.sum(axis=0) * 2 > len(desc)).astype(np.uint8)


def _kmajority(desc: np.ndarray, k: int, rng: np.random.Generator, iters: int) -> np.ndarray:
    """k-majority clustering with k-means++ seeding; returns (k', 32) centres, k' <= k."""
    n = len(desc)
    if n <= k:
        return desc.copy()
    centres = [desc[rng.integers(n)]]
    d = hamming(desc, centres[0][None])[:, 0].astype(float)
    for _ in range(1, k):
        p = d**2
        if p.sum() == 0:
            break
        c = desc[rng.choice(n, p=p / p.sum())]
        centres.append(c)
        d = np.minimum(d, hamming(desc, c[None])[:, 0])
    C = np.array(centres)
    for _ in range(iters):
        assign = hamming(desc, C).argmin(axis=1)
        new = np.array([_majority(desc[assign == j]) for j in range(len(C)) if np.any(assign == j)])
        if new.shape == C.shape and np.array_equal(new, C):
            break
        C = new
    return C


@dataclass
class Vocabulary:
    """A k-ary tree of descriptor centres; ``nodes[children[i]]`` are node i's children.

    ``words[i]`` is the word id of node i (-1 for inner nodes); ``idf`` is indexed by word id.
    """

    centres: np.ndarray  # (num_nodes, 32) uint8; node 0 is the root (unused centre)
    children: np.ndarray  # (num_nodes, k) int32, -1 where absent
    words: np.ndarray  # (num_nodes,) int32
    idf: np.ndarray  # (num_words,) float64

    @property
    def num_words(self) -> int:
        return len(self.idf)

    @classmethod
    def train(
        cls,
        descriptor_sets: list[np.ndarray],
        branching: int = 10,
        depth: int = 4,
        seed: int = 0,
        iters: int = 8,
    ) -> Vocabulary:
        """Cluster the descriptors of training images; one array of (n_i, 32) uint8 per image."""
        rng = np.random.default_rng(seed)
        all_desc = np.concatenate([d for d in descriptor_sets if len(d)])
        centres: list[np.ndarray] = [np.zeros(32, np.uint8)]
        children: list[list[int]] = [[]]
        stack = [(0, np.arange(len(all_desc)), 0)]
        while stack:
            node, idx, level = stack.pop()
            if level == depth or len(idx) <= 1:
                continue
            C = _kmajority(all_desc[idx], branching, rng, iters)
            assign = hamming(all_desc[idx], C).argmin(axis=1)
            for j, c in enumerate(C):
                child = len(centres)
                centres.append(c)
                children.append([])
                children[node].append(child)
                stack.append((child, idx[assign == j], level + 1))
        num_nodes = len(centres)
        child_arr = np.full((num_nodes, branching), -1, np.int32)
        for i, ch in enumerate(children):
            child_arr[i, : len(ch)] = ch
        leaf = child_arr[:, 0] < 0
        leaf[0] = False
        words = np.full(num_nodes, -1, np.int32)
        words[leaf] = np.arange(leaf.sum(), dtype=np.int32)
        voc = cls(np.array(centres), child_arr, words, np.ones(int(leaf.sum())))
        # IDF: log(N / n_w), n_w = number of training images containing word w.
        doc_freq = np.zeros(voc.num_words)
        for d in descriptor_sets:
            if len(d):
                doc_freq[np.unique(voc.quantize(d))] += 1
        voc.idf = np.log(len(descriptor_sets) / np.maximum(doc_freq, 1.0))
        return voc

    def quantize(self, desc: np.ndarray) -> np.ndarray:
        """Word id of each (n, 32) descriptor, descending the tree greedily (the nearest
        child by Hamming distance, the first of equals)."""
        out = np.empty(len(desc), np.int32)
        if len(desc):
            _quantize(
                _as_words(desc), _as_words(self.centres), np.ascontiguousarray(self.children),
                np.ascontiguousarray(self.words), out,
            )  # fmt: skip
        return out

    def transform(self, desc: np.ndarray) -> dict[int, float]:
        """L1-normalized TF-IDF bag of words of one image."""
        if len(desc) == 0:
            return {}
        w, counts = np.unique(self.quantize(desc), return_counts=True)
        vals = counts * self.idf[w]
        total = vals.sum()
        if total <= 0:
            return {}
        return {int(k): float(v) for k, v in zip(w, vals / total, strict=True) if v > 0}

    def save(self, path: str | Path) -> None:
        from chimera.io.atomic import atomic_open

        arrays = {"centres": self.centres, "children": self.children, "words": self.words}
        arrays["idf"] = self.idf
        # an npz written member by member with a fixed timestamp (np.savez stamps the current
        # time): retraining reproduces the shipped file byte for byte
        with atomic_open(path, "wb") as f, zipfile.ZipFile(f, "w", zipfile.ZIP_DEFLATED) as z:
            for name, array in arrays.items():
                info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.compress_type = zipfile.ZIP_DEFLATED
                with z.open(info, "w") as member:
                    np.lib.format.write_array(member, np.ascontiguousarray(array))

    @classmethod
    def load(cls, path: str | Path) -> Vocabulary:
        try:
            with np.load(path) as z:
                return cls(z["centres"], z["children"], z["words"], z["idf"])
        except (OSError, KeyError, ValueError) as e:
            raise DataError(f"not a Chimera vocabulary file: {e}", path) from None


def _as_words(desc: np.ndarray) -> np.ndarray:
    """(n, 32) uint8 descriptors as (n, 4) uint64 words (popcount on 64 bits at a time)."""
    return np.ascontiguousarray(desc, dtype=np.uint8).view(np.uint64)


_M1, _M2, _M4, _H01 = (
    np.uint64(0x5555555555555555), np.uint64(0x3333333333333333),
    np.uint64(0x0F0F0F0F0F0F0F0F), np.uint64(0x0101010101010101),
)  # fmt: skip
_S1, _S2, _S4, _S56 = np.uint64(1), np.uint64(2), np.uint64(4), np.uint64(56)


@numba.njit(cache=True, nogil=True)
def _popcount(x: np.uint64) -> np.uint64:
    x = x - ((x >> _S1) & _M1)
    x = (x & _M2) + ((x >> _S2) & _M2)
    x = (x + (x >> _S4)) & _M4
    return (x * _H01) >> _S56


@numba.njit(cache=True, nogil=True)
def _quantize(
    desc: np.ndarray, centres: np.ndarray, children: np.ndarray, words: np.ndarray, out: np.ndarray
) -> None:
    """Greedy descent of every descriptor (compiled: the numpy version spent 5 ms a keyframe
    gathering (n, k, 32) byte arrays)."""
    for i in range(desc.shape[0]):
        node = 0
        while children[node, 0] >= 0:
            best, best_d = -1, 1 << 30
            for j in range(children.shape[1]):
                c = children[node, j]
                if c < 0:
                    continue
                d = 0
                for w in range(4):
                    d += int(_popcount(desc[i, w] ^ centres[c, w]))
                if d < best_d:
                    best, best_d = c, d
            node = best
        out[i] = words[node]


def bow_score(a: dict[int, float], b: dict[int, float]) -> float:
    """DBoW2 L1 similarity of two normalized bag-of-words vectors, in [0, 1]."""
    if len(a) > len(b):
        a, b = b, a
    return float(sum(min(v, b[k]) for k, v in a.items() if k in b))


class BowDatabase:
    """Keyframe BoW vectors as sparse blocks: a query costs a few sparse column slices.

    Entries go into sealed CSC blocks of ``block_size`` keyframes (plus one open block rebuilt
    on demand from its vectors, kept as word and weight arrays), so adding is O(1) amortized
    and memory is ~12 bytes per stored word.
    """

    def __init__(self, num_words: int | None = None, block_size: int = 128) -> None:
        self._num_words = num_words
        self._max_word = -1
        self._block_size = block_size
        self._count = 0
        self._sealed: list[sp.csc_matrix] = []
        self._pending: list[tuple[np.ndarray, np.ndarray]] = []  # the open block's vectors
        self._open: sp.csc_matrix | None = None

    def __len__(self) -> int:
        return self._count

    def add(self, bow: dict[int, float]) -> int:
        entry = self._count
        self._count += 1
        words = np.fromiter(bow.keys(), np.int64, len(bow))
        self._pending.append((words, np.fromiter(bow.values(), float, len(bow))))
        if bow:
            self._max_word = max(self._max_word, int(words.max()))
        self._open = None
        if len(self._pending) == self._block_size:
            self._sealed.append(self._block())
            self._pending = []
        return entry

    def _block(self) -> sp.csc_matrix:
        rows = np.repeat(np.arange(len(self._pending)), [len(w) for w, _ in self._pending])
        cols = np.concatenate([w for w, _ in self._pending])
        vals = np.concatenate([v for _, v in self._pending])
        width = self._num_words if self._num_words is not None else self._max_word + 1
        return sp.csc_matrix((vals, (rows, cols)), shape=(len(self._pending), width))

    def query(self, bow: dict[int, float], max_entry: int) -> dict[int, float]:
        """Scores ``sum(min(a, b))`` of every entry with id <= ``max_entry`` sharing a word."""
        if not bow or max_entry < 0:
            return {}
        if self._open is None and self._pending:
            self._open = self._block()
        blocks = self._sealed + ([self._open] if self._open is not None else [])
        words = np.fromiter(bow.keys(), np.int64, len(bow))
        weights = np.fromiter(bow.values(), float, len(bow))
        scores: dict[int, float] = {}
        for b, block in enumerate(blocks):
            start = b * self._block_size
            if start > max_entry:
                break
            inside = words < block.shape[1]
            sub = block[:, words[inside]]
            cols = np.repeat(np.arange(sub.shape[1]), np.diff(sub.indptr))
            per_entry = np.bincount(
                sub.indices, np.minimum(sub.data, weights[inside][cols]), minlength=block.shape[0]
            )
            for r in np.flatnonzero(per_entry[: max_entry - start + 1]):
                scores[start + int(r)] = float(per_entry[r])
        return scores


DEFAULT_VOCABULARY = Path(__file__).with_name("data") / "orb_vocabulary.npz"


def default_vocabulary() -> Vocabulary:
    """The vocabulary shipped with Chimera (trained offline on dead-leaves images, see
    :mod:`chimera.lcd.training`)."""
    return Vocabulary.load(DEFAULT_VOCABULARY)


def orb_descriptors(images: list[np.ndarray], features: int = 800) -> list[np.ndarray]:
    """ORB descriptors of each grayscale image, as the detector computes them."""
    import cv2

    orb = cv2.ORB.create(nfeatures=features, fastThreshold=12)
    out = []
    for img in images:
        _, d = orb.detectAndCompute(img, None)
        out.append(np.zeros((0, 32), np.uint8) if d is None else d)
    return out
