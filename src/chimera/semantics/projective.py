"""Projective TSDF + label integration (as Open3D / KinectFusion): voxels look up their pixel.

Per frame: the blocks the depth's truncation band touches are allocated (from a strided pixel
grid, deduplicated in a hash set), then every voxel of those blocks, and of the existing blocks
in front of the measured surface (carving: erases stale surfaces), is projected into the image
and updated from the depth, intensity and label of the pixel it falls on. The work is one pass
over ``blocks x B^3`` voxels with no per-ray traversal, so its cost follows the surface in view.

Any central camera works: a lookup table over the normalized image plane (x/z, y/z) of the
ray table gives the nearest pixel, so distorted and rectified-stereo ray tables need no model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from chimera.semantics.label_fusion import MAX_LOG_FACTOR, bundle_evidence, fuse_factors
from chimera.semantics.voxel_grid import EMPTY, hash_find, pack_key


@dataclass(frozen=True)
class PixelLookup:
    """Nearest pixel (flat index, -1 outside the image) on a grid over the normalized plane."""

    table: np.ndarray  # (Gh, Gw) int32
    x0: float
    y0: float
    inv_cell: float
    ray_norm: np.ndarray  # (H, W) float32: |ray|, range = depth * |ray|
    spacing: float  # median pixel spacing on the normalized plane


@njit(cache=True, nogil=True)
def _rasterize_lookup(q, reach, x0, y0, inv_cell, gh, gw):
    """Voronoi rasterization: every cell within ``reach`` cells of a pixel takes the nearest."""
    h, w = q.shape[0], q.shape[1]
    table = np.full((gh, gw), -1, np.int32)
    best = np.full((gh, gw), np.inf, np.float32)
    for v in range(h):
        for u in range(w):
            r = reach[v, u]
            if not r > 0.0:
                continue
            cx = (q[v, u, 0] - x0) * inv_cell
            cy = (q[v, u, 1] - y0) * inv_cell
            for iy in range(max(int(np.floor(cy - r)), 0), min(int(np.ceil(cy + r)), gh)):
                for ix in range(max(int(np.floor(cx - r)), 0), min(int(np.ceil(cx + r)), gw)):
                    d = (ix + 0.5 - cx) ** 2 + (iy + 0.5 - cy) ** 2
                    if d <= r * r and d < best[iy, ix]:
                        best[iy, ix] = d
                        table[iy, ix] = v * w + u
    return table


def pixel_lookup(rays: np.ndarray, oversample: float = 2.0) -> PixelLookup:
    """Lookup table of a ray table (H, W, 3), cells ``1 / oversample`` of a pixel."""
    rays = np.asarray(rays, np.float64)
    h, w = rays.shape[:2]
    z = rays[..., 2]
    ok = z > 1e-6
    q = np.zeros((h, w, 2))
    q[ok] = rays[ok, :2] / z[ok, None]
    # local spacing: the larger step to a right / lower neighbour (edge pixels copy the inside)
    dx = np.zeros((h, w))
    dy = np.zeros((h, w))
    if w > 1:
        dx[:, :-1] = np.linalg.norm(q[:, 1:] - q[:, :-1], axis=2)
        dx[:, -1] = dx[:, -2]
    if h > 1:
        dy[:-1] = np.linalg.norm(q[1:] - q[:-1], axis=2)
        dy[-1] = dy[-2]
    step = np.maximum(dx, dy) if h > 1 and w > 1 else np.maximum(dx, dy) + (h * w == 1)
    spacing = float(np.median(step[ok])) if ok.any() and np.median(step[ok]) > 0 else 1e-3
    cell = spacing / oversample
    inv_cell = 1.0 / cell
    lo = q[ok].min(axis=0) - 2 * spacing if ok.any() else np.zeros(2)
    hi = q[ok].max(axis=0) + 2 * spacing if ok.any() else np.zeros(2)
    gw, gh = (int(np.ceil((hi[i] - lo[i]) * inv_cell)) + 1 for i in range(2))
    # a pixel owns the cells within half a diagonal of its neighbourhood (its Voronoi cell)
    reach = np.where(ok, 0.5 * np.sqrt(2.0) * np.maximum(step, 1e-12) * inv_cell, 0.0)
    table = _rasterize_lookup(q, reach, lo[0], lo[1], inv_cell, gh, gw)
    norm = np.linalg.norm(rays, axis=2).astype(np.float32)
    return PixelLookup(table, float(lo[0]), float(lo[1]), inv_cell, norm, spacing)


_FLOOR_BIAS = float(1 << 20)  # grid coordinates are within +-2^20 (as pack_key's)


@njit(cache=True, inline="always")
def _camera_point(depth, rays, v, u, min_range, max_range):
    """Pixel (v, u)'s point in the camera frame and its range; range 0 when the depth is
    missing or outside [min_range, max_range] (or behind the camera)."""
    z = depth[v, u]
    if not (z > 0.0) or not np.isfinite(z):
        return 0.0, 0.0, 0.0, 0.0
    x = rays[v, u, 0] * z
    y = rays[v, u, 1] * z
    zc = rays[v, u, 2] * z
    rng = np.sqrt(x * x + y * y + zc * zc)
    if rng < min_range or rng > max_range or zc <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    return x, y, zc, rng


@njit(cache=True, inline="always")
def _floor(x: float) -> int:
    """floor(x) by truncation of a positive number: one instruction, not a libm call."""
    return int(x + _FLOOR_BIAS) - (1 << 20)


@njit(cache=True, nogil=True)
def touched_blocks(
    depth, rays, R, t, stride, min_range, max_range, truncation, voxel_size, block_size
):  # fmt: skip
    """Unique packed keys of the blocks the band ``[-trunc, +trunc]`` of valid pixels touches.

    Pixels are sampled every ``stride`` px and the band at both ends and the middle; a block is
    ``B`` voxels wide, so strides finer than a voxel at ``max_range`` miss no block in practice.
    """
    h, w = depth.shape
    n_est = ((h + stride - 1) // stride) * ((w + stride - 1) // stride) * 3
    size = 1024
    while size < 2 * n_est:
        size *= 2
    mask = size - 1
    seen = np.full(size, EMPTY, np.int64)
    out = np.empty(n_est, np.int64)
    m = 0
    inv_b = 1.0 / (voxel_size * block_size)
    last = int(EMPTY)
    for v in range(0, h, stride):
        for u in range(0, w, stride):
            x, y, zc, rng = _camera_point(depth, rays, v, u, min_range, max_range)
            if rng == 0.0:
                continue
            for s in range(3):
                f = 1.0 + (s - 1) * truncation / rng
                px = x * f
                py = y * f
                pz = zc * f
                key = pack_key(
                    _floor((R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz + t[0]) * inv_b),
                    _floor((R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz + t[1]) * inv_b),
                    _floor((R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz + t[2]) * inv_b),
                )
                if key == last:
                    continue
                last = key
                i = np.int64(np.uint64(key) * np.uint64(0x9E3779B97F4A7C15) >> np.uint64(20)) & mask
                while seen[i] != EMPTY and seen[i] != key:
                    i = (i + 1) & mask
                if seen[i] == EMPTY:
                    seen[i] = key
                    out[m] = key
                    m += 1
    return out[:m]


def evidence_table(log_lik: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Evidence of one pixel of each label (bundle_evidence of a one-hot histogram), stored as
    each label's distinct values ``(K, K)``, their count ``(K,)`` and the class -> value index
    ``(K, K)``: a symmetric confusion has two values per label, so an update needs 2 ``exp``, not
    ``K`` (same numbers)."""
    k = log_lik.shape[0]
    values = np.zeros((k, k))
    count = np.zeros(k, np.int64)
    index = np.zeros((k, k), np.int64)
    for j in range(k):
        hist = np.zeros(k, np.float32)
        hist[j] = 1.0
        e = bundle_evidence(hist, 1.0, log_lik)
        uniq, inv = np.unique(e, return_inverse=True)
        values[j, : len(uniq)] = uniq
        count[j] = len(uniq)
        index[j] = inv
    return values, count, index


