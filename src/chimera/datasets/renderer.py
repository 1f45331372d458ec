"""Per-pixel ray casting of a :class:`~chimera.datasets.scene.Scene` through a distorted camera.

Every raw (distorted) pixel centre is undistorted once per camera into a ray ``(x, y, 1)`` in the
camera frame; its hit parameter is then exactly the depth along the optical axis. Rays walk a
uniform grid (Amanatides-Woo traversal) testing only the boxes listed in the cells they cross,
and end at the shell (walls, floor, ceiling) at the latest. The hit surface's procedural texture
is evaluated with the pixel footprint for prefiltering; a light optical blur smooths silhouette
edges and seeded, near-Gaussian sensor noise is added last.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, parallel_chunksize, prange

from chimera.datasets.camera_model import CameraModel
from chimera.datasets.scene import Scene
from chimera.datasets.texture import mix64, surface_value

_EPS = 1e-12
_INF = 1e30
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_LOW16 = np.uint64(0xFFFF)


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
    gray = np.empty(radiance.shape, dtype=np.uint8)
    _expose(radiance, float(noise_sigma), np.uint64(noise_seed % 2**64), gray)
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
    # Small dynamic chunks of rows: floor and ceiling rows cost differently, and on a shared
    # machine a descheduled thread must not hold half of the image.
    with parallel_chunksize(8):
        _render_kernel(
            table.rays,
            table.footprint,
            np.ascontiguousarray(T[:3, :3]),
            origin.copy(),
            scene.bounds_min,
            scene.bounds_max,
            scene.box_min,
            scene.box_max,
            scene.grid_origin,
            scene.grid_cell,
            scene.grid_dims,
            scene.cell_start,
            scene.cell_items,
            scene.face_label,
            scene.face_seed,
            scene.face_surface,
            scene.face_layers,
            radiance,
            depth,
            labels,
        )
    return radiance, depth, labels


@njit(cache=True, inline="always")
def _cell_of(p: float, origin: float, cell: float, n: int) -> int:
    return min(max(math.floor((p - origin) / cell), 0), n - 1)


@njit(cache=True, inline="always")
def _boundary(o: float, origin: float, cell: float, i: int, step: int, inv: float) -> float:
    """Ray parameter of the next cell boundary along one axis (1e30 when not moving)."""
    if step > 0:
        return (origin + (i + 1) * cell - o) * inv
    if step < 0:
        return (origin + i * cell - o) * inv
    return _INF


@njit(cache=True, inline="always")
def _sign(x: float) -> int:
    return 1 if x > _EPS else (-1 if x < -_EPS else 0)


@njit(cache=True, inline="always")
def _inverse(x: float) -> float:
    return 1.0 / x if abs(x) > _EPS else _INF


@njit(cache=True, inline="always")
def _cast(
    ox,
    oy,
    oz,
    dx,
    dy,
    dz,
    bmin,
    bmax,
    box_min,
    box_max,
    origin,
    cell,
    dims,
    cell_start,
    cell_items,
):
    """Nearest hit (t, face) of the ray o + t d; the shell guarantees a hit from inside.

    Amanatides-Woo grid walk, written with scalars so that numba keeps the state in registers
    (twice as fast as the same walk over small state arrays).
    """
    ix, iy, iz = _inverse(dx), _inverse(dy), _inverse(dz)
    sx, sy, sz = _sign(dx), _sign(dy), _sign(dz)
    # Exit through the shell: the farthest any hit can be.
    tx = (bmax[0] - ox) * ix if sx > 0 else ((bmin[0] - ox) * ix if sx < 0 else _INF)
    ty = (bmax[1] - oy) * iy if sy > 0 else ((bmin[1] - oy) * iy if sy < 0 else _INF)
    tz = (bmax[2] - oz) * iz if sz > 0 else ((bmin[2] - oz) * iz if sz < 0 else _INF)
    if tx <= ty and tx <= tz:
        best_t, best_f = tx, (1 if sx > 0 else 0)
    elif ty <= tz:
        best_t, best_f = ty, (3 if sy > 0 else 2)
    else:
        best_t, best_f = tz, (5 if sz > 0 else 4)
    t_exit = best_t
    nx, ny, nz = dims[0], dims[1], dims[2]
    cx = _cell_of(ox, origin[0], cell, nx)
    cy = _cell_of(oy, origin[1], cell, ny)
    cz = _cell_of(oz, origin[2], cell, nz)
    tnx = _boundary(ox, origin[0], cell, cx, sx, ix)
    tny = _boundary(oy, origin[1], cell, cy, sy, iy)
    tnz = _boundary(oz, origin[2], cell, cz, sz, iz)
    dtx, dty, dtz = abs(cell * ix), abs(cell * iy), abs(cell * iz)
    while True:
        c = (cx * ny + cy) * nz + cz
        for j in range(cell_start[c], cell_start[c + 1]):
            b = cell_items[j]
            ax = (box_min[b, 0] - ox) * ix
            bx = (box_max[b, 0] - ox) * ix
            ay = (box_min[b, 1] - oy) * iy
            by = (box_max[b, 1] - oy) * iy
            az = (box_min[b, 2] - oz) * iz
            bz = (box_max[b, 2] - oz) * iz
            nxt = min(ax, bx)
            nyt = min(ay, by)
            nzt = min(az, bz)
            t_near = max(nxt, max(nyt, nzt))
            t_far = min(max(ax, bx), min(max(ay, by), max(az, bz)))
            if t_near <= t_far and 0.0 < t_near < best_t:
                best_t = t_near
                if t_near == nxt:
                    best_f = 6 + 6 * b + (0 if sx > 0 else 1)
                elif t_near == nyt:
                    best_f = 6 + 6 * b + (2 if sy > 0 else 3)
                else:
                    best_f = 6 + 6 * b + (4 if sz > 0 else 5)
        if tnx <= tny and tnx <= tnz:
            if best_t <= tnx or tnx >= t_exit:
                break
            cx += sx
            if cx < 0 or cx >= nx:
                break
            tnx += dtx
        elif tny <= tnz:
            if best_t <= tny or tny >= t_exit:
                break
            cy += sy
            if cy < 0 or cy >= ny:
                break
            tny += dty
        else:
            if best_t <= tnz or tnz >= t_exit:
                break
            cz += sz
            if cz < 0 or cz >= nz:
                break
            tnz += dtz
    return best_t, best_f


# fastmath: ~13% faster, and safe here: no NaN or inf ever occurs (1e30 stands for infinity).
@njit(parallel=True, cache=True, nogil=True, fastmath=True)
def _render_kernel(
    rays,
    footprint,
    R,
    o,
    bmin,
    bmax,
    box_min,
    box_max,
    origin,
    cell,
    dims,
    cell_start,
    cell_items,
    face_label,
    face_seed,
    face_surface,
    face_layers,
    radiance,
    depth,
    labels,
):
    h, w = footprint.shape
    for r in prange(h):
        for col in range(w):
            x = rays[r, col, 0]
            y = rays[r, col, 1]
            d0 = R[0, 0] * x + R[0, 1] * y + R[0, 2]
            d1 = R[1, 0] * x + R[1, 1] * y + R[1, 2]
            d2 = R[2, 0] * x + R[2, 1] * y + R[2, 2]
            t, f = _cast(
                o[0],
                o[1],
                o[2],
                d0,
                d1,
                d2,
                bmin,
                bmax,
                box_min,
                box_max,
                origin,
                cell,
                dims,
                cell_start,
                cell_items,
            )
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
            radiance[r, col] = 255.0 * face_surface[f, 0] * min(max(0.03 + 0.97 * val, 0.0), 1.0)
            depth[r, col] = t
            labels[r, col] = face_label[f]


@njit(parallel=True, cache=True, nogil=True)
def _expose(radiance, sigma, seed, gray):
    """Add hashed zero-mean, unit-variance sensor noise (Irwin-Hall of four uniforms) x sigma,
    then quantize to 8 bits. A pure function of (seed, pixel), so frames are reproducible."""
    h, w = radiance.shape
    key = mix64(seed ^ _GOLDEN)
    for r in prange(h):
        for c in range(w):
            v = radiance[r, c]
            if sigma > 0.0:
                x = mix64(key + np.uint64(r * w + c) * _GOLDEN)
                u = (
                    float(x & _LOW16)
                    + float((x >> np.uint64(16)) & _LOW16)
                    + float((x >> np.uint64(32)) & _LOW16)
                    + float(x >> np.uint64(48))
                )
                v += sigma * (u / 65536.0 - 2.0) * 1.7320508075688772
            gray[r, c] = np.uint8(min(max(math.floor(v + 0.5), 0.0), 255.0))
