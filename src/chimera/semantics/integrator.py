"""TSDF + label integration: projective (see ``projective.py``) or bundled raycasting.

Raycasting is Kimera-Semantics' "merged" integrator. Per frame: every valid pixel becomes a
world point weighted 1/z^2 (voxblox); points are grouped by the voxel they end in, and ONE ray
per group is cast towards the weighted mean point, carrying the summed weight, the mean
intensity and the group's label histogram. Points beyond ``max_ray_length`` become clearing
rays that only carve free space (one per end voxel).

Blocks are allocated only around the truncation band, so memory follows the surface; carving
updates voxels of blocks that already exist (it erases stale surfaces) but never allocates the
free space it crosses. Labels are fused only in the truncation band, never in free space.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numba import njit

from chimera.semantics import projective
from chimera.semantics.config import MappingConfig
from chimera.semantics.label_fusion import (
    LABEL_MIN_COS,
    bundle_evidence,
    class_index_table,
    confusion_matrix,
    fuse_evidence,
    label_bands,
    region_check_weights,
    single_view_gain,
)
from chimera.semantics.voxel_grid import EMPTY, VoxelGrid, hash_find, pack_key, probe, table_size

#: Pixel grid [px] of the labelled band's surface normals (label_fusion.label_bands).
BAND_STRIDE = 4


def pinhole_rays(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """Ray table (H, W, 3) float32 with z = 1: ``point_cam = rays[v, u] * depth[v, u]``."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    rays = np.empty((height, width, 3), np.float32)
    rays[..., 0] = (u - K[0, 2]) / K[0, 0]
    rays[..., 1] = (v - K[1, 2]) / K[1, 1]
    rays[..., 2] = 1.0
    return rays


@dataclass(frozen=True)
class FrameStats:
    """What one ``integrate`` call did (for progress output and ``map_stats.json``)."""

    points: int
    rays: int
    clearing_rays: int
    new_blocks: int
    seconds: float  # wall clock
    cpu_seconds: float  # this thread's CPU time: the one-core cost, whatever else runs
    rays_thinned: int = 0  # rays left out to keep within ``max_rays_per_frame``
    blocks_updated: int = 0  # projective: blocks whose voxels were projected
    blocks_thinned: int = 0  # projective: blocks left out to keep within max_blocks_per_frame
    voxels_updated: int = 0  # projective: voxel updates
    subblocks_skipped: int = 0  # projective: 4^3 sub-blocks wholly hidden or outside the image


@njit(cache=True, nogil=True)
def _voxel_key(p: np.ndarray, inv_vs: float) -> int:
    return pack_key(
        int(np.floor(p[0] * inv_vs)), int(np.floor(p[1] * inv_vs)), int(np.floor(p[2] * inv_vs))
    )


@njit(cache=True, inline="always")
def _pixel_point(depth, rays, R, t, v, u, min_range, max_range, pw):
    """World point of pixel (v, u) into ``pw``; returns 0 invalid, 1 surface, 2 clearing, and z."""
    z = depth[v, u]
    if not (z > 0.0) or not np.isfinite(z):
        return 0, 0.0
    x = rays[v, u, 0] * z
    y = rays[v, u, 1] * z
    zc = rays[v, u, 2] * z
    rng = np.sqrt(x * x + y * y + zc * zc)
    if rng < min_range or zc <= 0.0:
        return 0, 0.0
    kind = 1
    if rng > max_range:
        kind = 2
        f = max_range / rng
        x *= f
        y *= f
        zc *= f
    for a in range(3):
        pw[a] = R[a, 0] * x + R[a, 1] * y + R[a, 2] * zc + t[a]
    return kind, zc


