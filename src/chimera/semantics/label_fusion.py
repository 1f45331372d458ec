"""Bayesian fusion of per-pixel class labels into per-voxel label distributions.

Measurement model: a pixel reports the voxel's true class with probability ``p``; otherwise one
of the other ``K - 1`` classes, uniformly. For a histogram ``n`` of observed labels the
log-likelihood of class ``c`` is ``n_c ln p + (N - n_c) ln((1 - p) / (K - 1))``; the term in ``N``
is shared by all classes and cancels in the normalization, leaving ``n_c * gain`` with
``gain = ln p - ln((1 - p) / (K - 1))``. After each update the log-probabilities are
renormalized and floored, so they stay bounded and a voxel can still change its
mind -- unlike Kimera-Semantics' unnormalized sum, which grows without bound and reduces to a
majority vote whatever ``p`` is.

Void (id 0) pixels carry no semantic evidence; ids map to dense class indices ``0..K-1``.
"""

from __future__ import annotations

import numpy as np
from numba import njit


def measurement_gain(label_probability: float, num_classes: int) -> float:
    """Log-likelihood ratio of 'label = class' versus 'label = another given class'."""
    if num_classes < 2:
        return 0.0
    wrong = (1.0 - label_probability) / (num_classes - 1)
    return float(np.log(label_probability) - np.log(wrong))


def class_index_table(label_ids: np.ndarray) -> np.ndarray:
    """Lookup (256,) int32: label id -> dense class index (-1 for void id 0 and unknown ids)."""
    table = np.full(256, -1, np.int32)
    k = 0
    for lid in np.asarray(label_ids, dtype=np.int64):
        if lid == 0:
            continue
        if not 0 < lid < 256:
            raise ValueError(f"label id {lid} outside 1..255")
        table[lid] = k
        k += 1
    return table


@njit(cache=True, inline="always")
def fuse_histogram(prob: np.ndarray, counts: np.ndarray, gain: float, floor: float) -> None:
    """In-place Bayesian update of a voxel's class probabilities (K,) with a label histogram (K,).

    Equivalent to adding ``gain * counts`` to the log-probabilities and renormalizing with
    log-sum-exp, but only the observed classes need a log/exp: the others are scaled by one
    shared factor. Computed in float64 and floored at ``floor``.
    """
    k = prob.shape[0]
    m = 0.0  # the unobserved classes' log-scale (0) is a candidate maximum
    for c in range(k):
        if counts[c] > 0:
            v = np.log(max(prob[c], 1e-300)) + gain * counts[c]
            if v > m:
                m = v
    rest = np.exp(-m)
    s = 0.0
    for c in range(k):
        if counts[c] > 0:
            v = np.exp(np.log(max(prob[c], 1e-300)) + gain * counts[c] - m)
        else:
            v = prob[c] * rest
        prob[c] = v
        s += v
    for c in range(k):
        v = prob[c] / s
        prob[c] = v if v > floor else floor


def posterior(
    prior_log_prob: np.ndarray, counts: np.ndarray, label_probability: float
) -> np.ndarray:
    """Reference posterior (K,) of one voxel, computed in float64 without a floor (for checks)."""
    k = counts.shape[-1]
    logp = prior_log_prob + measurement_gain(label_probability, k) * counts
    logp = logp - logp.max(axis=-1, keepdims=True)
    p = np.exp(logp)
    return p / p.sum(axis=-1, keepdims=True)