@njit(cache=True, inline="always")
def _project(pc, table, x0, y0, inv_cell):
    """Flat pixel index of a camera-frame point, -1 outside the image or behind the camera."""
    if pc[2] <= 1e-6:
        return -1
    inv_z = 1.0 / pc[2]
    fx = (pc[0] * inv_z - x0) * inv_cell
    fy = (pc[1] * inv_z - y0) * inv_cell
    if fx < 0.0 or fy < 0.0 or fx >= table.shape[1] or fy >= table.shape[0]:
        return -1
    return table[int(fy), int(fx)]


@njit(cache=True, nogil=True)
def carve_candidates(
    block_coords, n_blocks, is_touched, tsdf, rng, table, x0, y0, inv_cell, Rt, tt, voxel_size,
    block_size, truncation, max_range,
):  # fmt: skip
    """Existing blocks outside the band with free space in view: the centre or a corner projects
    onto a measured pixel in front of its surface (``rng`` from :func:`pixel_ranges`; beyond
    ``max_range`` counts up to it). Their voxels are carved; wholly occluded blocks are left, and
    so are blocks holding free space only (every voxel at ``+truncation``: nothing to erase)."""
    gh, gw = table.shape
    tab = table.ravel()
    size = block_size * voxel_size
    out = np.empty(n_blocks, np.int64)
    m = 0
    pc = np.empty(3)
    for s in range(n_blocks):
        if is_touched[s]:
            continue
        free = True
        for lv in range(tsdf.shape[1]):
            if tsdf[s, lv] < truncation:
                free = False
                break
        if free:
            continue
        for corner in range(9):  # centre first, then the 8 corners
            for a in range(3):
                off = 0.5 if corner == 0 else float((corner - 1) >> a & 1)
                c = tt[a]
                for b in range(3):
                    c += Rt[a, b] * ((block_coords[s, b] + off) * size)
                pc[a] = c
            if pc[2] <= 1e-6:
                continue
            fx = (pc[0] / pc[2] - x0) * inv_cell
            fy = (pc[1] / pc[2] - y0) * inv_cell
            if fx < 0.0 or fy < 0.0 or fx >= gw or fy >= gh:
                continue
            pix = tab[int(fy) * gw + int(fx)]
            if pix < 0 or rng[pix] == 0.0:
                continue
            rm = max_range if rng[pix] < 0.0 else rng[pix]
            if np.sqrt(pc[0] ** 2 + pc[1] ** 2 + pc[2] ** 2) < rm - truncation:
                out[m] = s
                m += 1
                break
    return out[:m]


