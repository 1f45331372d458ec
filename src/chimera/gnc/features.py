"""Local 3D shape descriptors for correspondence search: voxel grid, PCA normals, FPFH.

FPFH (Rusu, Blodow, Beetz, ICRA 2009) follows Open3D's convention bit for bit (pair features as
``ComputePairFeatures``, 11 bins each for theta | alpha | phi, 1/d^2 neighbour weights, each block
rescaled to 100 and the point's own SPFH added, so every block sums to 200) so results can be
checked against ``open3d.pipelines.registration.compute_fpfh_feature``. The radii are absolute:
model and scene must share units and voxel size. Normals are oriented explicitly because FPFH
depends on their sign: scene normals toward the sensor, model normals outward.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

FPFH_BINS = 11
FPFH_DIM = 3 * FPFH_BINS


def voxel_downsample(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """One centroid per occupied voxel (Open3D's grid anchoring), in sorted voxel order so the
    result is deterministic; also returns each input point's output index."""
    p = np.asarray(points, dtype=float)
    if not voxel > 0:
        raise ValueError(f"voxel size must be positive, got {voxel}")
    if len(p) == 0:
        return p.reshape(0, 3), np.zeros(0, dtype=np.int64)
    origin = p.min(axis=0) - voxel / 2
    keys = np.floor((p - origin) / voxel).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, inverse, p)
    return sums / counts[:, None], inverse


