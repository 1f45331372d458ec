"""Per-pixel ray casting of a :class:`~chimera.datasets.scene.Scene` through a distorted camera.

Every raw (distorted) pixel centre is undistorted once per camera into a ray ``(x, y, 1)`` in the
camera frame; its hit parameter is then exactly the depth along the optical axis. Rays walk a
uniform grid (Amanatides-Woo traversal) testing only the boxes listed in the cells they cross,
and end at the shell (walls, floor, ceiling) at the latest. The hit surface's procedural texture
is evaluated with the pixel footprint for prefiltering; a light optical blur smooths silhouette
edges and seeded Gaussian sensor noise is added last.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from chimera.datasets.camera_model import CameraModel
from chimera.datasets.scene import Scene
from chimera.datasets.texture import surface_value

_EPS = 1e-12
_INF = 1e30


@dataclass(frozen=True)
class RayTable:
    """Per-camera precomputation: undistorted rays and the angular size of every pixel."""

    rays: np.ndarray  # (H, W, 2) undistorted normalized coordinates
    footprint: np.ndarray  # (H, W) metres covered by the pixel per metre of range

    @classmethod
    def for_camera(cls, camera: CameraModel) -> RayTable:
        rays = camera.pixel_rays()
        # Pixel area on the z=1 plane (Jacobian of the undistortion) over |d|^3 = solid angle.
        gy, gx = np.gradient(rays, axis=(0, 1))
        area = np.abs(gx[..., 0] * gy[..., 1] - gx[..., 1] * gy[..., 0])
        norm2 = 1.0 + (rays**2).sum(axis=2)
        footprint = np.sqrt(area / norm2**1.5)
        return cls(np.ascontiguousarray(rays), np.ascontiguousarray(footprint))


_TABLES: dict[tuple, RayTable] = {}


def ray_table(camera: CameraModel) -> RayTable:
    """Cached :class:`RayTable` per camera model (undistorting 360k pixels costs ~0.2 s)."""
    key = (camera.width, camera.height, camera.intrinsics, camera.distortion)
    if key not in _TABLES:
        _TABLES[key] = RayTable.for_camera(camera)
    return _TABLES[key]


def render(
    scene: Scene,
    camera: CameraModel,
    T_world_cam: np.ndarray,
    noise_sigma: float = 0.0,
    noise_seed: int = 0,
    blur_sigma: float = 0.55,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Render one raw (distorted) frame: (gray uint8, depth float32 metres, labels uint8).

    ``depth`` is along the camera's optical axis, 0 where a ray hits nothing; ``labels`` are
    semantic ids of the hit surfaces. ``noise_sigma`` is the sensor noise in grey levels, drawn
    from ``noise_seed`` so that every frame is reproducible.
    """
    import cv2

    table = ray_table(camera)
    radiance, depth, labels = render_raw(scene, table, T_world_cam)
    if blur_sigma > 0:
        radiance = cv2.GaussianBlur(radiance, (0, 0), blur_sigma)
    if noise_sigma > 0:
        rng = np.random.default_rng(np.random.SeedSequence([noise_seed, 0x4E4F495345]))
        radiance = radiance + rng.standard_normal(radiance.shape, dtype=np.float32) * np.float32(
            noise_sigma
        )
    gray = np.clip(np.rint(radiance), 0, 255).astype(np.uint8)
    return gray, depth, labels