@njit(cache=True, nogil=True)
def pixel_ranges(depth, rays, ray_norm, min_range, max_range, const_weight):
    """Per pixel (flat): measured range (0 = no measurement; ``-1`` = beyond ``max_range``, free
    space only) and its weight ``1/z^2`` (of the point clipped to ``max_range`` when beyond)."""
    h, w = depth.shape
    rng = np.zeros(h * w, np.float32)
    wgt = np.zeros(h * w, np.float32)
    for v in range(h):
        for u in range(w):
            z = depth[v, u]
            if not (z > 0.0) or not np.isfinite(z):
                continue
            r = z * ray_norm[v, u]
            zc = rays[v, u, 2] * z
            if r < min_range or zc <= 0.0:
                continue
            i = v * w + u
            if r > max_range:
                rng[i] = -1.0
                zc *= max_range / r
            else:
                rng[i] = r
            wgt[i] = 1.0 if const_weight else 1.0 / (zc * zc)
    return rng, wgt


@njit(cache=True, nogil=True, fastmath=True)
def integrate_blocks(
    slots, block_coords, rng, wgt, table, x0, y0, inv_cell, Rt, tt,
    width, group, g_pure, g_scale, g_evidence, label_stride, intensity, ev_values, ev_count,
    ev_index, view_weight, label_band, back_band, floor, tsdf, weight, inten, inten_weight,
    label_prob, label_count, voxel_size, block_size, truncation, max_range, max_weight,
    const_weight, carve,
):  # fmt: skip
    """Projective update of every voxel of ``slots`` (world -> camera is ``Rt @ p + tt``);
    ``rng`` / ``wgt`` from :func:`pixel_ranges`, the label bundles from :func:`label_groups`.

    A voxel at range ``r`` seen by a pixel measuring range ``r_m`` gets ``sdf = r_m - r`` (the
    voxblox distance along the ray) with the pixel's weight ``1/z^2`` (constant if asked),
    tapered behind the surface; voxels more than ``truncation`` in front are carved (set to
    ``+truncation``) when ``carve``; pixels beyond ``max_range`` only carve up to it. Intensity and
    labels are fused in the band only: the evidence of the pixel's label bundle (label_fusion's
    update, as the ray caster fuses it) scaled by the view weight and the distance to the surface
    (tapering to 0 at ``back_band`` behind it, at the sample's ``label_band`` in front of it).
    Returns the number of voxels updated.
    """
    b = block_size
    gh, gw = table.shape
    tab = table.ravel()
    gray = intensity.ravel()
    has_lab = group.shape[0] > 0 and ev_values.shape[0] > 0 and view_weight > 0.0
    ws = (width + label_stride - 1) // label_stride
    has_int = gray.shape[0] == rng.shape[0]
    k = label_prob.shape[2]
    factors = np.empty(k)
    distinct = np.empty(k)
    base = np.empty(3)
    ex = np.empty(3)
    ey = np.empty(3)
    ez = np.empty(3)
    for a in range(3):
        ex[a] = Rt[a, 0] * voxel_size
        ey[a] = Rt[a, 1] * voxel_size
        ez[a] = Rt[a, 2] * voxel_size
    dropoff_eps = voxel_size
    taper = 1.0 / (truncation - dropoff_eps)
    updated = 0
    for j in range(slots.shape[0]):
        slot = slots[j]
        for a in range(3):
            base[a] = tt[a]
            for c in range(3):
                base[a] += Rt[a, c] * ((block_coords[slot, c] * b + 0.5) * voxel_size)
        for lx in range(b):
            for ly in range(b):
                cx = base[0] + lx * ex[0] + ly * ey[0]
                cy = base[1] + lx * ex[1] + ly * ey[1]
                cz = base[2] + lx * ex[2] + ly * ey[2]
                for lz in range(b):
                    px = cx + lz * ez[0]
                    py = cy + lz * ez[1]
                    pz = cz + lz * ez[2]
                    if pz <= 1e-6:
                        continue
                    inv_z = 1.0 / pz
                    fx = (px * inv_z - x0) * inv_cell
                    fy = (py * inv_z - y0) * inv_cell
                    if fx < 0.0 or fy < 0.0 or fx >= gw or fy >= gh:
                        continue
                    pix = tab[int(fy) * gw + int(fx)]
                    if pix < 0:
                        continue
                    rm = rng[pix]
                    if rm == 0.0:
                        continue
                    rv = np.sqrt(px * px + py * py + pz * pz)
                    wt = wgt[pix]
                    if rm < 0.0:  # beyond max_range: free space up to it
                        if not carve or rv > max_range:
                            continue
                        sdf = truncation
                        near = False
                    else:
                        sdf = rm - rv
                        if sdf < -truncation:
                            continue
                        near = sdf < truncation
                        if not near:
                            if not carve:
                                continue
                            sdf = truncation
                        elif sdf < -dropoff_eps and not const_weight:
                            wt *= (truncation + sdf) * taper
                            if not wt > 0.0:
                                continue
                    lv = (lx * b + ly) * b + lz
                    w_old = weight[slot, lv]
                    w_sum = w_old + wt
                    tsdf[slot, lv] = (tsdf[slot, lv] * w_old + sdf * wt) / w_sum
                    weight[slot, lv] = w_sum if w_sum < max_weight else max_weight
                    updated += 1
                    if not near:
                        continue
                    if has_int:
                        wi = inten_weight[slot, lv]
                        inten[slot, lv] = (inten[slot, lv] * wi + gray[pix] * wt) / (wi + wt)
                        inten_weight[slot, lv] = wi + wt
                    if has_lab:
                        v = pix // width
                        si = (v // label_stride) * ws + (pix - v * width) // label_stride
                        g = group[si]
                        # in front of the surface: the sample's band (``label_bands``)
                        if sdf > 0.0:  # full weight to half of it, none beyond it
                            w_lab = min(2.0 - 2.0 * sdf / label_band[si], 1.0)
                        else:
                            w_lab = 1.0 + sdf / back_band
                        if g >= 0 and w_lab > 0.0:
                            scale = view_weight * w_lab
                            c = g_pure[g]
                            if c >= 0:  # a one-label bundle: that label's distinct values
                                scale *= g_scale[g]
                                for q in range(ev_count[c]):
                                    distinct[q] = np.exp(
                                        max(scale * ev_values[c, q], -MAX_LOG_FACTOR)
                                    )
                                for i in range(k):
                                    factors[i] = distinct[ev_index[c, i]]
                            else:
                                for i in range(k):
                                    factors[i] = np.exp(
                                        max(scale * g_evidence[g, i], -MAX_LOG_FACTOR)
                                    )
                            fuse_factors(label_prob[slot, lv], factors, floor)
                            label_count[slot, lv] += 1.0
    return updated


@njit(cache=True, nogil=True)
def slots_of(hkeys, hslots, keys):
    """Block slots of packed keys (all present)."""
    out = np.empty(keys.shape[0], np.int64)
    for j in range(keys.shape[0]):
        out[j] = hash_find(hkeys, hslots, keys[j])
    return out


@njit(cache=True, nogil=True)
def mark_visible(points, seen, rng, table, x0, y0, inv_cell, Rt, tt, tolerance, rel_tolerance):
    """Set ``seen`` for the points (N, 3) a frame's depth measures: they project onto a pixel
    with a range (from :func:`pixel_ranges`, so within the range limits) that agrees with theirs
    to ``tolerance + rel_tolerance * range`` (not occluded, not behind the camera)."""
    gh, gw = table.shape
    tab = table.ravel()
    for i in range(points.shape[0]):
        if seen[i]:
            continue
        px = Rt[0, 0] * points[i, 0] + Rt[0, 1] * points[i, 1] + Rt[0, 2] * points[i, 2] + tt[0]
        py = Rt[1, 0] * points[i, 0] + Rt[1, 1] * points[i, 1] + Rt[1, 2] * points[i, 2] + tt[1]
        pz = Rt[2, 0] * points[i, 0] + Rt[2, 1] * points[i, 1] + Rt[2, 2] * points[i, 2] + tt[2]
        if pz <= 1e-6:
            continue
        fx = (px / pz - x0) * inv_cell
        fy = (py / pz - y0) * inv_cell
        if fx < 0.0 or fy < 0.0 or fx >= gw or fy >= gh:
            continue
        pix = tab[int(fy) * gw + int(fx)]
        if pix < 0 or rng[pix] <= 0.0:
            continue
        r = np.sqrt(px * px + py * py + pz * pz)
        if abs(rng[pix] - r) <= tolerance + rel_tolerance * r:
            seen[i] = True


@njit(cache=True, nogil=True)
def label_groups(
    depth, rays, R, t, labels, label_weight, class_of_id, log_lik, voxel_size, min_range,
    max_range, stride,
):  # fmt: skip
    """Kimera's label bundles: the labelled pixels whose points end in one voxel are one
    observation, the bundle_evidence of their weighted histogram (a segmenter's per-pixel noise
    averages out inside a voxel's footprint instead of voting pixel by pixel).

    Pixels are sampled every ``stride`` px (a 5 cm voxel at 5 m still covers 2 x 2 samples at
    stride 2). Returns per sample (``(H // stride) x (W // stride)`` rounded up, flat) its group
    (-1: none), and per group its label when all its pixels agree (-1: mixed), the mean label
    weight (the pure groups' evidence scale) and, for mixed groups, the evidence (G, K).
    """
    h, w = depth.shape
    hs = (h + stride - 1) // stride
    ws = (w + stride - 1) // stride
    k = log_lik.shape[0]
    group = np.full(hs * ws, -1, np.int32)
    has_lw = label_weight.shape[0] == h
    inv_vs = 1.0 / voxel_size
    keys = np.full(hs * ws, EMPTY, np.int64)
    fresh = 0  # samples whose key differs from the left and upper neighbours' (an upper bound)
    for vs in range(hs):
        for us in range(ws):
            v = vs * stride
            u = us * stride
            c = class_of_id[labels[v, u]]
            if c < 0:
                continue
            x, y, zc, r = _camera_point(depth, rays, v, u, min_range, max_range)
            if r == 0.0:
                continue
            i = vs * ws + us
            key = pack_key(
                _floor((R[0, 0] * x + R[0, 1] * y + R[0, 2] * zc + t[0]) * inv_vs),
                _floor((R[1, 0] * x + R[1, 1] * y + R[1, 2] * zc + t[1]) * inv_vs),
                _floor((R[2, 0] * x + R[2, 1] * y + R[2, 2] * zc + t[2]) * inv_vs),
            )
            keys[i] = key
            if not ((us > 0 and keys[i - 1] == key) or (vs > 0 and keys[i - ws] == key)):
                fresh += 1
    size = 1024
    while size < 2 * fresh:
        size *= 2
    mask = size - 1
    tkeys = np.full(size, EMPTY, np.int64)
    tgroup = np.empty(size, np.int32)
    pure = np.full(fresh, -2, np.int32)
    hist = np.zeros((fresh, k), np.float32)
    npix = np.zeros(fresh)
    n = 0
    for vs in range(hs):
        for us in range(ws):
            i = vs * ws + us
            key = keys[i]
            if key == EMPTY:
                continue
            # a voxel's footprint is compact: the left or upper sample mostly has its group
            if us > 0 and keys[i - 1] == key:
                g = group[i - 1]
            elif vs > 0 and keys[i - ws] == key:
                g = group[i - ws]
            else:
                s = np.int64(np.uint64(key) * np.uint64(0x9E3779B97F4A7C15) >> np.uint64(20))
                s &= mask
                while tkeys[s] != EMPTY and tkeys[s] != key:
                    s = (s + 1) & mask
                if tkeys[s] == EMPTY:
                    tkeys[s] = key
                    tgroup[s] = n
                    n += 1
                g = tgroup[s]
            group[i] = g
            v = vs * stride
            u = us * stride
            c = class_of_id[labels[v, u]]
            hist[g, c] += label_weight[v, u] if has_lw else 1.0
            npix[g] += 1.0
            pure[g] = c if pure[g] == -2 or pure[g] == c else -1
    scale = np.zeros(n)
    evidence = np.zeros((n, k))
    for g in range(n):
        if pure[g] >= 0:
            scale[g] = hist[g, pure[g]] / npix[g]
        else:
            evidence[g] = bundle_evidence(hist[g], npix[g], log_lik)
    return group, pure[:n], scale, evidence