def hybrid_neighbours(
    points: np.ndarray, radius: float, max_nn: int, tree: cKDTree | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Open3D's hybrid search: at most ``max_nn`` neighbours within ``radius`` (the point itself
    included, first). Returns (n, max_nn) indices (``-1`` where missing) and squared distances."""
    tree = cKDTree(points) if tree is None else tree
    d, idx = tree.query(points, k=max_nn, distance_upper_bound=radius)
    d = np.asarray(d).reshape(len(points), max_nn)
    idx = np.asarray(idx).reshape(len(points), max_nn)
    missing = ~np.isfinite(d)
    idx = np.where(missing, -1, idx).astype(np.int64)
    return idx, np.where(missing, np.inf, d * d)


def estimate_normals(
    points: np.ndarray,
    radius: float,
    max_nn: int = 30,
    *,
    viewpoint: np.ndarray | None = None,
    outward: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """PCA normals (smallest-eigenvalue eigenvector of the neighbourhood covariance) and a validity
    mask (False with fewer than 3 neighbours, where the plane is undefined).

    Orientation: toward ``viewpoint`` (a sensor position) or, with ``outward``, away from the
    centroid (a closed model); with neither, the eigensolver's sign is kept (as Open3D does).
    """
    p = np.asarray(points, dtype=float)
    idx, _ = hybrid_neighbours(p, radius, max_nn)
    valid = idx >= 0
    count = valid.sum(axis=1)
    normals = np.zeros_like(p)
    chunk = 20_000  # bounds the (chunk, max_nn, 3) temporaries
    for s in range(0, len(p), chunk):
        sl = slice(s, s + chunk)
        nb = p[np.where(valid[sl], idx[sl], 0)]
        w = valid[sl][..., None].astype(float)
        mean = (nb * w).sum(axis=1) / np.maximum(count[sl], 1)[:, None]
        dev = (nb - mean[:, None, :]) * w
        cov = np.einsum("nki,nkj->nij", dev, dev)
        _, vecs = np.linalg.eigh(cov)
        normals[sl] = vecs[:, :, 0]
    ok = count >= 3
    normals[~ok] = 0.0
    if viewpoint is not None:
        flip = np.einsum("ij,ij->i", normals, np.asarray(viewpoint, float) - p) < 0
        normals[flip] *= -1
    elif outward and len(p):
        flip = np.einsum("ij,ij->i", normals, p - p.mean(axis=0)) < 0
        normals[flip] *= -1
    return normals, ok


def mesh_vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals of a consistently wound triangle mesh (zero where a vertex is
    in no face): marching-cubes meshes point these into free space, i.e. outward."""
    v = np.asarray(vertices, dtype=float)
    f = np.asarray(faces, dtype=np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    norm = np.linalg.norm(n, axis=1)
    return np.where(norm[:, None] > 0, n / np.maximum(norm, 1e-300)[:, None], 0.0)


@njit(cache=True, nogil=True)
def _bin_angle(x: float) -> int:
    h = int(np.floor(FPFH_BINS * (x + 1.0) * 0.5))
    return min(max(h, 0), FPFH_BINS - 1)


@njit(cache=True, nogil=True)
def _spfh_kernel(points: np.ndarray, normals: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """SPFH of every point against its own neighbours (column 0 of ``idx`` is the point)."""
    n, kmax = idx.shape
    out = np.zeros((n, FPFH_DIM))
    for i in range(n):
        k_count = 0
        for k in range(kmax):
            if idx[i, k] >= 0:
                k_count += 1
        if k_count <= 1:
            continue
        incr = 100.0 / (k_count - 1)
        p1 = points[i]
        n1 = normals[i]
        for k in range(1, kmax):
            j = idx[i, k]
            if j < 0:
                continue
            theta = 0.0
            alpha = 0.0
            phi = 0.0
            d = points[j] - p1
            dn = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            if dn > 0.0:
                n2 = normals[j]
                a1 = (n1[0] * d[0] + n1[1] * d[1] + n1[2] * d[2]) / dn
                a2 = (n2[0] * d[0] + n2[1] * d[1] + n2[2] * d[2]) / dn
                u = n1
                t = n2
                e = d
                if np.arccos(abs(a1)) > np.arccos(abs(a2)):
                    u = n2
                    t = n1
                    e = -d
                    phi_c = -a2
                else:
                    phi_c = a1
                v = np.cross(e, u)
                vn = np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
                if vn > 0.0:
                    v = v / vn
                    w = np.cross(u, v)
                    phi = phi_c
                    alpha = v[0] * t[0] + v[1] * t[1] + v[2] * t[2]
                    theta = np.arctan2(
                        w[0] * t[0] + w[1] * t[1] + w[2] * t[2],
                        u[0] * t[0] + u[1] * t[1] + u[2] * t[2],
                    )
            h = int(np.floor(FPFH_BINS * (theta + np.pi) / (2.0 * np.pi)))
            out[i, min(max(h, 0), FPFH_BINS - 1)] += incr
            out[i, FPFH_BINS + _bin_angle(alpha)] += incr
            out[i, 2 * FPFH_BINS + _bin_angle(phi)] += incr
    return out


@njit(cache=True, nogil=True)
def _fpfh_kernel(spfh: np.ndarray, idx: np.ndarray, d2: np.ndarray) -> np.ndarray:
    n, kmax = idx.shape
    out = np.zeros((n, FPFH_DIM))
    for i in range(n):
        k_count = 0
        for k in range(kmax):
            if idx[i, k] >= 0:
                k_count += 1
        if k_count <= 1:
            continue
        sums = np.zeros(3)
        for k in range(1, kmax):
            j = idx[i, k]
            if j < 0 or d2[i, k] == 0.0:
                continue
            for b in range(FPFH_DIM):
                val = spfh[j, b] / d2[i, k]
                sums[b // FPFH_BINS] += val
                out[i, b] += val
        for c in range(3):
            if sums[c] != 0.0:
                sums[c] = 100.0 / sums[c]
        for b in range(FPFH_DIM):
            out[i, b] = out[i, b] * sums[b // FPFH_BINS] + spfh[i, b]
    return out


def fpfh(points: np.ndarray, normals: np.ndarray, radius: float, max_nn: int = 100) -> np.ndarray:
    """(n, 33) FPFH descriptors in Open3D's convention (hybrid search ``radius``, ``max_nn``)."""
    p = np.ascontiguousarray(points, dtype=float)
    nr = np.ascontiguousarray(normals, dtype=float)
    if p.shape != nr.shape or p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points and normals must both be (n, 3), got {p.shape}, {nr.shape}")
    if len(p) == 0:
        return np.zeros((0, FPFH_DIM))
    idx, d2 = hybrid_neighbours(p, radius, max_nn)
    return _fpfh_kernel(_spfh_kernel(p, nr, idx), idx, d2)
