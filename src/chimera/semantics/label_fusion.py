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

from typing import TYPE_CHECKING

import cv2
import numpy as np
from numba import njit

from chimera.semantics.voxel_grid import VoxelGrid, hash_find, pack_key

if TYPE_CHECKING:
    from chimera.semantics.config import MappingConfig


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


@njit(cache=True, nogil=True)
def _root(parent: np.ndarray, i: int) -> int:
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@njit(cache=True, nogil=True)
def label_components(labels: np.ndarray, class_of_id: np.ndarray, stride: int):
    """4-connected regions of one label on the ``stride`` sample grid: per sample (flat,
    ``ceil(H / stride) x ceil(W / stride)``) its region (-1: void), and the region count."""
    h, w = labels.shape
    hs = (h + stride - 1) // stride
    ws = (w + stride - 1) // stride
    parent = np.arange(hs * ws)
    cls = np.full(hs * ws, -1, np.int32)
    for vs in range(hs):
        for us in range(ws):
            i = vs * ws + us
            c = class_of_id[labels[vs * stride, us * stride]]
            cls[i] = c
            if c < 0:
                continue
            if us > 0 and cls[i - 1] == c:
                parent[i] = _root(parent, i - 1)
            if vs > 0 and cls[i - ws] == c:
                a = _root(parent, i)
                b = _root(parent, i - ws)
                if a != b:
                    parent[max(a, b)] = min(a, b)
    comp = np.full(hs * ws, -1, np.int32)
    index = np.full(hs * ws, -1, np.int32)
    n = 0
    for i in range(hs * ws):
        if cls[i] < 0:
            continue
        r = _root(parent, i)
        if index[r] < 0:
            index[r] = n
            n += 1
        comp[i] = index[r]
    return comp, n


@njit(cache=True, inline="always")
def _known_class(ix, iy, iz, b, shift, hkeys, hslots, label_prob, label_count, k, min_count,
                 min_prob):  # fmt: skip
    """The map's top class at voxel (ix, iy, iz) when fused from ``min_count`` frames with
    probability ``min_prob`` at least; -1 otherwise (or when its block does not exist)."""
    if shift >= 0:
        bx, by, bz = ix >> shift, iy >> shift, iz >> shift
    else:
        bx, by, bz = ix // b, iy // b, iz // b
    slot = hash_find(hkeys, hslots, pack_key(bx, by, bz))
    if slot < 0:
        return -1
    lv = ((ix - bx * b) * b + (iy - by * b)) * b + (iz - bz * b)
    if label_count[slot, lv] < min_count:
        return -1
    prob = label_prob[slot, lv]
    best = 0
    top = prob[0]
    for c in range(1, k):
        if prob[c] > top:
            top = prob[c]
            best = c
    return best if top >= min_prob else -1


@njit(cache=True, nogil=True)
def component_agreement(
    comp, n_comp, depth, rays, R, t, labels, class_of_id, stride, hkeys, hslots, label_prob,
    label_count, voxel_size, block_size, min_range, max_range, min_count, min_prob,
):  # fmt: skip
    """Per region (``label_components``): its samples, those whose surface voxel the map
    already knows (fused from at least ``min_count`` frames, top class at least ``min_prob``),
    and of those, the ones where the map's class is the region's label."""
    h, w = depth.shape
    hs = (h + stride - 1) // stride
    ws = (w + stride - 1) // stride
    size = np.zeros(n_comp)
    known = np.zeros(n_comp)
    agree = np.zeros(n_comp)
    k = label_prob.shape[2]
    inv_vs = 1.0 / voxel_size
    b = block_size
    # neighbouring samples mostly fall in one voxel (and block): the map's class there is looked
    # up once; power-of-two blocks (the default) find their block by shifts, not divisions
    shift = int(np.log2(b)) if b & (b - 1) == 0 else -1
    last_voxel = (np.int64(0), np.int64(0), np.int64(0))
    best = -2  # the map's class at last_voxel (-1: it does not know it; -2: none looked up)
    for vs in range(hs):
        v = vs * stride
        for us in range(ws):
            g = comp[vs * ws + us]
            if g < 0:
                continue
            size[g] += 1.0
            u = us * stride
            z = depth[v, u]
            if not (z > 0.0) or not np.isfinite(z):
                continue
            x = rays[v, u, 0] * z
            y = rays[v, u, 1] * z
            zc = rays[v, u, 2] * z
            r = np.sqrt(x * x + y * y + zc * zc)
            if r < min_range or r > max_range or zc <= 0.0:
                continue
            ix = np.int64(np.floor((R[0, 0] * x + R[0, 1] * y + R[0, 2] * zc + t[0]) * inv_vs))
            iy = np.int64(np.floor((R[1, 0] * x + R[1, 1] * y + R[1, 2] * zc + t[1]) * inv_vs))
            iz = np.int64(np.floor((R[2, 0] * x + R[2, 1] * y + R[2, 2] * zc + t[2]) * inv_vs))
            if best == -2 or (ix, iy, iz) != last_voxel:
                last_voxel = (ix, iy, iz)
                best = _known_class(
                    ix, iy, iz, b, shift, hkeys, hslots, label_prob, label_count, k, min_count,
                    min_prob,
                )  # fmt: skip
            if best < 0:
                continue
            known[g] += 1.0
            if best == class_of_id[labels[v, u]]:
                agree[g] += 1.0
    return size, known, agree