@njit(cache=True, nogil=True)
def _bundle_points(
    depth, rays, labels, label_weight, class_of_id, intensity, R, t, voxel_size, min_range,
    max_range, const_weight, bundle, num_classes,
):  # fmt: skip
    """Group pixels by end voxel; returns surface bundles and clearing rays (world frame).

    Pass 1 counts the valid pixels (to size the hash table); pass 2 assigns every pixel its
    group (neighbouring pixels mostly end in the same voxel, so the previous pixel's group is
    tried before the hash table); pass 3 accumulates. Recomputing the points is cheaper than
    storing them.
    """
    h, w = depth.shape
    inv_vs = 1.0 / voxel_size
    group = np.full(h * w, -1, np.int32)
    pw = np.empty(3)
    n_valid = 0
    for v in range(h):
        for u in range(w):
            if _pixel_point(depth, rays, R, t, v, u, min_range, max_range, pw)[0] > 0:
                n_valid += 1
    size = table_size(n_valid)
    mask = size - 1
    tkeys = np.full(size, EMPTY, np.int64)
    tgroup = np.empty(size, np.int32)
    gkind = np.empty(n_valid, np.int8)
    n_groups = 0
    last_key = EMPTY
    last_group = -1
    for v in range(h):
        for u in range(w):
            kind, _ = _pixel_point(depth, rays, R, t, v, u, min_range, max_range, pw)
            if kind == 0:
                continue
            if bundle:
                key = _voxel_key(pw, inv_vs) * 2 + (kind - 1)
            else:
                key = np.int64(v * w + u) * 2 + (kind - 1)
            if key != last_key:
                s = probe(tkeys, key, mask)
                if tkeys[s] == EMPTY:
                    tkeys[s] = key
                    tgroup[s] = n_groups
                    gkind[n_groups] = kind
                    n_groups += 1
                last_key = key
                last_group = tgroup[s]
            group[v * w + u] = last_group

    gpt = np.zeros((n_groups, 3))
    gw = np.zeros(n_groups)
    gint = np.zeros(n_groups)
    ghist = np.zeros((n_groups, num_classes), np.float32)
    gnpix = np.zeros(n_groups, np.float32)
    has_lw = label_weight.shape[0] == h
    has_int = intensity.shape[0] == h
    has_lab = labels.shape[0] == h and num_classes > 0
    for v in range(h):
        for u in range(w):
            g = group[v * w + u]
            if g < 0:
                continue
            kind, zc = _pixel_point(depth, rays, R, t, v, u, min_range, max_range, pw)
            wi = 1.0 if const_weight else 1.0 / (zc * zc)
            if kind == 2:
                # clearing rays use their voxel's first point only (as Kimera does)
                if gw[g] == 0.0:
                    for a in range(3):
                        gpt[g, a] = pw[a]
                    gw[g] = wi
                continue
            gw[g] += wi
            for a in range(3):
                gpt[g, a] += wi * pw[a]
            if has_int:
                gint[g] += wi * intensity[v, u]
            if has_lab:
                c = class_of_id[labels[v, u]]
                if c >= 0:
                    ghist[g, c] += label_weight[v, u] if has_lw else 1.0
                    gnpix[g] += 1.0
    n_surf = 0
    for g in range(n_groups):
        n_surf += gkind[g] == 1
    spt = np.empty((n_surf, 3))
    sw = np.empty(n_surf)
    sint = np.empty(n_surf)
    shist = np.empty((n_surf, num_classes), np.float32)
    snpix = np.empty(n_surf, np.float32)
    cpt = np.empty((n_groups - n_surf, 3))
    cw = np.empty(n_groups - n_surf)
    js = 0
    jc = 0
    for g in range(n_groups):
        if gkind[g] == 1:
            for a in range(3):
                spt[js, a] = gpt[g, a] / gw[g]
            sw[js] = gw[g]
            sint[js] = gint[g] / gw[g]
            shist[js] = ghist[g]
            snpix[js] = gnpix[g]
            js += 1
        else:
            cpt[jc] = gpt[g]
            cw[jc] = gw[g]
            jc += 1
    return spt, sw, sint, shist, snpix, cpt, cw, n_valid


