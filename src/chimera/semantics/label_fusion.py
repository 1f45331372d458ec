"""Bayesian fusion of per-pixel class labels into per-voxel label distributions.

Measurement model: a confusion matrix ``C[i, j] = P(2D label j | true class i)`` (rows sum to
1), so "chair is often read as table" and per-class reliability are expressible; the default is
the symmetric special case (``p`` on the diagonal, ``(1 - p) / (K - 1)`` elsewhere), and
:func:`estimate_confusion` fits one from labelled frames.

What makes 3D better than 2D is that *independent* views outvote a segmenter's mistakes, so the
update is built to count evidence honestly rather than pixel by pixel:

* A frame's pixels in one voxel are one observation, not hundreds: the evidence of a ray bundle
  is the *mean* per-pixel log-likelihood ``e_i = sum_j h_j log C[i, j] / N`` (``h`` the weighted
  label histogram, ``N`` its pixel count; pixels near label or depth edges weigh less, so a
  bundle of doubtful pixels is less than one observation).
* Consecutive frames repeat the same mistakes, so each frame's evidence is scaled by how much
  new viewpoint it brings (``alpha`` in ``[alpha_min, 1]``, set by the integrator).
* The normalized log-posterior is floored at ``-m * g1`` (``g1`` the evidence of one
  independent observation), so any history can be overturned by ``m`` contrary views and the
  posterior never saturates into certainty.

Voxels store the normalized posterior (float32); void (id 0) pixels carry no evidence; ids map
to dense class indices ``0..K-1``.
"""

from __future__ import annotations

import cv2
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


def confusion_matrix(
    num_classes: int, p_correct: float, confusion: list[list[float]] | np.ndarray | None = None
) -> np.ndarray:
    """Row-stochastic (K, K) ``P(label j | class i)``: ``confusion`` renormalized, or symmetric."""
    k = num_classes
    if confusion is not None:
        c = np.asarray(confusion, dtype=np.float64)
        if c.shape != (k, k):
            raise ValueError(
                f"label confusion matrix is {c.shape}, the label table has {k} classes"
            )
        if not np.isfinite(c).all() or (c < 0).any() or (c.sum(axis=1) <= 0).any():
            raise ValueError("label confusion matrix needs finite, non-negative, non-zero rows")
        c = np.maximum(c / c.sum(axis=1, keepdims=True), 1e-6)  # no label is impossible
        return c / c.sum(axis=1, keepdims=True)
    if k < 2:
        return np.ones((k, k))
    c = np.full((k, k), (1.0 - p_correct) / (k - 1))
    np.fill_diagonal(c, p_correct)
    return c


def estimate_confusion(
    predicted: np.ndarray, truth: np.ndarray, label_ids: np.ndarray, smoothing: float = 1.0
) -> np.ndarray:
    """Confusion matrix ``(N_ij + beta) / (N_i + K beta)`` from labelled pixels (void skipped)."""
    table = class_index_table(label_ids)
    k = int((table >= 0).sum())
    t = table[np.asarray(truth, np.uint8).ravel()]
    p = table[np.asarray(predicted, np.uint8).ravel()]
    ok = (t >= 0) & (p >= 0)
    counts = np.bincount(t[ok] * k + p[ok], minlength=k * k).reshape(k, k).astype(np.float64)
    counts += smoothing
    return counts / counts.sum(axis=1, keepdims=True)


def single_view_gain(confusion: np.ndarray) -> float:
    """Evidence [nats] of one correct observation over the most confusable class (median)."""
    k = confusion.shape[0]
    if k < 2:
        return 0.0
    logc = np.log(confusion)
    # a label z = i moves class i ahead of class j by log C[i, i] - log C[j, i]
    margins = [np.min(np.delete(logc[i, i] - logc[:, i], i)) for i in range(k)]
    return float(max(np.median(margins), 1e-3))