def region_weights(
    size: np.ndarray, known: np.ndarray, agree: np.ndarray, min_known: float, low: float,
    high: float,
) -> np.ndarray:  # fmt: skip
    """Evidence weight of each region: 1 unless the map already knows ``min_known`` samples of
    it, then rising linearly from 0 at agreement ``low`` to 1 at ``high``.

    Segmenters fail by regions (a wall read as a pillar, a blob of another class): such a region
    contradicts what earlier views fused, where a correct one agrees with it."""
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(known > 0, agree / np.maximum(known, 1.0), 1.0)
        w = np.clip((frac - low) / max(high - low, 1e-6), 0.0, 1.0)
    return np.where(known >= min_known, w, 1.0).astype(np.float32)


#: sample grid of the region check [px] (a 752 x 480 frame: 94 k samples)
REGION_STRIDE = 2


def region_check_weights(
    grid: VoxelGrid, config: MappingConfig, labels: np.ndarray, weights: np.ndarray,
    depth: np.ndarray, rays: np.ndarray, T_world_cam: np.ndarray, class_of_id: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """``weights`` (or ones when empty) times each pixel's region weight (:func:`region_weights`)
    against the map ``grid`` as it is before this frame."""
    c = config
    s = REGION_STRIDE
    comp, n = label_components(labels, class_of_id, s)
    w = np.ones(labels.shape, np.float32) if weights.shape[0] == 0 else weights.copy()
    if n == 0 or grid.num_blocks == 0:
        return w
    size, known, agree = component_agreement(
        comp, n, depth, np.ascontiguousarray(rays, np.float32),
        np.ascontiguousarray(T_world_cam[:3, :3]), np.ascontiguousarray(T_world_cam[:3, 3]),
        labels, class_of_id, s, grid.hash_keys, grid.hash_slots, grid.label_prob,
        grid.label_count, c.voxel_size, c.block_size, c.min_ray_length, c.max_ray_length,
        c.label_region_min_views, c.label_region_min_prob,
    )  # fmt: skip
    lo, hi = c.label_region_agreement
    rw = region_weights(size, known, agree, c.label_region_min_known, lo, hi)
    if rw.min() >= 1.0:
        return w
    h, wd = labels.shape
    ws = (wd + s - 1) // s
    per_sample = np.where(comp >= 0, rw[np.maximum(comp, 0)], 1.0).reshape(-1, ws)
    w *= per_sample[np.arange(h) // s][:, np.arange(wd) // s]
    return w


@njit(cache=True, inline="always")
def _tangent(depth, rays, v, u, dv, du, z0, out):
    """Camera-frame step from pixel (v, u) to its neighbour at (v + dv, u + du) or, on a depth
    edge or a hole, at (v - dv, u - du) (sign kept); False when neither is on the surface."""
    h, w = depth.shape
    best = np.inf
    sign = 0
    for s in (1, -1):
        vv = v + s * dv
        uu = u + s * du
        if vv < 0 or uu < 0 or vv >= h or uu >= w:
            continue
        z = depth[vv, uu]
        if not (z > 0.0) or not np.isfinite(z):
            continue
        jump = abs(z - z0)
        if jump < best and jump < 0.1 * z0:
            best = jump
            sign = s
    if sign == 0:
        return False
    vv = v + sign * dv
    uu = u + sign * du
    z = depth[vv, uu]
    for a in range(3):
        out[a] = sign * (rays[vv, uu, a] * z - rays[v, u, a] * z0)
    return True


#: incidence cosine below which the band in front of a surface stops widening (78 deg)
LABEL_MIN_COS = 0.2


@njit(cache=True, nogil=True)
def label_bands(depth, rays, stride, surface_band, max_band, min_cos):
    """Per label sample (the ``stride`` grid, flat): how far along its ray labels are fused
    [m]: ``surface_band / cos(incidence)`` (at most ``max_band``), so that every voxel within
    ``surface_band`` of the surface (measured along its normal) is labelled, at grazing angles as
    head-on, but no voxel in front of a surface seen head-on takes its label (the background's
    label bled onto the foreground's outline and the rim in front of a wall)."""
    h, w = depth.shape
    hs = (h + stride - 1) // stride
    ws = (w + stride - 1) // stride
    out = np.full(hs * ws, surface_band)
    d = max(stride, 2)
    tx = np.empty(3)
    ty = np.empty(3)
    for vs in range(hs):
        for us in range(ws):
            v = vs * stride
            u = us * stride
            z0 = depth[v, u]
            if not (z0 > 0.0) or not np.isfinite(z0):
                continue
            if not _tangent(depth, rays, v, u, 0, d, z0, tx):
                continue
            if not _tangent(depth, rays, v, u, d, 0, z0, ty):
                continue
            nx = tx[1] * ty[2] - tx[2] * ty[1]
            ny = tx[2] * ty[0] - tx[0] * ty[2]
            nz = tx[0] * ty[1] - tx[1] * ty[0]
            px = rays[v, u, 0]
            py = rays[v, u, 1]
            pz = rays[v, u, 2]
            nn = np.sqrt(nx * nx + ny * ny + nz * nz) * np.sqrt(px * px + py * py + pz * pz)
            if not nn > 0.0:
                continue
            cos = abs(nx * px + ny * py + nz * pz) / nn
            out[vs * ws + us] = min(surface_band / max(cos, min_cos), max_band)
    return out