def render_raw(
    scene: Scene, table: RayTable, T_world_cam: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Noise-free radiance (float32 grey levels), depth and labels, without optical blur."""
    T = np.asarray(T_world_cam, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"T_world_cam must be 4x4, got {T.shape}")
    origin = T[:3, 3]
    if np.any(origin <= scene.bounds_min) or np.any(origin >= scene.bounds_max):
        raise ValueError(f"camera at {origin} is outside the scene")
    h, w = table.footprint.shape
    radiance = np.empty((h, w), dtype=np.float32)
    depth = np.empty((h, w), dtype=np.float32)
    labels = np.empty((h, w), dtype=np.uint8)
    _render_kernel(
        table.rays, table.footprint, np.ascontiguousarray(T[:3, :3]), origin.copy(),
        scene.bounds_min, scene.bounds_max, scene.box_min, scene.box_max, scene.grid_origin,
        scene.grid_cell, scene.grid_dims, scene.cell_start, scene.cell_items, scene.face_label,
        scene.face_seed, scene.face_surface, scene.face_layers, radiance, depth, labels,
    )
    return radiance, depth, labels


@njit(cache=True, inline="always")
def _cast(o, d, bmin, bmax, box_min, box_max, origin, cell, dims, cell_start, cell_items, inv,
          idx, step, t_next, t_delta):
    """Nearest hit (t, face) of the ray o + t d (tuples); the shell guarantees a hit from inside.

    ``inv`` .. ``t_delta`` are 3-element scratch arrays, allocated once per image row.
    """
    best_t = _INF
    best_f = -1
    for a in range(3):
        if d[a] > _EPS:
            t = (bmax[a] - o[a]) / d[a]
            f = 2 * a + 1
        elif d[a] < -_EPS:
            t = (bmin[a] - o[a]) / d[a]
            f = 2 * a
        else:
            continue
        if t < best_t:
            best_t = t
            best_f = f
    t_exit = best_t
    for a in range(3):
        inv[a] = 1.0 / d[a] if abs(d[a]) > _EPS else _INF
        idx[a] = min(max(np.int64((o[a] - origin[a]) / cell), 0), dims[a] - 1)
        if d[a] > _EPS:
            step[a] = 1
            t_next[a] = (origin[a] + (idx[a] + 1) * cell - o[a]) * inv[a]
            t_delta[a] = cell * inv[a]
        elif d[a] < -_EPS:
            step[a] = -1
            t_next[a] = (origin[a] + idx[a] * cell - o[a]) * inv[a]
            t_delta[a] = -cell * inv[a]
        else:
            step[a] = 0
            t_next[a] = _INF
            t_delta[a] = _INF
    while True:
        c = (idx[0] * dims[1] + idx[1]) * dims[2] + idx[2]
        for k in range(cell_start[c], cell_start[c + 1]):
            b = cell_items[k]
            t_near = -_INF
            t_far = _INF
            face = 0
            for a in range(3):
                if step[a] == 0:
                    if o[a] <= box_min[b, a] or o[a] >= box_max[b, a]:
                        t_far = -1.0
                    continue
                t1 = (box_min[b, a] - o[a]) * inv[a]
                t2 = (box_max[b, a] - o[a]) * inv[a]
                if step[a] > 0:
                    tn, tf, side = t1, t2, 0
                else:
                    tn, tf, side = t2, t1, 1
                if tn > t_near:
                    t_near = tn
                    face = 2 * a + side
                t_far = min(t_far, tf)
            if t_near <= t_far and t_near > 0.0 and t_near < best_t:
                best_t = t_near
                best_f = 6 + 6 * b + face
        a = 0
        if t_next[1] < t_next[a]:
            a = 1
        if t_next[2] < t_next[a]:
            a = 2
        if best_t <= t_next[a] or t_next[a] >= t_exit:
            break
        idx[a] += step[a]
        if idx[a] < 0 or idx[a] >= dims[a]:
            break
        t_next[a] += t_delta[a]
    return best_t, best_f


@njit(parallel=True, cache=True, nogil=True)
def _render_kernel(rays, footprint, R, o, bmin, bmax, box_min, box_max, origin, cell, dims,
                   cell_start, cell_items, face_label, face_seed, face_surface, face_layers,
                   radiance, depth, labels):
    h, w = footprint.shape
    for r in prange(h):
        inv = np.empty(3)
        idx = np.empty(3, dtype=np.int64)
        step = np.empty(3, dtype=np.int64)
        t_next = np.empty(3)
        t_delta = np.empty(3)
        for col in range(w):
            x = rays[r, col, 0]
            y = rays[r, col, 1]
            d0 = R[0, 0] * x + R[0, 1] * y + R[0, 2]
            d1 = R[1, 0] * x + R[1, 1] * y + R[1, 2]
            d2 = R[2, 0] * x + R[2, 1] * y + R[2, 2]
            t, f = _cast((o[0], o[1], o[2]), (d0, d1, d2), bmin, bmax, box_min, box_max, origin,
                         cell, dims, cell_start, cell_items, inv, idx, step, t_next, t_delta)
            if f < 0:
                radiance[r, col] = 0.0
                depth[r, col] = 0.0
                labels[r, col] = 0
                continue
            axis = (f % 6) // 2
            p0 = o[0] + t * d0
            p1 = o[1] + t * d1
            p2 = o[2] + t * d2
            if axis == 0:
                u, v, dn = p1, p2, d0
            elif axis == 1:
                u, v, dn = p2, p0, d1
            else:
                u, v, dn = p0, p1, d2
            norm = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            cos_inc = max(abs(dn) / norm, 0.05)
            # Geometric mean of the footprint ellipse's axes: isotropic prefilter.
            fw = t * norm * footprint[r, col] / math.sqrt(cos_inc)
            val = surface_value(face_seed[f], face_layers[f], u, v, fw)
            val = 0.5 + face_surface[f, 1] * (val - 0.5)
            radiance[r, col] = 255.0 * face_surface[f, 0] * min(max(0.06 + 0.9 * val, 0.0), 1.0)
            depth[r, col] = t
            labels[r, col] = face_label[f]