def label_weights(
    labels: np.ndarray, depth: np.ndarray, radius: float, edge_weight: float
) -> np.ndarray:
    """Per-pixel label weight (H, W) float32: ``edge_weight`` on a label or depth edge, rising
    linearly to 1 at ``radius`` px from it.

    Segmenters misplace outlines by a few pixels, and an edge pixel's ray may carry the
    foreground label onto the background (or the reverse), so labels near edges are the least
    reliable evidence."""
    # outlines of regions, not of isolated pixels (salt-and-pepper noise is no outline)
    lab = cv2.medianBlur(np.ascontiguousarray(labels, np.uint8), 5)
    edge = np.zeros(lab.shape, bool)
    edge[:, 1:] |= lab[:, 1:] != lab[:, :-1]
    edge[1:, :] |= lab[1:, :] != lab[:-1, :]
    z = np.asarray(depth, np.float32)
    valid = z > 0
    # depth discontinuity: neighbours differ by more than 5 % (or one of them is missing)
    jump_x = np.abs(z[:, 1:] - z[:, :-1]) > 0.05 * np.maximum(z[:, 1:], z[:, :-1])
    jump_y = np.abs(z[1:, :] - z[:-1, :]) > 0.05 * np.maximum(z[1:, :], z[:-1, :])
    edge[:, 1:] |= jump_x & valid[:, 1:] & valid[:, :-1]
    edge[1:, :] |= jump_y & valid[1:, :] & valid[:-1, :]
    edge[:, :-1] |= edge[:, 1:]  # both sides of a horizontal step
    edge[:-1, :] |= edge[1:, :]
    dist = cv2.distanceTransform((~edge).astype(np.uint8), cv2.DIST_L2, 3)
    w = edge_weight + (1.0 - edge_weight) * np.clip(dist / max(radius, 1e-6), 0.0, 1.0)
    return np.ascontiguousarray(w, np.float32)


#: Cap on one update's log factor: keeps ``exp`` finite in float64.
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

    ``p_c <- p_c f_c / Z`` with ``Z = sum_c p_c f_c``: the same as adding ``log f_c`` to
    log-probabilities and renormalizing with log-sum-exp. The floor keeps classes revisable.
    """
    k = prob.shape[0]
    z = 0.0
    for c in range(k):
        z += prob[c] * factors[c]
    inv_z = 1.0 / z
    for c in range(k):
        v = prob[c] * factors[c] * inv_z
        prob[c] = v if v > floor else floor


@njit(cache=True, nogil=True)
def fuse_histogram(prob: np.ndarray, counts: np.ndarray, gain: float, floor: float) -> None:
    """Per-pixel Bayesian update by a label histogram (every pixel independent; a reference)."""
    fuse_factors(prob, likelihood_factors(counts, gain), floor)


@njit(cache=True, nogil=True)
def bundle_evidence(hist: np.ndarray, n_pixels: float, log_lik: np.ndarray) -> np.ndarray:
    """Mean per-pixel log-likelihood (K,) of a weighted label histogram, shifted to max 0."""
    k = log_lik.shape[0]
    e = np.zeros(k)
    if n_pixels <= 0.0:
        return e
    for i in range(k):
        s = 0.0
        for j in range(k):
            if hist[j] > 0.0:
                s += hist[j] * log_lik[i, j]
        e[i] = s / n_pixels
    top = e.max()
    for i in range(k):
        e[i] -= top
    return e


@njit(cache=True, inline="always")
def fuse_evidence(prob: np.ndarray, evidence: np.ndarray, scale: float, floor: float) -> None:
    """In-place ``log p += scale * evidence``, renormalized and floored."""
    k = prob.shape[0]
    f = np.empty(k)
    for c in range(k):
        f[c] = np.exp(max(scale * evidence[c], -MAX_LOG_FACTOR))
    fuse_factors(prob, f, floor)


def posterior(
    prior_log_prob: np.ndarray, counts: np.ndarray, label_probability: float
) -> np.ndarray:
    """Reference per-pixel posterior (K,) under the symmetric model, float64, no floor."""
    k = counts.shape[-1]
    logp = prior_log_prob + measurement_gain(label_probability, k) * counts
    logp = logp - logp.max(axis=-1, keepdims=True)
    p = np.exp(logp)
    return p / p.sum(axis=-1, keepdims=True)
