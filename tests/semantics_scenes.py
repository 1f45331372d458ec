"""Analytic scenes rendered by exact ray casting, for TSDF / label-fusion tests (plain numpy).

Independent of the integrator: depth is the z-depth of the first ray-surface intersection.
"""

from __future__ import annotations

import numpy as np

W, H = 160, 120
K = np.array([[120.0, 0.0, 79.5], [0.0, 120.0, 59.5], [0.0, 0.0, 1.0]])


def camera_rays(K: np.ndarray = K, w: int = W, h: int = H) -> np.ndarray:
    """(H, W, 3) z = 1 pinhole rays, computed independently of the library."""
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    return np.dstack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones((h, w))])


def look_at(
    eye: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0, 0, 1.0])
) -> np.ndarray:
    """T_world_cam of a camera at ``eye`` whose optical axis (z) points at ``target``."""
    f = (target - eye) / np.linalg.norm(target - eye)
    r = np.cross(f, up)
    r /= np.linalg.norm(r)
    d = np.cross(f, r)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([r, d, f])
    T[:3, 3] = eye
    return T


def _world_rays(T: np.ndarray, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return T[:3, 3], rays.reshape(-1, 3) @ T[:3, :3].T


def render_sphere(T, center, radius, rays=None) -> np.ndarray:
    """z-depth (H, W) of a sphere, 0 where missed."""
    rays = camera_rays() if rays is None else rays
    o, d = _world_rays(T, rays)
    oc = o - center
    a = (d * d).sum(1)
    b = 2 * d @ oc
    c = oc @ oc - radius**2
    disc = b * b - 4 * a * c
    t = np.where(disc > 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), 0.0)
    return t.reshape(rays.shape[:2])


def render_box_inside(T, lo, hi, rays=None) -> tuple[np.ndarray, np.ndarray]:
    """z-depth and face index (0..5: -x,+x,-y,+y,-z,+z) seen from inside an axis-aligned box."""
    rays = camera_rays() if rays is None else rays
    o, d = _world_rays(T, rays)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_hi = np.where(d > 0, (hi - o) / d, np.where(d < 0, (lo - o) / d, np.inf))
    axis = np.argmin(t_hi, axis=1)
    t = t_hi[np.arange(len(d)), axis]
    face = 2 * axis + (d[np.arange(len(d)), axis] > 0)
    return t.reshape(rays.shape[:2]), face.reshape(rays.shape[:2])


def render_plane(T, point, normal, rays=None) -> np.ndarray:
    """z-depth of the plane through ``point`` with ``normal`` (0 where behind the camera)."""
    rays = camera_rays() if rays is None else rays
    o, d = _world_rays(T, rays)
    with np.errstate(divide="ignore"):
        t = ((point - o) @ normal) / (d @ normal)
    return np.where(t > 0, t, 0.0).reshape(rays.shape[:2])


def box_distance(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Distance of points inside a box to its nearest face."""
    return np.minimum(p - lo, hi - p).min(axis=1)