@njit(cache=True, nogil=True)
def _band_block_keys(points, origin, truncation, voxel_size, block_size):
    """Packed keys of the blocks touched by each point's truncation band (with duplicates)."""
    n = points.shape[0]
    inv_vs = 1.0 / voxel_size
    steps = int(np.ceil(2.0 * truncation * inv_vs * 1.8)) + 2
    out = np.empty(n * steps, np.int64)
    m = 0
    d = np.empty(3)
    for j in range(n):
        dist = 0.0
        for a in range(3):
            d[a] = points[j, a] - origin[a]
            dist += d[a] * d[a]
        dist = np.sqrt(dist)
        last = int(EMPTY)
        for s in range(steps):
            # sample the band at half-voxel spacing: every voxel it crosses lies in a recorded block
            off = -truncation + (2.0 * truncation) * s / (steps - 1)
            bk = pack_key(
                int(np.floor(np.floor((points[j, 0] + d[0] / dist * off) * inv_vs) / block_size)),
                int(np.floor(np.floor((points[j, 1] + d[1] / dist * off) * inv_vs) / block_size)),
                int(np.floor(np.floor((points[j, 2] + d[2] / dist * off) * inv_vs) / block_size)),
            )
            if bk != last:
                out[m] = bk
                m += 1
                last = bk
    return out[:m]


@njit(cache=True, inline="always")
def _dda_setup(o, d, t, cell):
    """Amanatides-Woo state at ray parameter ``t`` on a grid of ``cell``-sized cells."""
    idx = np.empty(3, np.int64)
    step = np.empty(3, np.int64)
    t_next = np.empty(3)
    t_delta = np.empty(3)
    for a in range(3):
        x = o[a] + d[a] * t
        idx[a] = int(np.floor(x / cell))
        if d[a] > 1e-12:
            step[a] = 1
            t_next[a] = t + ((idx[a] + 1) * cell - x) / d[a]
            t_delta[a] = cell / d[a]
        elif d[a] < -1e-12:
            step[a] = -1
            t_next[a] = t + (idx[a] * cell - x) / d[a]
            t_delta[a] = -cell / d[a]
        else:
            step[a] = 0
            t_next[a] = np.inf
            t_delta[a] = np.inf
    return idx, step, t_next, t_delta


@njit(cache=True, inline="always")
def _dda_axis(t_next):
    if t_next[0] < t_next[1] and t_next[0] < t_next[2]:
        return 0
    return 1 if t_next[1] < t_next[2] else 2


