"""Putative 3D-3D correspondences from descriptors: nearest neighbours in feature space.

Mutual nearest neighbours (TEASER's Python examples) give few, clean-ish matches; top-k without
the mutual filter is the remedy for symmetric or repeated objects, whose points have near-equal
descriptors (it multiplies the count and the clique cost). Unlike Open3D's
``CorrespondencesFromFeatures`` there is no silent fallback from mutual to one-way matching.
Counts are capped by feature distance so the O(N^2) pair tests of the estimator stay bounded.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def match_features(
    model: np.ndarray,
    scene: np.ndarray,
    *,
    mutual: bool = True,
    k: int = 1,
    max_correspondences: int = 1000,
) -> np.ndarray:
    """(m, 2) index pairs ``[model_index, scene_index]``, best (smallest feature distance) first.

    ``mutual``: keep a model point's nearest scene descriptor only when that scene point's
    nearest model descriptor is the same point; ``k > 1`` adds each model point's k nearest
    scene descriptors (no mutual filter) to the mutual set.
    """
    fa = np.asarray(model, dtype=float)
    fb = np.asarray(scene, dtype=float)
    if len(fa) == 0 or len(fb) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    k = min(k, len(fb))
    d_ab, j_ab = cKDTree(fb).query(fa, k=k)
    d_ab = np.asarray(d_ab).reshape(len(fa), k)
    j_ab = np.asarray(j_ab).reshape(len(fa), k)
    rows = np.arange(len(fa))
    if mutual:
        _, i_ba = cKDTree(fa).query(fb, k=1)
        keep = np.asarray(i_ba)[j_ab[:, 0]] == rows
        pairs = [np.column_stack([rows[keep], j_ab[keep, 0]])]
        dists = [d_ab[keep, 0]]
    else:
        pairs = [np.column_stack([rows, j_ab[:, 0]])]
        dists = [d_ab[:, 0]]
    if k > 1:
        pairs.append(np.column_stack([np.repeat(rows, k - 1), j_ab[:, 1:].ravel()]))
        dists.append(d_ab[:, 1:].ravel())
    pair = np.concatenate(pairs).astype(np.int64)
    dist = np.concatenate(dists)
    pair, first = np.unique(pair, axis=0, return_index=True)
    dist = dist[first]
    order = np.argsort(dist, kind="stable")[:max_correspondences]
    return pair[order]
