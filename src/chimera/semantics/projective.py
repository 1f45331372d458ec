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

import cv2
import numpy as np
from numba import njit

from chimera.semantics.label_fusion import MAX_LOG_FACTOR, bundle_evidence, fuse_factors
from chimera.semantics.voxel_grid import EMPTY, hash_find, pack_key, probe, table_size


@dataclass(frozen=True)
class PixelLookup:
    """Nearest pixel (flat index, -1 outside the image) on a grid over the normalized plane."""

    table: np.ndarray  # (Gh, Gw) int32
    x0: float
    y0: float
    inv_cell: float
    ray_norm: np.ndarray  # (H, W) float32: |ray|, range = depth * |ray|
    spacing: float  # median pixel spacing on the normalized plane
    tile_pixels: np.ndarray  # (Th, Tw, 4) int32: pixel rows v0..v1, columns u0..u1 of a tile


#: Lookup cells per side of a tile of :func:`range_pyramid` (about 8 x 8 pixels).
TILE = 16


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
    tiles = _tile_pixels(table, w)
    return PixelLookup(table, float(lo[0]), float(lo[1]), inv_cell, norm, spacing, tiles)


@njit(cache=True, nogil=True)
def _tile_pixels(table, width):
    """Bounding box of the pixels the cells of each TILE x TILE tile name (empty: v0 > v1)."""
    gh, gw = table.shape
    th = (gh + TILE - 1) // TILE
    tw = (gw + TILE - 1) // TILE
    out = np.empty((th, tw, 4), np.int32)
    out[:, :, 0] = 1 << 30
    out[:, :, 1] = -1
    out[:, :, 2] = 1 << 30
    out[:, :, 3] = -1
    for iy in range(gh):
        for ix in range(gw):
            pix = table[iy, ix]
            if pix < 0:
                continue
            v = pix // width
            u = pix - v * width
            o = out[iy // TILE, ix // TILE]
            o[0] = min(o[0], v)
            o[1] = max(o[1], v)
            o[2] = min(o[2], u)
            o[3] = max(o[3], u)
    return out


@njit(cache=True, nogil=True)
def range_pyramid(rng, width, tile_pixels, max_range):
    """Per frame: the largest measured range a tile's pixels see, as a 2-D sparse table: level
    ``L`` at ``(y, x)`` is the maximum over tiles ``[y, y + 2^L) x [x, x + 2^L)`` (pixels beyond
    ``max_range`` count as ``max_range``), so :func:`_max_range` answers any tile rectangle
    with a few reads. Lets :func:`integrate_blocks` skip parts of blocks that lie wholly
    behind the surface in view."""
    th, tw = tile_pixels.shape[0], tile_pixels.shape[1]
    n_lev = 1
    while (2 << (n_lev - 1)) <= min(th, tw):
        n_lev += 1
    lev = np.zeros((n_lev, th, tw), np.float32)
    for ty in range(th):
        for tx in range(tw):
            o = tile_pixels[ty, tx]
            m = np.float32(0.0)
            for v in range(o[0], o[1] + 1):
                row = v * width
                for u in range(o[2], o[3] + 1):
                    r = rng[row + u]
                    if r < 0.0:
                        r = max_range
                    if r > m:
                        m = r
            lev[0, ty, tx] = m
    for L in range(1, n_lev):
        h = 1 << (L - 1)
        for ty in range(th - 2 * h + 1):
            for tx in range(tw - 2 * h + 1):
                lev[L, ty, tx] = max(
                    max(lev[L - 1, ty, tx], lev[L - 1, ty, tx + h]),
                    max(lev[L - 1, ty + h, tx], lev[L - 1, ty + h, tx + h]),
                )
    return lev


@njit(cache=True, inline="always")
def _max_range(lev, tx0, tx1, ty0, ty1):
    """Largest range over tiles ``[tx0, tx1] x [ty0, ty1]`` (inclusive) of a range_pyramid."""
    n = min(tx1 - tx0, ty1 - ty0) + 1
    L = 0
    while L + 1 < lev.shape[0] and (2 << L) <= n:
        L += 1
    s = 1 << L
    m = np.float32(0.0)
    y = ty0
    while True:
        yy = min(y, ty1 - s + 1)
        x = tx0
        while True:
            xx = min(x, tx1 - s + 1)
            m = max(m, lev[L, yy, xx])
            if xx + s > tx1:
                break
            x += s
        if yy + s > ty1:
            break
        y += s
    return m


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
    size = table_size(n_est)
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
                i = probe(seen, key, mask)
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


@njit(cache=True, inline="always")
def _fuse_bundle(
    prob, g, scale, g_pure, g_scale, g_evidence, ev_values, ev_count, ev_index, factors,
    distinct, floor,
):  # fmt: skip
    """Fuse label bundle ``g`` (from :func:`label_groups`) into one voxel's ``prob``."""
    k = prob.shape[0]
    c = g_pure[g]
    if c >= 0:  # a one-label bundle: that label's distinct values (0 needs no exp)
        scale *= g_scale[g]
        for q in range(ev_count[c]):
            e = ev_values[c, q]
            distinct[q] = 1.0 if e == 0.0 else np.exp(max(scale * e, -MAX_LOG_FACTOR))
        for i in range(k):
            factors[i] = distinct[ev_index[c, i]]
    else:
        for i in range(k):
            factors[i] = np.exp(max(scale * g_evidence[-1 - c, i], -MAX_LOG_FACTOR))
    fuse_factors(prob, factors, floor)


#: Sub-block side [voxels] of integrate_blocks' visibility test.
SUB = 4


@njit(cache=True, inline="always")
def _hidden(
    base, ex, ey, ez, coords, b, sx, sy, sz, cam, pyramid, x0, y0, inv_cell, gw, gh,
    voxel_size, truncation,
):  # fmt: skip
    """True when no voxel centre of sub-block ``(sx, sy, sz)`` would be updated: all project
    outside the image, or all are farther than ``truncation`` behind the largest range the
    pixels they project onto measure. The centres' box projects inside the hull of its 8
    corners (all in front of the camera), so its cell rectangle bounds theirs."""
    hx = min(sx + SUB, b) - 1
    hy = min(sy + SUB, b) - 1
    hz = min(sz + SUB, b) - 1
    fx0 = 1e30  # no infinities: the kernel is compiled with fastmath
    fx1 = -1e30
    fy0 = 1e30
    fy1 = -1e30
    for corner in range(8):
        lx = hx if corner & 1 else sx
        ly = hy if corner & 2 else sy
        lz = hz if corner & 4 else sz
        pz = base[2] + lx * ex[2] + ly * ey[2] + lz * ez[2]
        if pz <= 1e-3:
            return False
        px = base[0] + lx * ex[0] + ly * ey[0] + lz * ez[0]
        py = base[1] + lx * ex[1] + ly * ey[1] + lz * ez[1]
        fx = (px / pz - x0) * inv_cell
        fy = (py / pz - y0) * inv_cell
        fx0 = min(fx0, fx)
        fx1 = max(fx1, fx)
        fy0 = min(fy0, fy)
        fy1 = max(fy1, fy)
    margin = 0.01  # cells: rounding of the corners versus the voxels' own projection
    if fx1 < -margin or fy1 < -margin or fx0 >= gw + margin or fy0 >= gh + margin:
        return True
    tx0 = int(max(fx0 - margin, 0.0)) // TILE
    tx1 = int(min(fx1 + margin, gw - 1.0)) // TILE
    ty0 = int(max(fy0 - margin, 0.0)) // TILE
    ty1 = int(min(fy1 + margin, gh - 1.0)) // TILE
    r_max = _max_range(pyramid, tx0, tx1, ty0, ty1)
    # distance from the camera to the box of the voxel centres (world axes)
    d2 = 0.0
    for a in range(3):
        lo = (coords[a] * b + (sx, sy, sz)[a] + 0.5) * voxel_size
        hi = (coords[a] * b + (hx, hy, hz)[a] + 0.5) * voxel_size
        d = max(lo - cam[a], cam[a] - hi, 0.0)
        d2 += d * d
    return np.sqrt(d2) > r_max + truncation + 1e-3


@njit(cache=True, nogil=True, fastmath=True)
def integrate_blocks(
    slots, block_coords, rng, wgt, table, x0, y0, inv_cell, Rt, tt, pyramid,
    group, g_pure, g_scale, g_evidence, intensity, ev_values, ev_count, ev_index, view_weight,
    band_of, label_band, back_band, floor, tsdf, weight, inten, inten_weight,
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
    (tapering to 0 at ``back_band`` behind it, and in front of it at the band of the pixel's label
    sample: ``label_band[band_of[pixel]]``, :func:`band_index`).
    Sub-blocks of ``SUB^3`` voxels that lie wholly outside the image or behind the surface in
    view (``pyramid`` from :func:`range_pyramid`) are skipped without projecting their voxels
    (they would all be skipped one by one). Returns the voxels updated and sub-blocks skipped.
    """
    b = block_size
    gh, gw = table.shape
    tab = table.ravel()
    gray = intensity.ravel()
    has_lab = group.shape[0] > 0 and ev_values.shape[0] > 0 and view_weight > 0.0
    has_int = gray.shape[0] == rng.shape[0]
    k = label_prob.shape[2]
    factors = np.empty(k)
    distinct = np.empty(k)
    b3 = b * b * b
    n_max = slots.shape[0] * b3 if has_lab or has_int else 0
    near_voxel = np.empty(n_max, np.int64)  # the band's voxels: slot * B^3 + local voxel
    near_pix = np.empty(n_max, np.int32)
    near_w = np.empty(n_max)
    near_sdf = np.empty(n_max)
    n_near = 0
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
    cam = np.empty(3)  # the camera centre in the world
    for a in range(3):
        cam[a] = -(Rt[0, a] * tt[0] + Rt[1, a] * tt[1] + Rt[2, a] * tt[2])
    updated = 0
    skipped = 0
    for j in range(slots.shape[0]):
        slot = slots[j]
        for a in range(3):
            base[a] = tt[a]
            for c in range(3):
                base[a] += Rt[a, c] * ((block_coords[slot, c] * b + 0.5) * voxel_size)
        for sx in range(0, b, SUB):
            for sy in range(0, b, SUB):
                for sz in range(0, b, SUB):
                    if _hidden(
                        base, ex, ey, ez, block_coords[slot], b, sx, sy, sz, cam, pyramid,
                        x0, y0, inv_cell, gw, gh, voxel_size, truncation,
                    ):  # fmt: skip
                        skipped += 1
                        continue
                    for lx in range(sx, min(sx + SUB, b)):
                        for ly in range(sy, min(sy + SUB, b)):
                            cx = base[0] + lx * ex[0] + ly * ey[0]
                            cy = base[1] + lx * ex[1] + ly * ey[1]
                            cz = base[2] + lx * ex[2] + ly * ey[2]
                            for lz in range(sz, min(sz + SUB, b)):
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
                                if not near or not (has_int or has_lab):
                                    continue
                                near_voxel[n_near] = slot * b3 + lv
                                near_pix[n_near] = pix
                                near_w[n_near] = wt
                                near_sdf[n_near] = sdf
                                n_near += 1
    # intensity and labels after the geometry, in one tight loop over the band's voxels: their
    # fields are a cache miss each, and independent updates let the processor overlap them.
    # The fields are indexed flat (slot * B^3 + voxel): no integer division per voxel
    inten_f = inten.reshape(-1)
    inten_w_f = inten_weight.reshape(-1)
    prob_f = label_prob.reshape((-1, k))
    count_f = label_count.reshape(-1)
    for q in range(n_near):
        i = near_voxel[q]
        pix = near_pix[q]
        wt = near_w[q]
        if has_int:
            wi = inten_w_f[i]
            wis = wi + wt
            inten_f[i] = (inten_f[i] * wi + gray[pix] * wt) / wis
            inten_w_f[i] = wis
        if has_lab:
            g = group[pix]
            sdf = near_sdf[q]
            if sdf > 0.0:  # in front: full weight to half the sample's band, none beyond it
                w_lab = min(2.0 - 2.0 * sdf / label_band[band_of[pix]], 1.0)
            else:
                w_lab = 1.0 + sdf / back_band
            if g >= 0 and w_lab > 0.0:
                _fuse_bundle(
                    prob_f[i], g, view_weight * w_lab, g_pure, g_scale, g_evidence,
                    ev_values, ev_count, ev_index, factors, distinct, floor,
                )  # fmt: skip
                count_f[i] += 1.0
    return updated, skipped


def band_index(height: int, width: int, stride: int) -> np.ndarray:
    """Per pixel (flat, int32): the index of its sample on the ``stride`` grid (flat,
    ``ceil(W / stride)`` a row), as :func:`~chimera.semantics.label_fusion.label_bands` lays
    it out; computed once per image size, so the kernel needs no division per voxel."""
    ws = (width + stride - 1) // stride
    v = np.arange(height, dtype=np.int32)[:, None] // stride
    u = np.arange(width, dtype=np.int32)[None, :] // stride
    return np.ascontiguousarray((v * ws + u).ravel(), np.int32)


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


def group_hash(samples: int) -> tuple[np.ndarray, np.ndarray]:
    """Empty hash table (keys, groups) for :func:`label_groups` on up to ``samples`` samples.

    Kept by the integrator and reused frame after frame (label_groups empties the slots it
    used), so no frame pays for allocating and clearing a table sized for the whole image."""
    size = table_size(samples)
    return np.full(size, EMPTY, np.int64), np.empty(size, np.int32)


#: Entries of label_groups' direct-mapped cache of recent voxel keys (fits the L1 cache).
_RECENT = 1024


@njit(cache=True, inline="always")
def _recent_slot(key):
    h = np.uint64(key) * np.uint64(0x9E3779B97F4A7C15)
    return int(np.int64(h >> np.uint64(40)) & (_RECENT - 1))


@njit(cache=True, nogil=True)
def label_groups(
    depth, rays, R, t, labels, label_weight, class_of_id, log_lik, voxel_size, min_range,
    max_range, stride, hkeys, hgroup,
):  # fmt: skip
    """Kimera's label bundles: the labelled pixels whose points end in one voxel are one
    observation, the bundle_evidence of their weighted histogram (a segmenter's per-pixel noise
    averages out inside a voxel's footprint instead of voting pixel by pixel).

    Pixels are sampled every ``stride`` px (a 5 cm voxel at 5 m still covers 2 x 2 samples at
    stride 2); ``hkeys`` / ``hgroup`` from :func:`group_hash` (left empty again). Returns per
    pixel (flat) the group of its sample (-1: none), and per group its label when all its
    samples agree (``-1 - m`` when mixed: row ``m`` of the evidence), the mean label weight (the
    pure groups' evidence scale) and the mixed groups' evidence (M, K). Groups are numbered in
    the order their first sample comes in the image, their weights summed in that order.
    """
    h, w = depth.shape
    hs = (h + stride - 1) // stride
    ws = (w + stride - 1) // stride
    k = log_lik.shape[0]
    group = np.full(h * w, -1, np.int32)
    has_lw = label_weight.shape[0] == h
    inv_vs = 1.0 / voxel_size
    mask = hkeys.shape[0] - 1
    cap = hs * ws
    cls = np.empty(cap, np.int32)  # a group's label, -1 once its samples disagree
    wsum = np.empty(cap, np.float32)
    npix = np.empty(cap)
    used = np.empty(cap, np.int64)  # hash slots to empty afterwards
    # noisy depth makes neighbouring samples alternate between a few voxels: the groups of
    # recent keys are kept in a small direct-mapped table, the full hash is for new ones
    recent_key = np.full(_RECENT, EMPTY, np.int64)
    recent_g = np.empty(_RECENT, np.int32)
    n = 0
    n_mixed = 0
    for vs in range(hs):
        v = vs * stride
        # a run of samples ending in one voxel shares its group: looked up once, its weights
        # summed in order as one group's would be
        g = -1
        run_key = int(EMPTY)
        acc = np.float32(0.0)
        cnt = 0.0
        for us in range(ws):
            u = us * stride
            key = int(EMPTY)
            c = class_of_id[labels[v, u]]
            if c >= 0:
                x, y, zc, r = _camera_point(depth, rays, v, u, min_range, max_range)
                if r != 0.0:
                    key = pack_key(
                        _floor((R[0, 0] * x + R[0, 1] * y + R[0, 2] * zc + t[0]) * inv_vs),
                        _floor((R[1, 0] * x + R[1, 1] * y + R[1, 2] * zc + t[1]) * inv_vs),
                        _floor((R[2, 0] * x + R[2, 1] * y + R[2, 2] * zc + t[2]) * inv_vs),
                    )
            if key != run_key:
                if g >= 0:
                    wsum[g] = acc
                    npix[g] += cnt
                run_key = key
                if key == EMPTY:
                    g = -1
                    continue
                e = _recent_slot(key)
                if recent_key[e] == key:
                    g = recent_g[e]
                else:
                    s = probe(hkeys, key, mask)
                    if hkeys[s] == EMPTY:
                        hkeys[s] = key
                        hgroup[s] = n
                        used[n] = s
                        cls[n] = c
                        wsum[n] = 0.0
                        npix[n] = 0.0
                        n += 1
                    g = hgroup[s]
                    recent_key[e] = key
                    recent_g[e] = g
                acc = wsum[g]
                cnt = 0.0
            elif key == EMPTY:
                continue
            acc += label_weight[v, u] if has_lw else np.float32(1.0)
            cnt += 1.0
            if cls[g] != c and cls[g] >= 0:
                cls[g] = -1
                n_mixed += 1
            if stride == 1:
                group[v * w + u] = g
            else:
                for dv in range(min(stride, h - v)):
                    row = (v + dv) * w + u
                    for du in range(min(stride, w - u)):
                        group[row + du] = g
        if g >= 0:
            wsum[g] = acc
            npix[g] += cnt
    for j in range(n):
        hkeys[used[j]] = EMPTY
    scale = np.zeros(n)
    evidence = np.zeros((n_mixed, k))
    if n_mixed:
        hist = np.zeros((n_mixed, k), np.float32)
        m = 0
        for g in range(n):
            if cls[g] < 0:
                cls[g] = -1 - m
                m += 1
        for vs in range(hs):  # the mixed groups' histograms, in the order of the samples
            v = vs * stride
            for us in range(ws):
                u = us * stride
                g = group[v * w + u]
                if g < 0 or cls[g] >= 0:
                    continue
                hist[-1 - cls[g], class_of_id[labels[v, u]]] += (
                    label_weight[v, u] if has_lw else 1.0
                )
    for g in range(n):
        if cls[g] >= 0:
            scale[g] = wsum[g] / npix[g]
        else:
            evidence[-1 - cls[g]] = bundle_evidence(hist[-1 - cls[g]], npix[g], log_lik)
    return group, cls[:n].copy(), scale, evidence


def edge_label_weights(
    labels: np.ndarray, depth: np.ndarray, radius: float, edge_weight: float
) -> np.ndarray:
    """label_fusion's :func:`~chimera.semantics.label_fusion.label_weights` (the same numbers:
    edges of the 5 x 5 median labels and 5 % depth jumps on both sides, OpenCV's 3 x 3 chamfer
    distance) in one compiled pass instead of about twenty full-image array operations.

    Only distances below ``radius`` matter, so each edge pixel next to a non-edge one stamps
    the chamfer distances of a small window (the transform of one source pixel, from OpenCV:
    a many-source transform is the minimum of one-source ones, float rounding included)."""
    lab = cv2.medianBlur(np.ascontiguousarray(labels, np.uint8), 5)
    return _edge_weights(
        lab, np.ascontiguousarray(depth, np.float32), radius, edge_weight, _chamfer_window(radius)
    )


_CHAMFER: dict[float, np.ndarray] = {}


def _chamfer_window(radius: float) -> np.ndarray:
    """OpenCV's 3 x 3 chamfer distance from the centre of a window reaching ``radius``."""
    if radius not in _CHAMFER:
        half = int(min(max(radius, 0.0), 64.0) / 0.955) + 1
        one = np.ones((2 * half + 1, 2 * half + 1), np.uint8)
        one[half, half] = 0
        _CHAMFER[radius] = cv2.distanceTransform(one, cv2.DIST_L2, 3)
    return _CHAMFER[radius]


@njit(cache=True, nogil=True)
def _edge_weights(lab, z, radius, edge_weight, window):
    h, w = lab.shape
    lf = lab.ravel()
    zf = z.ravel()
    five = np.float32(0.05)
    # edges before dilation, on a grid with a spare row and column (flat, row length w + 1)
    w1 = w + 1
    raw = np.zeros((h + 1) * w1, np.uint8)
    for v in range(h):
        row = v * w
        for u in range(w):
            i = row + u
            a = zf[i]
            e = 0  # branch-free: a label change or a depth jump to the left or upper pixel
            if u > 0:
                b = zf[i - 1]
                e |= (lf[i] != lf[i - 1]) | ((a > 0) & (b > 0) & (abs(a - b) > five * max(a, b)))
            if v > 0:
                b = zf[i - w]
                e |= (lf[i] != lf[i - w]) | ((a > 0) & (b > 0) & (abs(a - b) > five * max(a, b)))
            raw[v * w1 + u] = e
    # both sides of a step: a pixel is an edge when it or its right / lower neighbours are
    edge = np.empty(h * w, np.uint8)
    for v in range(h):
        for u in range(w):
            j = v * w1 + u
            edge[v * w + u] = raw[j] | raw[j + 1] | raw[j + w1] | raw[j + w1 + 1]
    # the window's offsets nearer than radius (farther ones all give weight 1), and the weight
    # at each: the weight rises with the distance, so the smallest weight stamped on a pixel is
    # the weight of its nearest edge (no distance image, no pass to convert it)
    half = window.shape[0] // 2
    r = np.float32(max(radius, 1e-6))
    lo = np.float32(edge_weight)
    span = np.float32(1.0 - edge_weight)
    full = lo + span * np.float32(1.0)  # d >= r rounds d / r to 1 or more
    n_near = 0
    for i in range(window.size):
        n_near += window.ravel()[i] < r
    offsets = np.empty((n_near, 2), np.int64)
    near = np.empty(n_near, np.float32)
    q = 0
    for dv in range(-half, half + 1):
        for du in range(-half, half + 1):
            d = window[dv + half, du + half]
            if d < r:
                offsets[q, 0] = dv
                offsets[q, 1] = du
                near[q] = lo + span * (d / r)
                q += 1
    at_edge = lo + span * (np.float32(0.0) / r)
    out = np.full(h * w, full, np.float32)
    for v in range(h):
        for u in range(w):
            if not edge[v * w + u]:
                continue
            out[v * w + u] = at_edge
            inner = True  # an edge pixel amid edges is never the nearest one
            for dv in range(max(v - 1, 0), min(v + 2, h)):
                for du in range(max(u - 1, 0), min(u + 2, w)):
                    if not edge[dv * w + du]:
                        inner = False
            if inner:
                continue
            for q in range(offsets.shape[0]):
                vv = v + offsets[q, 0]
                uu = u + offsets[q, 1]
                if vv < 0 or vv >= h or uu < 0 or uu >= w:
                    continue
                wq = near[q]
                if wq < out[vv * w + uu]:
                    out[vv * w + uu] = wq
    return out.reshape(h, w)