@njit(cache=True, nogil=True)
def _cast_rays(
    points, weights, intens, hists, npix, clearing, clear_weights, origin, carve,
    hkeys, hslots, tsdf, weight, intensity, intensity_weight, label_prob, label_count,
    voxel_size, block_size, truncation, max_weight, const_weight, log_lik, view_weight,
    label_band, floor,
):  # fmt: skip
    """Cast surface rays (then clearing rays) through the grid, updating existing blocks.

    Two-level traversal: blocks along the ray first, voxels only inside blocks that exist, so
    the free space a ray crosses costs one hash lookup per block, not one step per voxel.
    """
    b = block_size
    block_len = b * voxel_size
    n_surf = points.shape[0]
    d = np.empty(3)
    dropoff_eps = voxel_size
    for j in range(n_surf + clearing.shape[0]):
        is_clear = j >= n_surf
        p = clearing[j - n_surf] if is_clear else points[j]
        dist = 0.0
        for a in range(3):
            d[a] = p[a] - origin[a]
            dist += d[a] * d[a]
        dist = np.sqrt(dist)
        if dist < 1e-9:
            continue
        for a in range(3):
            d[a] /= dist
        w_ray = clear_weights[j - n_surf] if is_clear else weights[j]
        n_labels = 0.0 if is_clear else npix[j]
        labelled = n_labels > 0 and view_weight > 0.0
        evidence = bundle_evidence(hists[j], n_labels, log_lik) if labelled else np.zeros(0)
        t0 = 0.0 if (carve or is_clear) else max(dist - truncation, 0.0)
        t1 = dist if is_clear else dist + truncation
        bidx, bstep, bnext, bdelta = _dda_setup(origin, d, t0, block_len)
        t_in = t0
        while t_in < t1:
            ax = _dda_axis(bnext)
            t_out = min(bnext[ax], t1)
            slot = hash_find(hkeys, hslots, pack_key(bidx[0], bidx[1], bidx[2]))
            if slot >= 0:
                # voxels of this block between t_in and t_out
                vidx, vstep, vnext, vdelta = _dda_setup(origin, d, t_in, voxel_size)
                for a in range(3):  # rounding at the block's face may start one voxel outside
                    lo = bidx[a] * b
                    clamped = min(max(vidx[a], lo), lo + b - 1)
                    if clamped != vidx[a]:
                        vidx[a] = clamped
                        if vstep[a] != 0:
                            bound = (clamped + (vstep[a] > 0)) * voxel_size
                            vnext[a] = (bound - origin[a]) / d[a]
                while True:
                    lx = vidx[0] - bidx[0] * b
                    ly = vidx[1] - bidx[1] * b
                    lz = vidx[2] - bidx[2] * b
                    if lx < 0 or ly < 0 or lz < 0 or lx >= b or ly >= b or lz >= b:
                        break
                    lv = (lx * b + ly) * b + lz
                    if is_clear:
                        sdf = truncation
                    else:
                        proj = (
                            ((vidx[0] + 0.5) * voxel_size - origin[0]) * d[0]
                            + ((vidx[1] + 0.5) * voxel_size - origin[1]) * d[1]
                            + ((vidx[2] + 0.5) * voxel_size - origin[2]) * d[2]
                        )
                        sdf = dist - proj
                    if sdf >= -truncation:
                        w = w_ray
                        if not const_weight and sdf < -dropoff_eps:
                            w *= (truncation + sdf) / (truncation - dropoff_eps)
                        if w > 0.0:
                            near = sdf < truncation
                            val = sdf if near else truncation
                            w_old = weight[slot, lv]
                            w_sum = w_old + w
                            tsdf[slot, lv] = (tsdf[slot, lv] * w_old + val * w) / w_sum
                            weight[slot, lv] = w_sum if w_sum < max_weight else max_weight
                            if near and not is_clear:
                                wi = intensity_weight[slot, lv]
                                intensity[slot, lv] = (intensity[slot, lv] * wi + intens[j] * w) / (
                                    wi + w
                                )
                                intensity_weight[slot, lv] = wi + w
                                w_lab = 1.0 - abs(sdf) / label_band
                                if labelled and w_lab > 0.0:
                                    fuse_evidence(
                                        label_prob[slot, lv], evidence, view_weight * w_lab, floor
                                    )
                                    label_count[slot, lv] += n_labels
                    va = _dda_axis(vnext)
                    if vnext[va] >= t_out:
                        break
                    vidx[va] += vstep[va]
                    vnext[va] += vdelta[va]
            bidx[ax] += bstep[ax]
            bnext[ax] += bdelta[ax]
            t_in = t_out


