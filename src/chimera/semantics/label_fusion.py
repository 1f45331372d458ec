"""Bayesian fusion of per-pixel class labels into per-voxel label distributions.

Measurement model: a pixel reports the voxel's true class with probability ``p``; otherwise one
of the other ``K - 1`` classes, uniformly. For a histogram ``n`` of observed labels the
log-likelihood of class ``c`` is ``n_c ln p + (N - n_c) ln((1 - p) / (K - 1))``; the term in ``N``
is shared by all classes and cancels in the normalization, leaving ``n_c * gain`` with
``gain = ln p - ln((1 - p) / (K - 1))``. Voxels store the posterior itself (float32), which is
renormalized after every update and floored, so it stays bounded and a voxel can still change
its mind -- unlike Kimera-Semantics' unnormalized log sum, which grows without bound and reduces
to a majority vote whatever ``p`` is. The update is done in the probability domain (multiply by
the likelihood ratios, divide by their expectation): exactly log-addition + log-sum-exp, but
with the exponentials computed once per ray instead of once per class and voxel.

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


#: Cap on ``gain * count``: keeps ``exp`` finite in float64 (the posterior is certain long before).
MAX_LOG_FACTOR = 600.0


@njit(cache=True, nogil=True)
def likelihood_factors(counts: np.ndarray, gain: float) -> np.ndarray:
    """Per-class likelihood ratio ``exp(gain * n_c)`` (K,) of a label histogram; 1 if unobserved."""
    out = np.ones(counts.shape[0])
    for c in range(counts.shape[0]):
        if counts[c] > 0:
            out[c] = np.exp(min(gain * counts[c], MAX_LOG_FACTOR))
    return out


@njit(cache=True, inline="always")
def fuse_factors(prob: np.ndarray, factors: np.ndarray, floor: float) -> None:
    """In-place Bayes update of normalized class probabilities (K,) by likelihood ratios (K,).

    ``p_c <- p_c f_c / Z`` with ``Z = sum_c p_c f_c = 1 + sum_c p_c (f_c - 1)``: the same as adding
    ``gain * n_c`` to log-probabilities and renormalizing with log-sum-exp, without any exp per
    voxel (the factors are computed once per ray). Any drift of ``sum p`` from 1 shrinks by ``Z``
    at each update; the floor keeps unlikely classes revisable.
    """
    k = prob.shape[0]
    z = 1.0
    for c in range(k):
        z += prob[c] * (factors[c] - 1.0)
    inv_z = 1.0 / z
    for c in range(k):
        v = prob[c] * factors[c] * inv_z
        prob[c] = v if v > floor else floor


@njit(cache=True, nogil=True)
def fuse_histogram(prob: np.ndarray, counts: np.ndarray, gain: float, floor: float) -> None:
    """In-place Bayesian update of a voxel's class probabilities (K,) by a label histogram (K,)."""
    fuse_factors(prob, likelihood_factors(counts, gain), floor)


def posterior(
    prior_log_prob: np.ndarray, counts: np.ndarray, label_probability: float
) -> np.ndarray:
    """Reference posterior (K,) of one voxel, computed in float64 without a floor (for checks)."""
    k = counts.shape[-1]
    logp = prior_log_prob + measurement_gain(label_probability, k) * counts
    logp = logp - logp.max(axis=-1, keepdims=True)
    p = np.exp(logp)
    return p / p.sum(axis=-1, keepdims=True)