class TsdfIntegrator:
    """Fuses depth frames (+ labels, intensity) into a sparse TSDF with label distributions.

    Works on any camera: give either a pinhole ``K`` or a per-pixel ray table ``rays`` (H, W, 3)
    such that ``point_cam = rays[v, u] * depth[v, u]`` (z = 1 rays for z-depth, as from
    ``cv2.undistortPoints``; unit rays for range images).
    """

    def __init__(self, config: MappingConfig | None = None, label_ids: np.ndarray | None = None):
        self.config = config or MappingConfig()
        ids = np.asarray(label_ids if label_ids is not None else [], dtype=np.int64)
        self.class_of_id = class_index_table(ids)
        self.class_ids = np.array([i for i in ids if i != 0], dtype=np.int64)
        self.num_classes = len(self.class_ids)
        c = self.config
        self.confusion = confusion_matrix(self.num_classes, c.label_probability, c.label_confusion)
        self.log_lik = np.ascontiguousarray(np.log(self.confusion))  # [class, label]
        self.view_gain = single_view_gain(self.confusion)
        floor = c.label_max_evidence * self.view_gain if c.label_max_evidence > 0 else 0.0
        self.label_floor = float(np.exp(-floor)) if floor > 0 else float(np.exp(c.min_log_prob))
        self._last_view: np.ndarray | None = None
        self.grid = VoxelGrid(c.voxel_size, c.block_size, self.num_classes, c.truncation)
        self.grid.tracks_updates = c.integration_mode == "projective"  # raycast: fingerprints
        self._ray_cache: dict[tuple, np.ndarray] = {}
        self._lookups: dict[tuple, tuple[np.ndarray, projective.PixelLookup]] = {}
        self.evidence = projective.evidence_table(self.log_lik)
        self._group_hash = projective.group_hash(0)  # label_groups' table, grown on demand
        self._band_indices: dict[tuple[int, int, int], np.ndarray] = {}

    def _view_weight(self, T: np.ndarray) -> float:
        """Evidence weight of this frame's labels: the viewpoint change since the previous
        labelled frame, in units of ``label_view_angle_deg`` / ``label_view_distance`` (at most
        1, at least ``label_min_view_weight``).

        Consecutive frames repeat a segmenter's mistakes (the same blob, the same shifted
        boundary), so a burst of near-identical frames must count as about one vote."""
        c = self.config
        last, self._last_view = self._last_view, T.copy()
        if last is None:
            return 1.0
        dist = float(np.linalg.norm(T[:3, 3] - last[:3, 3]))
        cos = (np.trace(last[:3, :3].T @ T[:3, :3]) - 1.0) / 2.0
        angle = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
        novelty = angle / c.label_view_angle_deg + dist / c.label_view_distance
        return float(min(1.0, max(c.label_min_view_weight, novelty)))

    def _rays_for(self, K: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        key = (*np.asarray(K, float).ravel()[[0, 2, 4, 5]].tolist(), *shape)
        if key not in self._ray_cache:
            self._ray_cache[key] = pinhole_rays(K, shape[1], shape[0])
        return self._ray_cache[key]

    def integrate(
        self,
        depth: np.ndarray,
        T_world_cam: np.ndarray,
        *,
        K: np.ndarray | None = None,
        rays: np.ndarray | None = None,
        labels: np.ndarray | None = None,
        intensity: np.ndarray | None = None,
    ) -> FrameStats:
        """Fuse one depth image [m] (0 / NaN = no measurement) seen from ``T_world_cam``."""
        t_start = time.perf_counter()
        cpu_start = time.thread_time()
        depth = np.ascontiguousarray(depth, dtype=np.float32)
        if depth.ndim != 2:
            raise ValueError(f"depth must be (H, W), got {depth.shape}")
        if rays is None:
            if K is None:
                raise ValueError("integrate needs K or a ray table")
            rays = self._rays_for(K, depth.shape)
        if rays.shape != (*depth.shape, 3):
            raise ValueError(f"ray table {rays.shape} does not match depth {depth.shape}")
        for name, img in (("labels", labels), ("intensity", intensity)):
            if img is not None and img.shape != depth.shape:
                raise ValueError(f"{name} {img.shape} does not match depth {depth.shape}")
        c = self.config
        g = self.grid
        T = np.asarray(T_world_cam, dtype=np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise ValueError(f"T_world_cam must be a finite 4x4 pose, got shape {T.shape}")
        lab = (
            np.ascontiguousarray(labels, np.uint8)
            if labels is not None
            else np.zeros((0, 0), np.uint8)
        )
        # 8-bit images stay 8-bit (the same values, a quarter of the cache a frame)
        inten = (
            np.zeros((0, 0), np.float32)
            if intensity is None
            else np.ascontiguousarray(intensity)
            if intensity.dtype == np.uint8
            else np.ascontiguousarray(intensity, np.float32)
        )
        view_weight = self._view_weight(T) if labels is not None else 0.0
        lab_w = (
            projective.edge_label_weights(lab, depth, c.label_edge_radius_px, c.label_edge_weight)
            if labels is not None and c.label_edge_weight < 1.0 and c.label_edge_radius_px > 0
            else np.zeros((0, 0), np.float32)
        )
        if labels is not None and c.label_region_check and self.num_classes:
            lab_w = region_check_weights(self.grid, c, lab, lab_w, depth, rays, T, self.class_of_id)
        if c.integration_mode == "projective":
            return self._integrate_projective(
                depth, rays, T, lab, lab_w, inten, view_weight, t_start, cpu_start
            )
        spt, sw, sint, shist, snpix, cpt, cw, n_valid = _bundle_points(
            depth,
            np.ascontiguousarray(rays, np.float32),
            lab,
            lab_w,
            self.class_of_id,
            inten,
            np.ascontiguousarray(T[:3, :3]),
            np.ascontiguousarray(T[:3, 3]),
            c.voxel_size,
            c.min_ray_length,
            c.max_ray_length,
            c.constant_weight,
            c.bundle_rays,
            self.num_classes,
        )
        thinned = 0
        if c.max_rays_per_frame and len(spt) + len(cpt) > c.max_rays_per_frame:
            n_s, n_c = len(spt), len(cpt)
            keep_s = _even(n_s, c.max_rays_per_frame)  # the surface first
            keep_c = _even(n_c, c.max_rays_per_frame - len(keep_s))
            spt, sw, sint, shist, snpix = (a[keep_s] for a in (spt, sw, sint, shist, snpix))
            cpt, cw = cpt[keep_c], cw[keep_c]
            thinned = n_s + n_c - len(keep_s) - len(keep_c)
        origin = np.ascontiguousarray(T[:3, 3])
        keys = _band_block_keys(spt, origin, c.truncation, c.voxel_size, c.block_size)
        new_blocks = g.ensure_blocks(np.unique(keys))
        _cast_rays(
            spt,
            sw,
            sint,
            shist,
            snpix,
            cpt,
            cw,
            origin,
            c.carve_free_space,
            g.hash_keys,
            g.hash_slots,
            g.tsdf,
            g.weight,
            g.intensity,
            g.intensity_weight,
            g.label_prob,
            g.label_count,
            c.voxel_size,
            c.block_size,
            c.truncation,
            c.max_weight,
            c.constant_weight,
            self.log_lik,
            view_weight,
            c.label_band_voxels * c.voxel_size,
            self.label_floor,
        )
        return FrameStats(
            points=int(n_valid),
            rays=int(spt.shape[0]),
            clearing_rays=int(cpt.shape[0]),
            new_blocks=int(new_blocks),
            seconds=time.perf_counter() - t_start,
            cpu_seconds=time.thread_time() - cpu_start,
            rays_thinned=thinned,
        )

    def _lookup(self, rays: np.ndarray) -> projective.PixelLookup:
        """The ray table's pixel lookup, built once per table (keyed by a sample of it)."""
        key = (
            rays.shape,
            rays[:: max(1, rays.shape[0] // 7), :: max(1, rays.shape[1] // 7)].tobytes(),
        )
        hit = self._lookups.get(key)
        if hit is None or (hit[0] is not rays and not np.array_equal(hit[0], rays)):
            if len(self._lookups) > 4:
                self._lookups.clear()
            hit = (rays, projective.pixel_lookup(rays))
            self._lookups[key] = hit
        return hit[1]

    def _band_index(self, shape: tuple[int, int], stride: int) -> np.ndarray:
        key = (*shape, stride)
        if key not in self._band_indices:
            self._band_indices[key] = projective.band_index(shape[0], shape[1], stride)
        return self._band_indices[key]

    def _integrate_projective(
        self, depth, rays, T, lab, lab_w, inten, view_weight, t_start, cpu_start
    ) -> FrameStats:
        c = self.config
        g = self.grid
        rays = np.ascontiguousarray(rays, np.float32)
        lk = self._lookup(rays)
        R = np.ascontiguousarray(T[:3, :3])
        t = np.ascontiguousarray(T[:3, 3])
        Rt = np.ascontiguousarray(R.T)
        tt = -Rt @ t
        # pixel stride: about one voxel at the maximum range (blocks are B voxels wide)
        voxel_px = c.voxel_size / (c.max_ray_length * lk.spacing)
        stride = int(np.clip(voxel_px, 1, 8))
        # label bundles: 2 x 2 samples of a voxel at the maximum range at least
        label_stride = int(np.clip(voxel_px / 2, 1, 4))
        keys = projective.touched_blocks(
            depth, rays, R, t, stride, c.min_ray_length, c.max_ray_length, c.truncation,
            c.voxel_size, c.block_size,
        )  # fmt: skip
        new_blocks = g.ensure_blocks(keys)
        band = projective.slots_of(g.hash_keys, g.hash_slots, keys)
        rng, wgt = projective.pixel_ranges(
            depth, rays, lk.ray_norm, c.min_ray_length, c.max_ray_length, c.constant_weight
        )
        if c.carve_free_space:
            touched = np.zeros(g.num_blocks, bool)
            touched[band] = True
            carve = projective.carve_candidates(
                g.block_coords, g.num_blocks, touched, g.tsdf, rng, lk.table, lk.x0, lk.y0,
                lk.inv_cell, Rt, tt, c.voxel_size, c.block_size, c.truncation, c.max_ray_length,
            )  # fmt: skip
        else:
            carve = np.zeros(0, np.int64)
        thinned = 0
        if c.max_blocks_per_frame and len(band) + len(carve) > c.max_blocks_per_frame:
            n_b, n_c = len(band), len(carve)
            band = band[_even(n_b, c.max_blocks_per_frame)]  # the surface first
            carve = carve[_even(n_c, c.max_blocks_per_frame - len(band))]
            thinned = n_b + n_c - len(band) - len(carve)
        slots = np.concatenate([band, carve])
        if lab.shape[0] and self.num_classes and view_weight > 0:
            samples = -(-depth.shape[0] // label_stride) * -(-depth.shape[1] // label_stride)
            if self._group_hash[0].size < 2 * samples:
                self._group_hash = projective.group_hash(samples)
            groups = projective.label_groups(
                depth, rays, R, t, lab, lab_w, self.class_of_id, self.log_lik, c.voxel_size,
                c.min_ray_length, c.max_ray_length, label_stride, *self._group_hash,
            )  # fmt: skip
        else:
            groups = (np.zeros(0, np.int32), np.zeros(0, np.int32), np.zeros(0), np.zeros((0, 0)))
        group, pure, scale, evidence = groups
        # the band in front of a surface follows its normal, which varies slowly: a coarser
        # grid than the bundles' (16 ms a 752x480 frame at every pixel, 1 ms on a 4 px grid)
        band_stride = max(label_stride, BAND_STRIDE)
        bands = label_bands(
            depth, rays, band_stride, c.label_surface_band_voxels * c.voxel_size,
            c.label_band_voxels * c.voxel_size, LABEL_MIN_COS,
        ) if group.shape[0] else np.zeros(0)  # fmt: skip
        ev_values, ev_count, ev_index = self.evidence
        pyramid = projective.range_pyramid(rng, depth.shape[1], lk.tile_pixels, c.max_ray_length)
        n_vox, n_skip = projective.integrate_blocks(
            slots, g.block_coords, rng, wgt, lk.table, lk.x0, lk.y0, lk.inv_cell, Rt, tt, pyramid,
            group, pure, scale, evidence, inten, ev_values, ev_count, ev_index,
            view_weight * c.label_evidence_gain, self._band_index(depth.shape, band_stride), bands,
            c.label_band_voxels * c.voxel_size, self.label_floor, g.tsdf, g.weight, g.intensity,
            g.intensity_weight, g.label_prob, g.label_count, c.voxel_size, c.block_size,
            c.truncation, c.max_ray_length, c.max_weight, c.constant_weight, c.carve_free_space,
        )  # fmt: skip
        g.updates[slots] += 1
        return FrameStats(
            points=int(np.count_nonzero(depth > 0)),
            rays=0,
            clearing_rays=0,
            new_blocks=int(new_blocks),
            seconds=time.perf_counter() - t_start,
            cpu_seconds=time.thread_time() - cpu_start,
            blocks_updated=len(slots),
            blocks_thinned=thinned,
            voxels_updated=int(n_vox),
            subblocks_skipped=int(n_skip),
        )


def _even(n: int, budget: int) -> np.ndarray:
    """Indices of at most ``budget`` of ``n`` items, evenly spread (all when they fit): pixels
    are bundled in image order, so every part of the view keeps rays."""
    if budget >= n:
        return np.arange(n)
    if budget <= 0:
        return np.zeros(0, np.int64)
    return (np.arange(budget) * n) // budget
